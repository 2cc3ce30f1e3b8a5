"""The recorder process: every message of a run into ``<out>/run.mcap``, plus Foxglove views.

One raw subscriber on ``fleet/<run>/**`` (the only process allowed one). The Zenoh callback
only copies (key, payload, receive time) into a bounded queue; a writer thread owns the MCAP
writer, derives the visual topics (see `recorder.foxglove`) and writes. The file is finalised
(summary and footer) on Control(stop), SIGINT or SIGTERM; a peer dying does not stop it.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from fleet.errors import ConfigError, FleetError, RecordingError, TransportError
from fleet.keys import Category
from fleet.messages import Telemetry, Truth, decode
from fleet.process import ProcessConfig, ProcessRuntime, build_parser, config_from_args
from recorder import foxglove
from recorder.mcap_io import RecordingWriter, sim_ns

RECORDING_NAME = "run.mcap"
# A Zenoh callback waits at most this long for room in a full queue before dropping [s]:
# back-pressure instead of unbounded memory, but never a hang at shutdown.
_PUT_TIMEOUT_S = 1.0
# How long the writer thread sleeps waiting for work before checking for shutdown [s].
_POLL_S = 0.1
# `"stamp":<number>` in a fleet message: read without parsing the whole JSON.
_STAMP_RE = re.compile(rb'"stamp":(-?[0-9.eE+-]+)')
_SENTINEL = None


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder settings.

    process: the common process configuration; out_dir: directory of ``run.mcap`` (created);
    scene_hz: rate of ``/scene`` and ``/plot/edges`` [Hz of simulated time] (0 = off);
    linger_s: after stop/signal, keep recording late messages (e.g. other processes'
    metrics) until `quiet_s` [s, wall] pass without one, at most `linger_s` [s, wall];
    queue_max: bound of the receive queue [messages]; nice: added to the process's
    scheduling niceness (the recorder is an observer: under CPU contention the control loop's
    processes go first, the recorder catches up while they wait; 0 = unchanged)."""

    process: ProcessConfig
    out_dir: str
    scene_hz: float = 10.0
    linger_s: float = 1.0
    quiet_s: float = 0.2
    queue_max: int = 100_000
    nice: int = 10

    @property
    def path(self) -> Path:
        return Path(self.out_dir) / RECORDING_NAME


def stamp_of(payload: bytes) -> float | None:
    """The simulated stamp [s] of a fleet message's JSON bytes (None if absent)."""
    m = _STAMP_RE.search(payload, 0, 256)
    if m is None:
        return None
    try:
        v = float(m.group(1))
    except ValueError:
        return None
    return v if math.isfinite(v) else None


class Recorder:
    """Receive queue + writer thread around one `RecordingWriter`.

    `on_sample` runs in Zenoh threads (cheap: one queue put); everything else runs in the
    writer thread until `close()`, which drains the queue and finalises the file."""

    def __init__(
        self,
        writer: RecordingWriter,
        builder: foxglove.SceneBuilder | None,
        *,
        scene_hz: float,
        queue_max: int,
    ) -> None:
        self.writer = writer
        self.keys = writer.keys
        self.builder = builder
        self._scene_period = 1.0 / scene_hz if scene_hz > 0 else math.inf
        self._next_scene = -math.inf
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(maxsize=queue_max)
        self._accepting = True
        self.last_rx = time.monotonic()
        self.dropped = 0
        self.received = 0
        self.derived = 0
        self.max_queue = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)

    # -- Zenoh side ------------------------------------------------------------------------
    def on_sample(self, sample: zenoh.Sample) -> None:
        if not self._accepting:
            return
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
        self.last_rx = time.monotonic()
        try:
            self._queue.put(item, timeout=_PUT_TIMEOUT_S)
        except queue.Full:
            self.dropped += 1

    # -- writer thread ---------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            while True:
                try:
                    item = self._queue.get(timeout=_POLL_S)
                except queue.Empty:
                    continue
                if item is _SENTINEL:
                    return
                self.max_queue = max(self.max_queue, self._queue.qsize() + 1)
                self.handle(*item)
        except BaseException as exc:  # recorded; the main thread still finalises the file
            self.error = exc

    def handle(self, key: str, payload: bytes, log_ns: int) -> None:
        """Record one received message and whatever views it triggers (writer thread)."""
        stamp = stamp_of(payload)
        cat = self.writer.write_sample(key, payload, log_ns, stamp)
        self.received += 1
        if self.builder is None:
            return
        if cat == Category.TRUTH:
            if stamp is None or (stamp < self._next_scene and b'"final":true' not in payload):
                return
            try:
                truth = decode(Truth, payload, key=key)
            except TransportError:
                return
            self._next_scene = truth.stamp + self._scene_period * (1 - 1e-6)
            pub = sim_ns(truth.stamp)
            self.writer.write_json(
                foxglove.SCENE_TOPIC,
                foxglove.SCENE_SCHEMA_NAME,
                foxglove.scene_schema_bytes(),
                self.builder.scene_update(truth, log_ns),
                log_ns,
                pub,
            )
            self.writer.write_json(
                foxglove.EDGES_TOPIC,
                foxglove.EDGES_SCHEMA_NAME,
                foxglove.edges_schema_bytes(),
                self.builder.edge_plot(truth),
                log_ns,
                pub,
            )
            self.derived += 2
        elif cat == Category.TELEMETRY:
            try:
                tel = decode(Telemetry, payload, key=key)
            except TransportError:
                return
            self.writer.write_json(
                foxglove.h_topic(tel.robot),
                foxglove.H_SCHEMA_NAME,
                foxglove.h_schema_bytes(),
                foxglove.h_plot(tel),
                log_ns,
                sim_ns(tel.stamp),
            )
            self.derived += 1

    # -- end -------------------------------------------------------------------------------
    def linger(self, quiet_s: float, max_s: float) -> None:
        """Keep recording until `quiet_s` pass without a message, at most `max_s` [s]."""
        deadline = time.monotonic() + max_s
        while True:
            now = time.monotonic()
            if now >= deadline or now - self.last_rx >= quiet_s:
                return
            time.sleep(min(quiet_s / 4, deadline - now))

    def close(self, extra: dict[str, str] | None = None) -> None:
        """Stop accepting, write what is queued, finalise the file (always closes it)."""
        self._accepting = False
        try:
            if self._thread.is_alive():
                # The sentinel queues behind everything received: nothing is lost.
                self._queue.put(_SENTINEL)
                self._thread.join()
            else:
                # The thread died (error) or never ran: write the backlog here.
                while True:
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        break
                    if item is not _SENTINEL:
                        self.handle(*item)
        finally:
            self.writer.finish(extra)

    def summary(self) -> dict[str, Any]:
        """Counts for the final metrics: messages/bytes by category, drops, queue peak."""
        return {
            "path": str(self.writer.path),
            "recorded": {
                k: {"messages": v[0], "bytes": v[1]} for k, v in self.writer.counts.items()
            },
            "received": self.received,
            "derived": self.derived,
            "dropped": self.dropped,
            "max_queue": self.max_queue,
            "error": repr(self.error) if self.error else None,
            "cpu_s": time.process_time(),
        }


