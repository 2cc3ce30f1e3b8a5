"""The recorder process: every message of a run into ``<out>/run.mcap``, plus Foxglove views.

One raw subscriber on ``fleet/<run>/**`` (the only process allowed one), with a Zenoh FIFO
channel instead of a Python callback: Zenoh's threads queue samples without taking the GIL,
and the writer thread drains the channel in batches every `poll_s` (tens of wake-ups per
second instead of one per message). The writer thread owns the MCAP writer and writes every
message as received, with the visual topics (see `recorder.foxglove`) derived in the same
batch (or, with `defer_views`, from the kept truth/telemetry payloads when the file is
finalised: measured slower, because the orchestrator waits for the recorder to finish). The
file is finalised (summary, footer) on Control(stop), SIGINT, SIGTERM or the orchestrator's
token going; a peer dying does not stop it. Until then chunks go to the file at least every
second (recorder.mcap_io), so a killed recorder loses at most that.

The writer thread, where the recorder's CPU time goes, runs at idle priority
(recorder.priority); the main thread and Zenoh's keep the normal one, so that a stop or the
orchestrator's token going is seen at once however busy the host is, and the shutdown (the
final drain, the summary, the metrics) runs on the main thread, with the writer thread
raised back where the system allows. With `--progress FILE` it keeps FILE up to date with
how far it has got (recorder.progress): the orchestrator waits while that advances before
it would terminate it.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh

from fleet.errors import ConfigError, OutputError, RecordingError, TransportError
from fleet.runtime import ProcessConfig, ProcessRuntime
from fleet.scenario import Scenario
from fleet.wire.keys import ROS2_BRIDGE, Category, Keys
from fleet.wire.messages import Telemetry, Truth, decode
from recorder import foxglove, frames
from recorder.log_clock import LogClock, LogTime, stamp_of
from recorder.logs_intake import LogIntake
from recorder.mcap_io import RecordingWriter, sim_ns
from recorder.priority import lower_priority, raise_priority
from recorder.progress import ProgressFile, State
from recorder.ros2_cmd import cdr_channels
from recorder.screen import RecordScreen

RECORDING_NAME = "run.mcap"
# A Zenoh callback waits at most this long for room in a full queue before dropping [s]:
# back-pressure instead of unbounded memory, but never a hang at shutdown.
_PUT_TIMEOUT_S = 1.0
# How long the writer thread sleeps between drains of the receive channel [s]: batching is
# what makes the recorder cheap (with --log-time wall, log_time is the drain time).
_POLL_S = 0.02
_SENTINEL = None
Intake = Literal["fifo", "callback", "discard", "logs"]
INTAKES: tuple[Intake, ...] = ("fifo", "callback", "discard", "logs")


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder settings.

    process: the common process configuration; out_dir: directory of ``run.mcap`` (created);
    scene_hz: rate of ``/scene`` and ``/plot/edges`` [Hz of simulated time] (0 = off);
    linger_s: after stop/signal, keep recording late messages (e.g. other processes'
    metrics) until `quiet_s` [s, wall] pass without one, at most `linger_s` [s, wall];
    queue_max: bound of the receive queue [messages]; sched: "idle" (Linux SCHED_IDLE for
    the writer thread: it only runs on CPU time nobody else wants; it is an observer, and in
    a lockstep run it catches up while the fleet waits on messages; if it falls a whole queue
    behind,
    Zenoh's back-pressure slows the fleet instead of losing data) or "nice" (add `nice` to
    the niceness; also the fallback where SCHED_IDLE is unavailable); nice: that increment
    (0 = unchanged);
    defer_views: derive /scene and the plots at finalisation instead of during the run;
    poll_s: period of the batch drain [s, wall]; intake: "fifo" (Zenoh FIFO channel drained
    in batches), "callback" (a Python callback per message into a queue; for comparison) or
    "discard" (subscribe to the whole key space into a one-slot Zenoh ring that is never
    read: every message is routed to this process and dropped in Zenoh's own threads, none
    is written; it measures what the subscription alone costs a run, bench/bench_recorder)
    or "logs" (read the fleet's publish logs in directory `logs`: recorder.logs_intake;
    once run.mcap is finalised without error they are deleted, unless `keep_logs`);
    progress: path of the progress file (recorder.progress; None: none); flush_s: the
    longest a message waits before its chunk goes to the file [s, wall]; log_time: the
    recording's log time, "sim" (simulated stamps, as the live view) or "wall" (receive
    time; recorder.log_clock)."""

    process: ProcessConfig
    out_dir: str
    scene_hz: float = 10.0
    linger_s: float = 1.0
    quiet_s: float = 0.2
    queue_max: int = 100_000
    sched: Literal["idle", "nice"] = "idle"
    nice: int = 10
    defer_views: bool = False
    poll_s: float = _POLL_S
    intake: Intake = "fifo"
    progress: str | None = None
    flush_s: float = 1.0
    logs: str | None = None
    keep_logs: bool = False
    log_time: LogTime = "sim"

    @property
    def path(self) -> Path:
        return Path(self.out_dir) / RECORDING_NAME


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
        defer_views: bool = False,
        poll_s: float = _POLL_S,
        progress: ProgressFile | None = None,
        lower: tuple[Literal["idle", "nice"], int] | None = None,
    ) -> None:
        self.writer = writer
        self.clock = LogClock(writer.log_time)
        # (sched, nice) the writer thread lowers itself to (lower_priority), and the result
        self._lower = lower
        # checks a subscribed sample before it is recorded (recorder.screen); None: record
        # everything (the publish-log intake: each log is its publisher's own)
        self.screen: Callable[[str, bytes], str | None] | None = None
        self.priority = "unchanged"
        self.progress = progress
        self.state: State = "recording"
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
        self.defer_views = defer_views
        self._poll_s = poll_s
        # (key, payload, log_ns) of the truth/telemetry messages the views need, kept until
        # finalisation when defer_views is set
        self._deferred: list[tuple[str, bytes, int, float | None]] = []
        self._channel: Any = None
        self._subscriber: Any = None
        self._logs: LogIntake | None = None
        self._closing = threading.Event()
        self.metrics_seen: set[str] = set()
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

    def attach(self, subscriber: Any) -> None:
        """Pull from a Zenoh subscriber declared with a FifoChannel handler (`try_recv`)
        instead of receiving `on_sample` callbacks. Call before `start`."""
        self._subscriber = subscriber
        # the handler outlives the subscriber: after undeclare it still yields what was queued
        self._channel = subscriber.handler

    def attach_logs(self, logs: LogIntake) -> None:
        """Read the fleet's publish logs instead of a Zenoh intake. Call before `start`."""
        self._logs = logs

    @property
    def logs(self) -> LogIntake | None:
        return self._logs

    def _drain_logs(self, final: bool = False) -> int:
        """Handle what the publish logs completed since the last call (`final`: to the end
        of every file); returns how many."""
        if self._logs is None:
            return 0
        batch = self._logs.final() if final else self._logs.poll()
        for i, m in enumerate(batch):
            self.handle(m.key, m.payload, m.log_ns, m.stamp)
            if i % 256 == 255:
                self.report()
        if batch:
            self.last_rx = time.monotonic()
            self.max_queue = max(self.max_queue, len(batch))
        self.report()
        return len(batch)

    def _drain(self, max_n: int | None = 2000, *, yield_on_close: bool = False) -> int:
        """Handle what is queued in the attached channel (at most `max_n`, so that a
        saturated channel still lets the loop see a close; with `yield_on_close`, none after
        `close` began: the closing thread takes over); returns how many."""
        if self._logs is not None:
            return 0 if yield_on_close and self._closing.is_set() else self._drain_logs()
        n = 0
        ch = self._channel
        while max_n is None or n < max_n:
            if yield_on_close and self._closing.is_set():
                break
            try:
                sample = ch.try_recv()
            except zenoh.ZError:  # empty and closed (subscriber undeclared)
                break
            if sample is None:
                break
            self.handle(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
            n += 1
            if n % 256 == 0:
                self.report()
        if n:
            self.last_rx = time.monotonic()
            self.max_queue = max(self.max_queue, n)
        self.report()
        return n

    def report(self, state: State | None = None) -> None:
        """Update the progress file (throttled; at once on a new state)."""
        if state is not None:
            self.state = state
        if self.progress is not None:
            hi = self.writer.sim_range[1]
            self.progress.update(self.state, self.writer.written,
                                 hi if math.isfinite(hi) else None)

    # -- writer thread ---------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        if self._lower is not None:  # this thread only: policy and niceness are per thread
            self.priority = lower_priority(*self._lower)
        if self._channel is not None or self._logs is not None:
            try:
                # The final drain is the closing thread's (`close`): it runs at a priority
                # this one may not get back (recorder.priority).
                while not self._closing.is_set():
                    # a log poll costs a read of every file: polled at the period only
                    if not self._drain(yield_on_close=True) or self._logs is not None:
                        self.writer.maybe_flush()
                        self._closing.wait(self._poll_s)
            except BaseException as exc:  # recorded; the main thread still finalises the file
                self.error = exc
            return
        try:
            while True:
                try:
                    item = self._queue.get(timeout=_POLL_S)
                except queue.Empty:
                    self.writer.maybe_flush()
                    continue
                if item is _SENTINEL:
                    return
                self.max_queue = max(self.max_queue, self._queue.qsize() + 1)
                self.handle(*item)
        except BaseException as exc:  # recorded; the main thread still finalises the file
            self.error = exc

    def handle(self, key: str, payload: bytes, log_ns: int,
               stamp: float | None = None) -> None:
        """Record one received message and whatever views it triggers (writer thread).
        `stamp`: its simulated stamp [s] when known (publish logs), else read from it."""
        screen = self.screen
        if screen is not None and screen(key, payload) is not None:
            return  # not what the fleet accepts from the key's writer (recorder.screen)
        if stamp is None:
            stamp = stamp_of(payload)
        log_ns = self.clock.log_ns(log_ns, stamp)  # simulated time unless --log-time wall
        cat = self.writer.write_sample(key, payload, log_ns, stamp)
        self.received += 1
        if cat == Category.METRICS:
            self.metrics_seen.add(key.rsplit("/", 1)[-1])
        if self.builder is None:
            return
        if self.defer_views:
            if cat == Category.TELEMETRY or (
                cat == Category.TRUTH
                and stamp is not None
                and (stamp >= self._next_scene or b'"final":true' in payload)
            ):
                if cat == Category.TRUTH and stamp is not None:
                    self._next_scene = stamp + self._scene_period * (1 - 1e-6)
                self._deferred.append((key, payload, log_ns, stamp))
            return
        self._derive(key, payload, log_ns, stamp, cat)

    def _derive(
        self, key: str, payload: bytes, log_ns: int, stamp: float | None, cat: str,
        *, decimate: bool = True,
    ) -> None:
        """Write the views one truth/telemetry message triggers (`decimate`: apply the scene
        rate here; deferred messages were decimated when they were kept)."""
        if self.builder is None:
            return
        if cat == Category.TRUTH:
            if decimate and (
                stamp is None or (stamp < self._next_scene and b'"final":true' not in payload)
            ):
                return
            try:
                truth = decode(Truth, payload, key=key)
            except TransportError:
                return
            if decimate:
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
            self._frames(truth, log_ns, pub)
            self.derived += 3 + len(truth.robots)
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
    def _frames(self, truth: Truth, log_ns: int, pub: int) -> None:
        """/tf (world -> every robot's base_footprint) and /plot/<robot>/speed alongside
        each scene (recorder.frames); transforms are stamped like the scene's entities, with
        the log time (the recording's playback clock), the simulated time is publish_time."""
        self.writer.write_json(frames.TF_TOPIC, frames.TF_SCHEMA_NAME, frames.tf_schema_bytes(),
                               frames.frame_transforms(truth, log_ns), log_ns, pub)
        for rid, plot in frames.speed_plots(truth):
            self.writer.write_json(frames.speed_topic(rid), frames.SPEED_SCHEMA_NAME,
                                   frames.speed_schema_bytes(), plot, log_ns, pub)

    def linger(self, quiet_s: float, max_s: float, expected: set[str] | None = None) -> None:
        """Keep recording at most `max_s` [s]: until the metrics of every process in
        `expected` are recorded or, without `expected`, until `quiet_s` pass without a
        message. (Processes publish metrics when their loop notices the stop, which can take
        longer than a quiet period; a dead one never does, hence the bound.)"""
        deadline = time.monotonic() + max_s
        while True:
            now = time.monotonic()
            if now >= deadline:
                return
            if expected is not None:
                if expected <= self.metrics_seen:
                    return
            elif now - self.last_rx >= quiet_s:
                return
            time.sleep(min(quiet_s / 4, deadline - now))

    def close(self, extra: dict[str, str] | None = None) -> None:
        """Stop accepting, write what is queued, finalise the file (always closes it)."""
        self._accepting = False
        try:
            if self._logs is not None:
                self._closing.set()
                if self._thread.is_alive():
                    self._thread.join()
                self._drain_logs(final=True)
            elif self._channel is not None:
                # no new samples from here on; the thread drains what is queued, then ends
                with contextlib.suppress(Exception):
                    self._subscriber.undeclare()
                self._closing.set()
                if self._thread.is_alive():
                    self._thread.join()
                self._drain(max_n=None)
            elif self._thread.is_alive():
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
            self._derive_deferred()
        finally:
            self.writer.finish({**self.clock.metadata(), **(extra or {})})
        self.report("finalised")

    def _derive_deferred(self) -> None:
        """Write the views of the messages kept during the run (defer_views)."""
        deferred, self._deferred = self._deferred, []
        for key, payload, log_ns, stamp in deferred:
            cat = Category.TRUTH if key.endswith("/plant/truth") else Category.TELEMETRY
            self._derive(key, payload, log_ns, stamp, cat, decimate=False)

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
            **({"logs": {"files": self._logs.files, "errors": self._logs.errors}}
               if self._logs is not None else {}),
        }


