"""`orchestrator.py run ... --live [HOST:PORT]`: a Foxglove WebSocket server (foxglove-sdk)
that streams the run as it happens, in simulated time.

Channels (all JSON; the scene, plot and edge schemas are the recorder's, recorder.foxglove,
so a live view and a recording look the same in Foxglove):

- ``/scene`` foxglove.SceneUpdate: robots, formation edges, group ellipses, obstacles, goals,
  field (at most `scene_hz` per simulated second);
- ``/tf`` foxglove.FrameTransforms: world -> ``<robot>/base_footprint`` (recorder.frames);
- ``/plot/edges`` fleet.plot.EdgeDistances, ``/plot/<robot>/speed`` fleet.plot.Speed (from
  ground truth), ``/plot/<robot>/h`` fleet.plot.SafetyValues (from each robot's telemetry).

Every message's log time, and the server's clock (Capability.Time, `broadcast_time`), is the
simulated time of its content [ns], so Foxglove's clock shows simulated time. The view is
fed by the orchestrator's own session: ground truth through the observer's truth hooks
(already checked at decode, drained by the main loop), telemetry through one more
subscription; the fleet never waits for it (a slow viewer loses messages in foxglove-sdk's
per-client queue, never the run's).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import foxglove
import zenoh

from fleet.errors import ConfigError
from fleet.scenario import Scenario
from fleet.wire.keys import Keys
from fleet.wire.messages import Telemetry, Truth, decode_or_reason
from recorder import foxglove as fg
from recorder import frames

log = logging.getLogger(__name__)

DEFAULT_LIVE = "127.0.0.1:8765"


@dataclass(frozen=True)
class LiveAddress:
    host: str
    port: int


def parse_live(text: str) -> LiveAddress:
    """HOST:PORT (or :PORT, or PORT) of --live; ConfigError naming the value and the rule.
    Port 0 asks the OS for a free one (the server's `port` tells which)."""
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = "", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"--live = {text!r}: must be HOST:PORT with PORT an integer "
                          "0..65535 (e.g. 127.0.0.1:8765)") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"--live = {text!r}: port {port} is outside 0..65535")
    return LiveAddress(host, port)


def _json_channel(ctx: foxglove.Context, topic: str, name: str, schema: bytes
                  ) -> foxglove.Channel:
    return foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                          data=schema),
                            message_encoding="json", context=ctx)


class LiveView:
    """The server, its channels, and the Zenoh subscriptions that feed them."""

    def __init__(self, scenario: Scenario, keys: Keys, address: LiveAddress,
                 scene_hz: float = 10.0) -> None:
        self.sc = scenario
        self.keys = keys
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=f"formation-fleet {scenario.name}", host=address.host, port=address.port,
                capabilities=[foxglove.Capability.Time], context=self.ctx)
        except Exception as exc:  # foxglove-sdk raises its own error types (port in use)
            raise ConfigError(f"--live = {address.host}:{address.port}: cannot start the "
                              f"Foxglove WebSocket server: {exc}") from exc
        self._lock = threading.Lock()  # the scene builder and the clock of the scene rate
        self.builder = fg.SceneBuilder(scenario)
        self.scene_every_s = 1.0 / scene_hz
        self._next_scene_s = 0.0
        ctx = self.ctx
        self.scene = _json_channel(ctx, fg.SCENE_TOPIC, fg.SCENE_SCHEMA_NAME,
                                   fg.scene_schema_bytes())
        self.edges = _json_channel(ctx, fg.EDGES_TOPIC, fg.EDGES_SCHEMA_NAME,
                                   fg.edges_schema_bytes())
        self.tf = _json_channel(ctx, frames.TF_TOPIC, frames.TF_SCHEMA_NAME,
                                frames.tf_schema_bytes())
        ids = scenario.robot_ids()
        self.speed = {r: _json_channel(ctx, frames.speed_topic(r), frames.SPEED_SCHEMA_NAME,
                                       frames.speed_schema_bytes()) for r in ids}
        self.h = {r: _json_channel(ctx, fg.h_topic(r), fg.H_SCHEMA_NAME, fg.h_schema_bytes())
                  for r in ids}
        self.truths = 0
        self.telemetry = 0
        self.errors = 0

    @property
    def port(self) -> int:
        return int(self.server.port)

    def on_truth(self, truth: Truth) -> None:
        """A hook of the orchestrator's truth drain (orchestration.observer, main thread):
        a view that cannot draw is counted, never a reason to stop the run."""
        try:
            self.show_truth(truth)
        except Exception:
            self.errors += 1
            log.debug("live view: truth not shown", exc_info=True)

    def on_telemetry(self, sample: zenoh.Sample) -> None:
        """A robot's Telemetry sample (a Zenoh thread of the orchestrator's session)."""
        msg, _ = decode_or_reason(Telemetry, sample.payload.to_bytes())
        ch = self.h.get(msg.robot) if msg is not None else None
        if msg is None or ch is None:
            self.errors += 1
            return
        ch.log(fg.h_plot(msg), log_time=round(msg.stamp * 1e9))
        self.telemetry += 1

    def show_truth(self, truth: Truth) -> None:
        """Stream one ground-truth message: clock, transforms, speeds, and (at scene_hz)
        the scene and the edge plot."""
        ns = round(truth.stamp * 1e9)
        self.server.broadcast_time(ns)
        self.tf.log(frames.frame_transforms(truth, ns), log_time=ns)
        for rid, plot in frames.speed_plots(truth):
            ch = self.speed.get(rid)
            if ch is not None:
                ch.log(plot, log_time=ns)
        with self._lock:
            due = truth.stamp + 1e-9 >= self._next_scene_s or truth.final
            if due:
                self._next_scene_s = truth.stamp + self.scene_every_s
                scene = self.builder.scene_update(truth, ns)
                edges = self.builder.edge_plot(truth)
        if due:
            self.scene.log(scene, log_time=ns)
            self.edges.log(edges, log_time=ns)
        self.truths += 1

    def close(self) -> None:
        self.server.stop()
