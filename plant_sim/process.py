"""The plant process: owns simulated time, integrates every robot's unicycle and publishes
ground truth (see docs/DESIGN.md, "Time and the control tick").

lockstep: at control tick k the plant waits for `Command(tick=k)` from every live robot,
then integrates plant steps (zero-order hold) up to tick k+1, publishing `Truth` each step.
realtime: steps are paced by the wall clock x rate factor and the latest command of each
robot is applied (braked when older than `robot.command_timeout_s` of simulated time).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import zenoh

from fleet.errors import ConfigError
from fleet.net import Publisher, Slot
from fleet.runtime import ProcessConfig, ProcessRuntime, run_cli
from fleet.scenario import Scenario
from fleet.wire.checks import Bounds, TickClock, command_check
from fleet.wire.keys import Category
from fleet.wire.messages import Command, Truth
from plant_sim.dynamics import DynamicsInputError, Unicycle, saturate

ROBOT_PREFIX = "robot-"
log = logging.getLogger(__name__)


PoseRow = tuple[float, float, float]


def pose_rows(poses: np.ndarray) -> list[PoseRow]:
    """Poses (N, 3) [x m, y m, phi rad] as the wire's list of (x, y, phi) tuples."""
    return [(x, y, phi) for x, y, phi in poses.tolist()]


def pose_blocks(blocks: np.ndarray) -> list[list[PoseRow]]:
    """Poses (T, N, 3) [x m, y m, phi rad] as the wire's T lists of (x, y, phi) tuples."""
    return [[(x, y, phi) for x, y, phi in rows] for rows in blocks.tolist()]


def command_slot(rid: str) -> Slot[Command]:
    """Where the plant's mailbox keeps robot `rid`'s commands."""
    return Slot(Command, "cmd", rid)


def steps_per(numer_hz: float, denom_hz: float, what: str) -> int:
    """numer_hz / denom_hz as an integer >= 1; ConfigError if it is not one."""
    ratio = numer_hz / denom_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ConfigError(f"{what}: {numer_hz} Hz / {denom_hz} Hz = {ratio} is not an integer")
    return int(n)