def main(config: RecorderConfig) -> int:
    """Record the run until Control(stop), SIGINT, SIGTERM or the orchestrator's token
    going. Returns 0; a writer that failed is a RecordingError, one that found no space (or
    no write access) an OutputError (both exit 7; the file is finalised as far as it can
    be)."""
    try:
        return _record(config)
    except OSError as exc:
        raise OutputError(f"{config.path}: cannot be written: {exc.strerror or exc}") from exc


def _record(config: RecorderConfig) -> int:
    pc = config.process
    scenario = pc.load_scenario()
    check_settings(scene_hz=config.scene_hz, linger=config.linger_s, quiet=config.quiet_s,
                   poll=config.poll_s, flush=config.flush_s)
    with ProcessRuntime(pc, role="recorder") as rt:
        writer = RecordingWriter(
            config.path,
            run=pc.run,
            scenario_json=scenario.model_dump_json(),
            chunk_size=256 * 1024,
            created_ns=time.time_ns(),
            flush_s=config.flush_s,
            log_time=config.log_time,
            cdr=cdr_channels(scenario, Keys(pc.run)),
        )
        rec = Recorder(
            writer,
            foxglove.SceneBuilder(scenario),
            scene_hz=config.scene_hz,
            queue_max=config.queue_max,
            defer_views=config.defer_views,
            poll_s=config.poll_s,
            progress=ProgressFile(config.progress) if config.progress else None,
            lower=(config.sched, config.nice),
        )
        _session(config, scenario, rt, rec)
    if rec.error is not None:
        kind = OutputError if isinstance(rec.error, OSError) else RecordingError
        raise kind(f"recorder: writing {config.path} failed: {rec.error!r}")
    return 0


