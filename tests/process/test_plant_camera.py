"""The plant and the camera as real OS processes on a loopback Zenoh router; the test plays
the orchestrator (Control start/stop) and the robots (Command per control tick)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
import zenoh

from camera_sim.noise import camera_rng, noisy_poses
from fleet.net import ZenohEndpoints, free_loopback_port, open_session
from fleet.scenario import Scenario, scenario_from_data
from fleet.wire.keys import Keys
from fleet.wire.messages import Command, Control, Pose, ProcessMetrics, Truth, decode, encode
from plant_sim.dynamics import saturate, step_unicycle

pytestmark = [pytest.mark.process, pytest.mark.timeout(60)]

ROOT = Path(__file__).resolve().parents[2]
L = 0.06
OFFSETS = [(0.5, -0.25), (0.5, 0.25), (-0.5, 0.25), (-0.5, -0.25)]


def make_scenario(
    *, duration_s: float = 3.0, at_goal: bool = False, latency_s: float = 0.0
) -> Scenario:
    robots = []
    for k, (ox, oy) in enumerate(OFFSETS):
        px, py = -1.0 + ox, 0.0 + oy
        goal = (px, py) if at_goal else (px + 1.5, py)
        robots.append({"id": f"r{k + 1}", "start": [px - L, py, 0.0], "goal": list(goal)})
    return scenario_from_data(
        {
            "name": "plant_camera_test",
            "seed": 5,
            "duration_s": duration_s,
            "rates": {"plant_hz": 100.0, "camera_hz": 20.0, "control_hz": 10.0},
            "noise": {"position_std_m": 0.01, "heading_std_rad": 0.02, "latency_s": latency_s},
            "robot": {"lookahead_m": L, "command_timeout_s": 0.5},
            "groups": [{"id": "g1", "robots": robots}],
        }
    )


def policy(rid: str, tick: int) -> tuple[float, float]:
    """The test robots' commands: distinct per robot and tick; r1 asks for more than v_max."""
    k = int(rid[1:])
    v = 0.3 if k == 1 else 0.05 * k + 0.01 * (tick % 3)
    return (v, 0.4 * math.sin(0.3 * tick + k))