class Liveness:
    """Which robot processes are alive, from liveliness tokens `alive/robot-<id>`.

    A robot counts as live until its token is seen to disappear (the orchestrator only sends
    start once every token exists, so "never seen" means a test or a manual run playing the
    robots). `version` increases on every death so that a lockstep wait can re-plan."""

    def __init__(
        self,
        robot_ids: Sequence[str],
        on_change: Callable[[], None],
    ) -> None:
        self._lock = threading.Lock()
        self._known = set(robot_ids)
        self._dead: set[str] = set()
        self._rejoined: set[str] = set()
        self.version = 0
        self._on_change = on_change

    def on_sample(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        gone = sample.kind == zenoh.SampleKind.DELETE
        with self._lock:
            if name.startswith(ROBOT_PREFIX):
                rid = name[len(ROBOT_PREFIX) :]
                if rid not in self._known:
                    return
                if gone and rid not in self._dead:
                    self._dead.add(rid)
                    self.version += 1
                elif not gone and rid in self._dead:
                    # A restarted robot process rejoins, from the tick it answers (it may
                    # not be ready for the tick in progress).
                    self._dead.discard(rid)
                    self._rejoined.add(rid)
        self._on_change()

    def dead(self) -> set[str]:
        with self._lock:
            return set(self._dead)

    def take_rejoined(self) -> set[str]:
        """Robots whose token came back since the last call (restarted processes)."""
        with self._lock:
            out, self._rejoined = self._rejoined, set()
            return out


@dataclass
class PlantStats:
    steps: int = 0
    control_ticks: int = 0
    truth_messages: int = 0
    lockstep_wait_s: float = 0.0
    command_timeouts: dict[str, int] = field(default_factory=dict)
    braked_ever: set[str] = field(default_factory=set)
    goal_reached: bool = False
    goal_time_s: float | None = None
    final_max_error_m: float | None = None
    # robots dead when the run's last step was published (None: the loop has not ended);
    # a robot whose process exits at the stop, before this process's account goes out,
    # did not die during the run (seen as a report difference between identical runs)
    dead_at_end: list[str] | None = None


class Plant:
    """State and loop of the plant (one instance per process; used by `main`)."""

    def __init__(self, rt: ProcessRuntime, scenario: Scenario) -> None:
        self.rt = rt
        self.sc = scenario
        self.ids = scenario.robot_ids()
        self.n = len(self.ids)
        self.index = {rid: i for i, rid in enumerate(self.ids)}
        rates = scenario.rates
        self.plant_hz = rates.plant_hz
        self.dt = 1.0 / rates.plant_hz
        self.steps_per_control = steps_per(rates.plant_hz, rates.control_hz, "plant/control")
        self.steps_per_camera = steps_per(rates.plant_hz, rates.camera_hz, "plant/camera")
        # poses (k, N, 3) of the k plant steps since the last Truth (sent with the next one
        # as substeps), filled in place: at most steps_per_camera - 1 between two Truths
        self._substeps = np.empty((self.steps_per_camera, self.n, 3))
        self._n_sub = 0
        steps_per(rates.camera_hz, rates.control_hz, "camera/control")
        self.final_step = max(1, round(scenario.duration_s * rates.plant_hz))
        self.unicycles = Unicycle(
            np.array([scenario.robot_by_id(rid).start for rid in self.ids],
                     dtype=float).reshape(self.n, 3), self.dt)
        # the unicycles' poses (N, 3) [x m, y m, phi rad]: a view, updated in place by a step
        self.poses = self.unicycles.poses
        goals = []
        for rid in self.ids:
            g = scenario.robot_by_id(rid).goal
            if g is None:
                raise ConfigError(
                    f"robot {rid}: no goal in the resolved scenario (expected a derived goal)"
                )
            goals.append(g)
        self.goals = np.array(goals, dtype=float).reshape(self.n, 2)
        self.commands = np.zeros((self.n, 2))
        self._braked_ids: list[str] = []  # ids braked in the current step, for Truth
        self.slots = [command_slot(rid) for rid in self.ids]
        self.lookahead_m = scenario.robot.lookahead_m
        self.unresponsive: set[str] = set()
        self.stats = PlantStats(command_timeouts=dict.fromkeys(self.ids, 0))
        self.stale_latched = [False] * self.n
        self.cmd_timeout_s = scenario.robot.command_timeout_s
        self.liveness = Liveness(self.ids, rt.mailbox.notify)
        self._truth_pub: Publisher | None = None
        # received commands are checked against the scenario and the plant's own tick
        # (a command may be as old as the command timeout, never for a later tick)
        self.bounds = Bounds.from_scenario(scenario, self.cmd_timeout_s)
        self.clock = TickClock(self.bounds.max_tick)
        self.clock.set(0)

    # -- wiring ----------------------------------------------------------------------------
    def declare(self) -> None:
        node = self.rt.node
        keys = self.rt.keys
        for g in self.sc.groups:
            for r in g.robots:
                self._subscribe_commands(keys.command(g.id, r.id), r.id)
        # history=True: tokens declared before this subscriber are reported too.
        node.watch_liveliness(keys.alive_all(), self.liveness.on_sample, history=True)
        self._truth_pub = node.publisher(keys.truth(), Category.TRUTH, "*")

    def _subscribe_commands(self, key: str, rid: str) -> None:
        mb, slot = self.rt.mailbox, command_slot(rid)

        def on_drop(msg: Command) -> None:
            # A command dropped by a fault settles the lockstep wait (deterministic).
            mb.settle(slot, msg.tick)

        self.rt.node.subscribe(
            key, Command, Category.COMMAND, rid, partial(mb.put, slot), on_drop=on_drop,
            check=command_check(self.bounds, self.clock, rid),
        )

    # -- helpers ---------------------------------------------------------------------------
    def _publish_truth(
        self, step: int, tick: int, control_tick: bool, final: bool, goal_reached: bool
    ) -> None:
        pub = self._truth_pub
        if pub is None:
            return
        msg = Truth(
            seq=pub.next_seq(),
            stamp=step * self.dt,
            tick=tick,
            sender=self.rt.name,
            robots=self.ids,
            poses=pose_rows(self.poses),
            commands=[(v, w) for v, w in self.commands.tolist()],
            substeps=pose_blocks(self._substeps[: self._n_sub]),
            plant_dt=self.dt,
            braked=self._braked_ids,
            control_tick=control_tick,
            final=final,
            goal_reached=goal_reached,
        )
        pub.put(msg)
        self._n_sub = 0
        self.stats.truth_messages += 1

    def _goal_errors(self) -> np.ndarray:
        """Distance (N,) [m] of each look-ahead point to its goal: `lookahead_points` and
        hypot as the analysis does them (the same floats), without its stacking."""
        p, g, ell = self.poses, self.goals, self.lookahead_m
        dx = p[:, 0] + ell * np.cos(p[:, 2]) - g[:, 0]
        dy = p[:, 1] + ell * np.sin(p[:, 2]) - g[:, 1]
        return np.asarray(np.hypot(dx, dy))

    def _set_commands(self, raw: list[tuple[float, float]], braked: list[int]) -> None:
        """raw: each robot's command (v [m/s], omega [rad/s]) in scenario order; braked: the
        rows braked to zero. Plain lists, so that a tick costs two numpy calls here, not
        one per robot (this runs on the lockstep critical path)."""
        cmds = saturate(np.array(raw, dtype=float), self.sc.robot.v_max,
                        self.sc.robot.omega_max)
        if braked:
            cmds[braked] = 0.0
        self.commands = cmds
        self.unicycles.set_commands(cmds)
        self._braked_ids = [self.ids[i] for i in braked]
        self.stats.braked_ever.update(self._braked_ids)

    def _commands_at(self, now_s: float, tick: int | None) -> None:
        """Choose the command of every robot at sim time `now_s` [s].

        tick given (lockstep): Command(tick) if it arrived, else the latest one held while it
        is younger than command_timeout_s. Age of a command = now - its tick's time."""
        mb = self.rt.mailbox
        dead = self.liveness.dead()
        raw: list[tuple[float, float]] = []
        braked: list[int] = []
        ctl_hz = self.sc.rates.control_hz
        for i, rid in enumerate(self.ids):
            slot = self.slots[i]
            msg = mb.get(slot, tick) if tick is not None else None
            if msg is None:
                msg = mb.latest(slot)
            # No command yet counts as a zero command sent at t = 0 (not braked at start-up).
            sent_s = 0.0 if msg is None else msg.tick / ctl_hz
            stale = (now_s - sent_s) >= self.cmd_timeout_s - 1e-9
            if rid in dead or rid in self.unresponsive or stale or msg is None:
                # A robot that has not spoken yet simply stands still (zero command).
                raw.append((0.0, 0.0))
                if stale or rid in dead or rid in self.unresponsive:
                    braked.append(i)
                if tick is None and stale and not self.stale_latched[i]:
                    # realtime: count each transition into "commands timed out".
                    self.stats.command_timeouts[rid] += 1
                self.stale_latched[i] = stale
                continue
            self.stale_latched[i] = False
            raw.append((msg.v, msg.omega))
        self._set_commands(raw, braked)

    def _lockstep_wait(self, tick: int) -> None:
        """Block until every live, responsive robot's Command(tick) is settled.

        The bookkeeping comes before the wait, while the robots compute: after it, it
        would add to every tick (the command that settles the wait is on the critical
        path of the whole fleet)."""
        mb = self.rt.mailbox
        t0 = time.monotonic()
        deadline = t0 + self.rt.config.lockstep_timeout_s
        if tick >= 2:
            mb.forget_before(tick - 1)  # nothing reads the entries of earlier ticks
        # Restarted robots, and robots that timed out earlier (frozen), rejoin the wait once
        # they answer a recent tick (Command(tick) itself cannot have arrived yet: the
        # camera pose of this tick is only now being published).
        self.unresponsive |= self.liveness.take_rejoined()
        for rid in list(self.unresponsive):
            m = mb.latest(self.slots[self.index[rid]])
            if m is not None and m.tick >= tick - 2:
                self.unresponsive.discard(rid)
        while not self.rt.stopping:
            version = self.liveness.version
            dead = self.liveness.dead()

            def abort(v: int = version) -> bool:
                return self.rt.stopping or self.liveness.version != v

            want = [slot for r, slot in zip(self.ids, self.slots, strict=True)
                    if r not in dead and r not in self.unresponsive]
            missing = mb.wait_settled(
                want, tick, timeout_s=max(0.0, deadline - time.monotonic()), abort=abort
            )
            if self.rt.stopping:
                break
            if self.liveness.version != version:
                continue  # somebody died: wait for the others only
            missing_set = set(missing)
            for rid, slot in zip(self.ids, self.slots, strict=True):
                if slot not in missing_set or rid in self.liveness.dead():
                    continue
                log.warning(
                    "robot %s sent no Command(tick=%d) within %s s: braking it and "
                    "carrying on", rid, tick, self.rt.config.lockstep_timeout_s
                )
                self.stats.command_timeouts[rid] += 1
                self.unresponsive.add(rid)
            break
        self.stats.lockstep_wait_s += time.monotonic() - t0

    # -- main loop -------------------------------------------------------------------------
    def run(self) -> None:
        rt = self.rt
        lockstep = rt.config.mode == "lockstep"
        spc = self.steps_per_control
        wall0 = time.monotonic()
        step_wall = self.dt / rt.config.rate_factor
        step = 0
        tick = 0
        self._publish_truth(0, 0, True, False, False)
        self.stats.control_ticks = 1
        while not rt.stopping:
            if lockstep and step % spc == 0:
                # Control tick `tick` just published: decide the commands held until the next.
                # Commands a delay fault held back and now due count first (lockstep: they
                # were received before this tick's wait could settle, so this is deterministic).
                self.rt.node.release_due(step * self.dt)
                self._lockstep_wait(tick)
                if rt.stopping:
                    break
                # Again after the wait: a delayed command due now may have come during it
                # (one sent for a lost pose carries that pose's older stamp), or before the
                # release above when this thread was slow to reach it: without this, whether
                # it counted at this tick depended on timing (seen in lockstep runs).
                self.rt.node.release_due(step * self.dt)
                self._commands_at(step * self.dt, tick)
            if not lockstep:
                # Pacing, not a test wait: sleep until this step's wall-clock deadline.
                delay = wall0 + (step + 1) * step_wall - time.monotonic()
                if delay > 0 and rt.wait_stop(delay):
                    break
                self.rt.node.release_due(step * self.dt)
                self._commands_at(step * self.dt, None)
                if step % spc == 0 and tick >= 2:
                    self.rt.mailbox.forget_before(tick - 1)
            self.unicycles.step()
            step += 1
            self.stats.steps = step
            control = step % spc == 0
            if control:
                tick += 1
                self.clock.set(tick)  # before the truth that lets robots act on it
                self.stats.control_ticks += 1
            final, reached = self._end_check(step, control)
            if final or step % self.steps_per_camera == 0:
                self._publish_truth(step, tick, control, final, reached)
            else:
                self._substeps[self._n_sub] = self.poses
                self._n_sub += 1
            if final:
                self.stats.dead_at_end = sorted(self.liveness.dead())
                break

    def _end_check(self, step: int, control: bool) -> tuple[bool, bool]:
        if control:
            err = self._goal_errors()
            if bool((err <= self.sc.goal_tolerance_m).all()):
                self.stats.goal_reached = True
                self.stats.goal_time_s = step * self.dt
                self.stats.final_max_error_m = float(err.max())
                return True, True
        if step >= self.final_step:
            self.stats.final_max_error_m = float(self._goal_errors().max())
            return True, False
        return False, False

    def metrics(self) -> None:
        s = self.stats
        total_timeouts = sum(s.command_timeouts.values())
        self.rt.publish_metrics(
            counters={
                "steps": s.steps,
                "control_ticks": s.control_ticks,
                "truth_messages": s.truth_messages,
                "command_timeouts": total_timeouts,
                "braked_robots": len(s.braked_ever),
            },
            extra={
                "sim_time_s": s.steps * self.dt,
                "steps": s.steps,
                "lockstep_wait_s": s.lockstep_wait_s,
                "command_timeouts": dict(s.command_timeouts),
                "goal": {
                    "reached": s.goal_reached,
                    "time_s": s.goal_time_s,
                    "final_max_error_m": s.final_max_error_m,
                },
                "braked_robots": sorted(s.braked_ever),
                "dead_robots": (s.dead_at_end if s.dead_at_end is not None
                                else sorted(self.liveness.dead())),
            },
            stamp=s.steps * self.dt,
        )


def main(config: ProcessConfig) -> int:
    """Run the plant until the run ends and Control(stop) (or a signal) arrives."""
    scenario = config.load_scenario()
    with ProcessRuntime(config, role="plant") as rt:
        rt.install_faults(scenario)
        plant = Plant(rt, scenario)
        plant.declare()
        rt.ready()
        rt.wait_start()
        try:
            if not rt.stopping:
                plant.run()
            # The run has ended (final truth published): stay until stop, a signal or the
            # orchestrator's token vanishing.
            while not rt.stopping:
                rt.wait_stop(3600.0)
        except DynamicsInputError as exc:  # the maths' own error, as the CLI's
            raise ConfigError(f"plant: {exc}") from exc
        finally:
            plant.metrics()
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """Parse arguments (the only place that does) and run `main`."""
    return run_cli("plant_sim", main, argv)