def main(config: RecorderConfig) -> int:
    """Record the run until Control(stop), SIGINT or SIGTERM. Returns 0, or the
    RecordingError exit code if the writer failed (the file is finalised either way)."""
    pc = config.process
    scenario = pc.load_scenario()
    if config.scene_hz < 0 or config.linger_s < 0 or config.quiet_s < 0:
        raise ConfigError("recorder: --scene-hz, --linger and --quiet must be >= 0")
    if config.nice > 0:
        # Best effort: a platform without nice() only loses the priority hint.
        with contextlib.suppress(OSError, AttributeError):
            os.nice(config.nice)
    with ProcessRuntime(pc, role="recorder") as rt:
        writer = RecordingWriter(
            config.path,
            run=pc.run,
            scenario_json=scenario.model_dump_json(),
            chunk_size=256 * 1024,
            created_ns=time.time_ns(),
        )
        rec = Recorder(
            writer,
            foxglove.SceneBuilder(scenario),
            scene_hz=config.scene_hz,
            queue_max=config.queue_max,
        )
        rec.start()
        try:
            rt.node.subscribe_raw(rt.keys.everything(), rec.on_sample)
            rt.ready()
            while not rt.stopping and rec.alive:
                rt.wait_stop(0.5)
            rec.linger(config.quiet_s, config.linger_s)
        finally:
            rec.close({"dropped": str(rec.dropped), "ended_by": "stop" if rt.stopping else "error"})
        info = rec.summary()
        counters = {
            "recorded_messages": sum(v[0] for v in writer.counts.values()),
            "recorded_bytes": sum(v[1] for v in writer.counts.values()),
            "dropped": rec.dropped,
            "max_queue": rec.max_queue,
        }
        rt.publish_metrics(counters=counters, extra=info, stamp=_last_stamp(writer))
    if rec.error is not None:
        raise RecordingError(f"recorder: writing {config.path} failed: {rec.error!r}")
    return 0


def _last_stamp(writer: RecordingWriter) -> float:
    hi = writer.sim_range[1]
    return hi if math.isfinite(hi) else 0.0


def build_recorder_parser() -> argparse.ArgumentParser:
    p = build_parser("recorder")
    p.add_argument("--out", required=True, metavar="DIR", help="directory of run.mcap")
    p.add_argument("--scene-hz", type=float, default=10.0, help="/scene rate [Hz sim time]")
    p.add_argument("--linger", type=float, default=1.0, help="max wait for late messages [s]")
    p.add_argument("--quiet", type=float, default=0.2, help="quiet period ending the wait [s]")
    p.add_argument("--nice", type=int, default=10, help="niceness increment (0 = none)")
    return p


def config_from_recorder_args(args: argparse.Namespace) -> RecorderConfig:
    return RecorderConfig(
        process=config_from_args(args),
        out_dir=args.out,
        scene_hz=args.scene_hz,
        linger_s=args.linger,
        quiet_s=args.quiet,
        nice=args.nice,
    )


def cli(argv: list[str] | None = None) -> int:
    """Parse arguments, run, and turn a FleetError into its message and exit code."""
    args = build_recorder_parser().parse_args(argv)
    try:
        return main(config_from_recorder_args(args))
    except FleetError as exc:
        print(f"recorder: {exc}", flush=True)
        return exc.exit_code


__all__ = ["RECORDING_NAME", "Recorder", "RecorderConfig", "cli", "main", "stamp_of"]