def _session(config: RecorderConfig, scenario: Scenario, rt: ProcessRuntime,
             rec: Recorder) -> None:
    """Subscribe, record until stop, finalise the file and publish the final metrics."""
    # Every fleet process publishes its metrics at stop; once all are recorded there is
    # nothing left to wait for.
    plant = [ROS2_BRIDGE] if scenario.plant == "ros2" else ["plant", "camera"]
    expected = {*plant, *(f"robot-{r}" for r in scenario.robot_ids())}
    # discard: no writer thread, nothing reaches Python, the file holds no fleet message
    writing = config.intake != "discard"
    at_stop = "unchanged"
    try:
        if config.intake != "logs":  # subscribed: anyone the router lets in may write
            rec.screen = RecordScreen(scenario, rt.keys, rt.node.rejects.add)
        if config.intake == "callback":
            rec.start()
            rt.node.subscribe_raw(rt.keys.everything(), rec.on_sample)
        elif config.intake == "logs":
            _attach_logs(config, scenario, rt, rec)
            rec.start()
        else:
            handler: Any = (zenoh.handlers.FifoChannel(config.queue_max) if writing
                            else zenoh.handlers.RingChannel(1))  # one slot, never read
            sub = rt.node.subscribe_channel(rt.keys.everything(), handler)
            if writing:
                rec.attach(sub)
                rec.start()
        rt.ready()
        rec.report()
        while not rt.stopping and (rec.alive or not writing):
            rt.wait_stop(0.5)
        rec.report("stopping")
        # what is still queued must not wait for CPU time nobody else wants
        at_stop = raise_priority() if rec.priority != "unchanged" else at_stop
        if writing:  # discarding, it never sees the metrics it would wait for
            # orphaned: no metrics will come through a router that is gone
            rec.linger(config.quiet_s, config.linger_s, None if rt.orphaned else expected)
    finally:
        ended = ("orchestrator gone" if rt.orphaned else "stop") if rt.stopping else "error"
        rec.close({"dropped": str(rec.dropped), "ended_by": ended, "intake": config.intake})
    if rec.logs is not None and rec.error is None and not config.keep_logs:
        rec.logs.remove()
    writer = rec.writer
    info = {**rec.summary(), "priority": rec.priority, "priority_at_stop": at_stop}
    counters = {
        "recorded_messages": sum(v[0] for v in writer.counts.values()),
        "recorded_bytes": sum(v[1] for v in writer.counts.values()),
        "dropped": rec.dropped,
        "max_queue": rec.max_queue,
    }
    rt.publish_metrics(counters=counters, extra=info, stamp=_last_stamp(writer))