class Harness:
    """Orchestrator + robots played by the test over one router session."""

    def __init__(self, session: zenoh.Session, endpoint: str, tmp: Path, sc: Scenario) -> None:
        self.s = session
        self.endpoint = endpoint
        self.tmp = tmp
        self.sc = sc
        self.spc = round(sc.rates.plant_hz / sc.rates.control_hz)
        self.run = f"t{os.getpid()}x{free_loopback_port()}"
        self.keys = Keys(self.run)
        self.ids = sc.robot_ids()
        self.json = tmp / "scenario.json"
        self.json.write_text(sc.model_dump_json())
        self.lock = threading.Lock()
        self.truths: list[Truth] = []
        self.poses: list[Pose] = []
        self.metrics: dict[str, ProcessMetrics] = {}
        self.alive: set[str] = set()
        self.cond = threading.Condition(self.lock)
        self.procs: list[subprocess.Popen[bytes]] = []
        self.silent: set[str] = set()  # robots that do not answer
        self.hold: Callable[[str, int], bool] = lambda rid, tick: False
        self.held: list[tuple[str, int]] = []
        self.answered: dict[int, float] = {}
        self.per_tick: dict[int, int] = {}  # poses received per tick
        self._ents: list[Any] = []
        self.cmd_pubs = {
            r.id: session.declare_publisher(self.keys.command(g.id, r.id))
            for g in sc.groups
            for r in g.robots
        }
        self.ctl = session.declare_publisher(self.keys.control())
        self._ents += [
            session.liveliness().declare_subscriber(
                self.keys.alive_all(), self._on_alive, history=True
            ),
            session.declare_subscriber(self.keys.truth(), self._on_truth),
            session.declare_subscriber(f"{self.keys.root}/g/*/r/*/pose", self._on_pose),
            session.declare_subscriber(f"{self.keys.root}/metrics/*", self._on_metrics),
        ]

    # -- callbacks -------------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
            self.cond.notify_all()

    def _on_truth(self, sample: zenoh.Sample) -> None:
        t = decode(Truth, sample.payload.to_bytes())
        with self.cond:
            self.truths.extend(expand_truth(t, self.spc))
            self.cond.notify_all()

    def _on_metrics(self, sample: zenoh.Sample) -> None:
        m = decode(ProcessMetrics, sample.payload.to_bytes())
        with self.cond:
            self.metrics[m.name] = m
            self.cond.notify_all()

    def _on_pose(self, sample: zenoh.Sample) -> None:
        p = decode(Pose, sample.payload.to_bytes())
        with self.cond:
            self.poses.append(p)
            tick = p.tick
            self.per_tick[tick] = self.per_tick.get(tick, 0) + 1
            complete = tick not in self.answered and self.per_tick[tick] >= len(self.ids)
            if complete:
                self.answered[tick] = time.monotonic()
            self.cond.notify_all()
        if complete:
            # Lockstep robots: answer each control tick once, when all its poses are in.
            for rid in self.ids:
                if rid in self.silent:
                    continue
                if self.hold(rid, tick):
                    with self.cond:
                        self.held.append((rid, tick))
                        self.cond.notify_all()
                    continue
                self.send_command(rid, tick)

    # -- actions ---------------------------------------------------------------------------
    def send_command(self, rid: str, tick: int) -> None:
        v, w = policy(rid, tick)
        msg = Command(
            seq=tick,
            stamp=tick / self.sc.rates.control_hz,
            tick=tick,
            sender=f"robot-{rid}",  # a robot process's name: the plant checks the sender
            robot=rid,
            v=v,
            omega=w,
        )
        self.cmd_pubs[rid].put(encode(msg))

    def spawn(self, module: str, *extra: str) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"{module}.stderr", "wb")  # noqa: SIM115 - closed by the process end
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                module,
                "--run",
                self.run,
                "--scenario-json",
                str(self.json),
                "--connect",
                self.endpoint,
                *extra,
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
        self.procs.append(proc)
        return proc

    def stderr(self, module: str) -> str:
        return (self.tmp / f"{module}.stderr").read_text()

    def wait_for(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout_s)

    def start(self, *extra: str, camera: bool = True) -> float:
        """Spawn plant (and camera), wait for their tokens, publish Control(start)."""
        t0 = time.monotonic()
        self.spawn("plant_sim", *extra)
        names = {"plant"}
        if camera:
            self.spawn("camera_sim", *extra)
            names.add("camera")
        assert self.wait_for(lambda: names <= self.alive, 15.0), f"not alive: {names - self.alive}"
        up = time.monotonic() - t0
        self.control("start")
        return up

    def control(self, command: Literal["start", "stop"]) -> None:
        self.ctl.put(encode(Control(seq=0, stamp=0.0, sender="orchestrator", command=command)))

    def wait_final(self, timeout_s: float = 15.0) -> Truth:
        assert self.wait_for(lambda: bool(self.truths) and self.truths[-1].final, timeout_s)
        return self.truths[-1]

    def stop_and_collect(self, names: set[str]) -> None:
        self.control("stop")
        for p in self.procs:
            assert p.wait(10) == 0, f"exit code {p.returncode}"
        assert self.wait_for(lambda: names <= set(self.metrics), 5.0)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        for e in self._ents:
            e.undeclare()


@pytest.fixture
def router() -> Iterator[tuple[zenoh.Session, str]]:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    session = open_session(ZenohEndpoints(mode="router", listen=(endpoint,)))
    try:
        yield session, endpoint
    finally:
        session.close()


@pytest.fixture
def make_harness(
    router: tuple[zenoh.Session, str], tmp_path: Path
) -> Iterator[Callable[[Scenario], Harness]]:
    made: list[Harness] = []

    def make(sc: Scenario) -> Harness:
        h = Harness(router[0], router[1], tmp_path, sc)
        made.append(h)
        return h

    try:
        yield make
    finally:
        for h in made:
            h.close()


def expand_truth(t: Truth, spc: int) -> list[Truth]:
    """One Truth per plant step: the message's substeps (the plant batches the steps between
    camera images into one message) become their own Truth with the message's commands,
    which were held over the whole interval (camera images include every control tick)."""
    out = []
    n = len(t.substeps)
    for j, poses in enumerate(t.substeps):
        step = round((t.stamp - (n - j) * t.plant_dt) / t.plant_dt)
        out.append(t.model_copy(update={
            "poses": poses, "substeps": [], "stamp": step * t.plant_dt,
            "seq": t.seq * 1000 + j, "control_tick": step % spc == 0, "tick": step // spc,
            "final": False, "goal_reached": False,
        }))
    out.append(t.model_copy(update={"substeps": [], "seq": t.seq * 1000 + n}))
    return out


