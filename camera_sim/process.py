"""The camera process: turns ground truth into noisy, optionally delayed, per-robot poses.

On every `Truth` that falls on the camera schedule (every plant_hz / camera_hz plant steps)
it takes one image: a noisy measurement of every robot, drawn in scenario order from
`camera_rng(scenario.seed)`. It publishes, for every robot, the image taken `latency_s`
earlier (rounded to camera ticks; the earliest image until that many exist) with the
current truth tick and the stamp of the image (see docs/DESIGN.md).

The truth subscriber's callback draws and publishes at once, on the thread that delivers
the truth (fleet.net.node: a fleet process's callbacks run on Zenoh's receiving thread); it
waits for no other message, and a put only queues for Zenoh's transmit thread. Handing each
truth to the main thread instead cost one more context switch per control tick on the
lockstep critical path.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Sequence

import numpy as np

from camera_sim.noise import NoiseInputError, camera_rng, noisy_poses
from fleet.errors import ConfigError, FleetError
from fleet.net import Publisher
from fleet.runtime import ProcessConfig, ProcessRuntime, run_cli
from fleet.scenario import Scenario
from fleet.wire.checks import Bounds, TickClock, truth_check
from fleet.wire.keys import Category
from fleet.wire.messages import Pose, Truth

log = logging.getLogger(__name__)

# How long the main thread sleeps between checks of `stopping` [s] (a stop also wakes it).
_IDLE_WAIT_S = 1.0


def camera_schedule(plant_hz: float, camera_hz: float, latency_s: float) -> tuple[int, int]:
    """(plant steps per camera image, latency in camera images) for the given rates [Hz]
    and latency [s]. ConfigError when plant_hz is not a multiple of camera_hz."""
    ratio = plant_hz / camera_hz
    every = round(ratio)
    if every < 1 or abs(ratio - every) > 1e-9 * max(1.0, ratio):
        raise ConfigError(
            f"plant_hz {plant_hz} is not an integer multiple of camera_hz {camera_hz}"
        )
    return int(every), round(latency_s * camera_hz)


class Camera:
    """Measurement pipeline of the camera (one instance per process; used by `main`)."""

    def __init__(self, rt: ProcessRuntime, scenario: Scenario) -> None:
        self.rt = rt
        self.sc = scenario
        self.ids = scenario.robot_ids()
        self.plant_hz = scenario.rates.plant_hz
        self.every, self.lag = camera_schedule(
            scenario.rates.plant_hz, scenario.rates.camera_hz, scenario.noise.latency_s
        )
        self.rng = camera_rng(scenario.seed)
        # Images (stamp [s], noisy poses (N, 3)); the oldest is the one published.
        self.images: deque[tuple[float, np.ndarray]] = deque(maxlen=self.lag + 1)
        self.error: FleetError | None = None  # raised by `handle` in the callback thread
        # held while a truth is handled: the final metrics wait for an image in flight
        self._busy = threading.Lock()
        self._closed = False
        self.pubs: list[Publisher] = []
        self.order: np.ndarray | None = None  # truth row of each scenario robot
        self.truth_received = 0
        self.images_taken = 0
        self.poses_published = 0

    def declare(self) -> None:
        node, keys = self.rt.node, self.rt.keys
        for g in self.sc.groups:
            for r in g.robots:
                self.pubs.append(node.publisher(keys.pose(g.id, r.id), Category.POSE, r.id))
        # ground truth is checked at decode against the scenario (robots, field, limits)
        # and the camera's clock, the tick of the last truth it accepted
        bounds = Bounds.from_scenario(self.sc)
        node.subscribe(keys.truth(), Truth, Category.TRUTH, "plant", self._on_truth,
                       check=truth_check(bounds, TickClock(bounds.max_tick)))

    def _rows(self, truth: Truth) -> np.ndarray:
        if self.order is None:
            if truth.robots == self.ids:
                self.order = np.arange(len(self.ids))
            else:
                where = {rid: i for i, rid in enumerate(truth.robots)}
                missing = [rid for rid in self.ids if rid not in where]
                if missing:
                    raise ConfigError(f"camera: truth lacks robots {missing}")
                self.order = np.array([where[rid] for rid in self.ids])
        return self.order

    def handle(self, truth: Truth) -> None:
        """Take an image if `truth` is on the camera schedule and publish every robot's pose."""
        self.truth_received += 1
        if truth.final:
            # Nobody acts on the last step (the plant stops there); an image would only make
            # the robots' tick counts depend on how fast Control(stop) arrives.
            return
        step = round(truth.stamp * self.plant_hz)
        if step % self.every != 0:
            return
        poses = np.asarray(truth.poses, dtype=float)[self._rows(truth)]
        noise = self.sc.noise
        image = noisy_poses(poses, self.rng, noise.position_std_m, noise.heading_std_rad)
        self.images.append((truth.stamp, image))
        self.images_taken += 1
        stamp, shown = self.images[0]
        sender, tick = self.rt.name, truth.tick
        for pub, rid, (x, y, phi) in zip(self.pubs, self.ids, shown.tolist(), strict=True):
            pub.put(Pose(seq=pub.next_seq(), stamp=stamp, tick=tick, sender=sender, robot=rid,
                         x=x, y=y, phi=phi))
        self.poses_published += len(self.ids)

    def _on_truth(self, truth: Truth) -> None:
        # no wait for Control(start) here: truth only flows once the plant has started
        with self._busy:
            if self.error is not None or self._closed:
                return
            try:
                self.handle(truth)
            except FleetError as exc:  # bad input ends the process (raised again by `run`)
                self.error = exc
                self.rt.request_stop()
            except NoiseInputError as exc:  # the maths' own error, as the CLI's
                self.error = ConfigError(f"camera: {exc}")
                self.rt.request_stop()

    def run(self) -> None:
        """Wait for the stop; the truth callback does the work. Raises its error, if any."""
        while not self.rt.stopping:
            self.rt.wait_stop(_IDLE_WAIT_S)
        if self.error is not None:
            raise self.error

    def metrics(self) -> None:
        """Publish the final account, after the image in flight (if any); no image after."""
        with self._busy:
            self._closed = True
        self.rt.publish_metrics(
            counters={
                "truth_received": self.truth_received,
                "images": self.images_taken,
                "poses_published": self.poses_published,
            },
            extra={
                "steps_per_image": self.every,
                "latency_images": self.lag,
                "latency_s": self.lag / self.sc.rates.camera_hz,
            },
        )


def main(config: ProcessConfig) -> int:
    """Run the camera until Control(stop) or a signal."""
    scenario = config.load_scenario()
    with ProcessRuntime(config, role="camera") as rt:
        # Camera dropouts act at the robot's pose subscription (so a lockstep tick settles);
        # the camera's own input (ground truth) is never faulted: installed for uniformity.
        rt.install_faults(scenario)
        cam = Camera(rt, scenario)
        cam.declare()
        unmatched = rt.ready(cam.pubs)
        if unmatched:
            log.warning(
                "no subscriber yet for %d pose key(s), e.g. %s", len(unmatched), unmatched[0].key
            )
        try:
            rt.wait_start()
            cam.run()
        finally:
            cam.metrics()
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """Parse arguments (the only place that does) and run `main`."""
    return run_cli("camera_sim", main, argv)