def _attach_logs(config: RecorderConfig, scenario: Scenario, rt: ProcessRuntime,
                 rec: Recorder) -> None:
    """The logs intake (recorder.logs_intake): the publish logs of `config.logs`, and a
    subscriber on every robot's telemetry key whose samples are dropped in a one-slot ring:
    a robot builds its Telemetry only while something subscribes to it."""
    if config.logs is None:
        raise ConfigError("--intake logs needs --logs DIR (the fleet's publish logs)")
    own = rt.node.publish_log
    if own is not None:  # its own puts (the final metrics) come after the file is closed
        own.close()
        own.path.unlink(missing_ok=True)
        rt.node.publish_log = None
    for g in scenario.groups:
        for r in g.robots:
            rt.node.subscribe_channel(rt.keys.telemetry(g.id, r.id),
                                      zenoh.handlers.RingChannel(1))
    rec.attach_logs(LogIntake(config.logs))


def _last_stamp(writer: RecordingWriter) -> float:
    hi = writer.sim_range[1]
    return hi if math.isfinite(hi) else 0.0


def check_settings(*, prefix: str = "", **values: float) -> None:
    """Rates and durations that must be finite and >= 0, by option name without dashes
    (scene_hz [Hz], linger, quiet, poll, flush [s]); raises ConfigError naming the option
    and the value."""
    for name, value in values.items():
        if not (value >= 0 and math.isfinite(value)):
            raise ConfigError(f"{prefix}--{name.replace('_', '-')} = {value}: must be finite "
                              "and >= 0")


__all__ = ["INTAKES", "RECORDING_NAME", "Recorder", "RecorderConfig", "check_settings",
           "lower_priority", "main", "stamp_of"]