def replay(sc: Scenario, truths: list[Truth]) -> np.ndarray:
    """Integrate the test's own commands with step_unicycle; poses (S+1, N, 3)."""
    ids = sc.robot_ids()
    spc = round(sc.rates.plant_hz / sc.rates.control_hz)
    q = np.array([sc.robot_by_id(r).start for r in ids], dtype=float)
    out = [q]
    for step in range(1, len(truths)):
        tick = (step - 1) // spc
        u = saturate(np.array([policy(r, tick) for r in ids]), sc.robot.v_max, sc.robot.omega_max)
        q = step_unicycle(q, u, 1.0 / sc.rates.plant_hz)
        out.append(q)
    return np.array(out)


def test_lockstep_trajectory_camera_rate_noise_and_metrics(make_harness: Any) -> None:
    sc = make_scenario(duration_s=3.0)
    h = make_harness(sc)
    # Hold r2's Command(tick=2) back until we have seen that the plant waits for it.
    h.hold = lambda rid, tick: rid == "r2" and tick == 2
    up = h.start()
    assert h.wait_for(lambda: bool(h.held), 10.0)
    # Lockstep: with one command of tick 2 missing, nothing past step 20 may appear.
    assert not h.wait_for(lambda: any(t.stamp > 0.2 + 1e-9 for t in h.truths), 0.3)
    h.send_command("r2", 2)
    final = h.wait_final()
    h.stop_and_collect({"plant", "camera"})

    truths = sorted(h.truths, key=lambda t: t.seq)
    assert len(truths) == 301 and final.stamp == pytest.approx(3.0)
    assert not final.goal_reached
    for s, t in enumerate(truths):
        assert t.stamp == pytest.approx(s / 100.0)
        assert t.control_tick == (s % 10 == 0)
        assert t.tick == s // 10
        assert t.braked == []
    # Trajectory = step_unicycle of the commands sent (r1's v saturated to v_max).
    expected = replay(sc, truths)
    got = np.array([t.poses for t in truths])
    np.testing.assert_allclose(got, expected, atol=1e-9)
    assert truths[1].commands[0][0] == pytest.approx(sc.robot.v_max)

    # Camera: one image every 5 plant steps (20 Hz), tick = last control tick; none on the
    # final step (nobody acts on it).
    by_robot: dict[str, list[Pose]] = {}
    for p in h.poses:
        by_robot.setdefault(p.robot, []).append(p)
    for rid in h.ids:
        ps = sorted(by_robot[rid], key=lambda p: p.seq)
        assert [round(p.stamp * 100) for p in ps] == list(range(0, 300, 5))
        assert [p.tick for p in ps] == [round(p.stamp * 100) // 10 for p in ps]
    # Noise: exactly the seeded stream, and of the configured std.
    rng = camera_rng(sc.seed)
    err = []
    for s in range(0, 300, 5):
        meas = noisy_poses(np.array(truths[s].poses), rng, 0.01, 0.02)
        for i, rid in enumerate(h.ids):
            p = next(q for q in by_robot[rid] if round(q.stamp * 100) == s)
            np.testing.assert_allclose([p.x, p.y, p.phi], meas[i], atol=1e-12)
            err.append([p.x - truths[s].poses[i][0], p.y - truths[s].poses[i][1]])
    e = np.array(err).ravel()  # 480 samples: std estimate within ~3 %; allow 15 %
    assert np.std(e) == pytest.approx(0.01, rel=0.15)

    plant, camera = h.metrics["plant"], h.metrics["camera"]
    assert plant.extra["steps"] == 300 and plant.extra["sim_time_s"] == pytest.approx(3.0)
    assert plant.extra["command_timeouts"] == dict.fromkeys(h.ids, 0)
    assert camera.counters["poses_published"] == 60 * 4
    assert up < 10.0


def test_camera_latency_publishes_older_images_at_current_tick(make_harness: Any) -> None:
    sc = make_scenario(duration_s=1.0, latency_s=0.1)  # 2 camera images
    h = make_harness(sc)
    h.start()
    h.wait_final()
    h.stop_and_collect({"plant", "camera"})
    ps = sorted((p for p in h.poses if p.robot == "r1"), key=lambda p: p.seq)
    published_step = list(range(0, 100, 5))  # no image on the final step
    assert [round(p.stamp * 100) for p in ps] == [max(0, s - 10) for s in published_step]
    assert [p.tick for p in ps] == [s // 10 for s in published_step]


def test_dead_robot_is_braked_and_no_longer_awaited(make_harness: Any, router: Any) -> None:
    sc = make_scenario(duration_s=2.0)
    h = make_harness(sc)
    token = router[0].liveliness().declare_token(h.keys.alive("robot-r4"))
    h.hold = lambda rid, tick: rid == "r4" and tick >= 3
    h.start("--lockstep-timeout", "20")
    assert h.wait_for(lambda: ("r4", 3) in h.held, 10.0)
    t_kill = time.monotonic()
    token.undeclare()  # r4's process "dies"
    h.wait_final()
    assert time.monotonic() - t_kill < 5.0  # did not wait for the 20 s lockstep timeout
    h.stop_and_collect({"plant", "camera"})
    truths = sorted(h.truths, key=lambda t: t.seq)
    assert all("r4" not in t.braked for t in truths[:31])
    assert all(t.braked == ["r4"] for t in truths[31:])
    frozen = np.array([t.poses[3] for t in truths[31:]])
    assert (frozen == frozen[0]).all()
    assert all(t.commands[3] == (0.0, 0.0) for t in truths[31:])
    extra = h.metrics["plant"].extra
    assert extra["dead_robots"] == ["r4"] and extra["braked_robots"] == ["r4"]


def test_robot_gone_after_the_last_step_is_not_dead(make_harness: Any, router: Any) -> None:
    # A robot process that exits once the run is over (at the stop, before the plant's
    # account goes out) did not die during the run: dead_robots is what it was at the end.
    sc = make_scenario(duration_s=1.0)
    h = make_harness(sc)
    token = router[0].liveliness().declare_token(h.keys.alive("robot-r4"))
    h.start()
    h.wait_final()
    token.undeclare()
    time.sleep(1.0)  # the plant sees the token go (loopback: milliseconds)
    h.stop_and_collect({"plant", "camera"})
    assert h.metrics["plant"].extra["dead_robots"] == []


def test_silent_robot_times_out_once_and_is_braked(make_harness: Any) -> None:
    sc = make_scenario(duration_s=1.0)
    h = make_harness(sc)
    h.silent = {"r3"}
    h.start("--lockstep-timeout", "0.3")
    h.wait_final()
    h.stop_and_collect({"plant", "camera"})
    assert "robot r3 sent no Command(tick=0)" in h.stderr("plant_sim")
    assert h.metrics["plant"].extra["command_timeouts"] == {"r1": 0, "r2": 0, "r3": 1, "r4": 0}
    truths = sorted(h.truths, key=lambda t: t.seq)
    assert all(t.braked == ["r3"] for t in truths[1:])
    assert truths[-1].poses[2] == truths[0].poses[2]


def test_goal_reached_ends_the_run_deterministically(make_harness: Any) -> None:
    sc = make_scenario(duration_s=5.0, at_goal=True)
    h = make_harness(sc)
    h.silent = set(sc.robot_ids())  # nobody moves; lockstep timeouts keep it short
    h.start("--lockstep-timeout", "0.2", camera=False)
    final = h.wait_final()
    h.stop_and_collect({"plant"})
    assert final.goal_reached and final.control_tick and final.tick == 1
    goal = h.metrics["plant"].extra["goal"]
    assert goal["reached"] and goal["time_s"] == pytest.approx(0.1)
    assert goal["final_max_error_m"] == pytest.approx(0.0, abs=1e-12)


def test_realtime_follows_the_wall_clock(make_harness: Any) -> None:
    sc = make_scenario(duration_s=2.0)
    h = make_harness(sc)
    h.start("--mode", "realtime", "--rate-factor", "2")
    assert h.wait_for(lambda: bool(h.truths), 10.0)
    t_first = time.monotonic()
    h.wait_final()
    wall = time.monotonic() - t_first
    h.stop_and_collect({"plant", "camera"})
    assert wall == pytest.approx(2.0 / 2, abs=0.25)
    truths = sorted(h.truths, key=lambda t: t.seq)
    assert len(truths) == 201
    # Commands of the robots were applied (the test answers every tick).
    moving = [t for t in truths if t.commands[1][0] > 0]
    assert len(moving) > 150


def test_sigterm_exits_zero_with_metrics(make_harness: Any) -> None:
    sc = make_scenario(duration_s=5.0)
    h = make_harness(sc)
    h.silent = set(sc.robot_ids())  # the plant blocks in its tick-0 lockstep wait
    h.start("--lockstep-timeout", "30")
    assert h.wait_for(lambda: bool(h.truths) and len(h.poses) >= 4, 10.0)
    for p in h.procs:
        p.send_signal(signal.SIGTERM)
    for p in h.procs:
        assert p.wait(10) == 0
    assert h.wait_for(lambda: {"plant", "camera"} <= set(h.metrics), 5.0)
    assert h.metrics["plant"].extra["steps"] == 0
