"""`orchestrator.py run --live`: a WebSocket client speaking the Foxglove protocol (the
subprotocol foxglove-sdk's server accepts, foxglove.sdk.v1) connects during a run, checks
the channels advertised, subscribes, and validates messages against their advertised
schemas; log times are the simulated time of the content."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import websockets

from tests.e2e.conftest import ROOT, SCENARIOS

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

SUBPROTOCOL = "foxglove.sdk.v1"
WANT = ["/scene", "/tf", "/plot/edges", "/plot/r1/h", "/plot/r2/speed"]
OP_MESSAGE, OP_TIME = 0x01, 0x02


def _sim_ns(topic: str, msg: dict[str, Any]) -> int:
    """The simulated time [ns] a message says it refers to."""
    if topic == "/scene":
        meta = {m["key"]: m["value"] for m in msg["entities"][0]["metadata"]}
        return round(float(meta["sim_t"]) * 1e9)
    if topic == "/tf":
        ts = msg["transforms"][0]["timestamp"]
        return int(ts["sec"]) * 10**9 + int(ts["nsec"])
    return round(float(msg["t"]) * 1e9)


async def _watch(port: int, per_topic: int, timeout_s: float) -> dict[str, Any]:
    """Connect, subscribe to WANT, collect `per_topic` messages of each and the clock."""
    got: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in WANT}
    times: list[int] = []
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                  open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert info["op"] == "serverInfo" and "time" in info["capabilities"]
        channels: dict[str, dict[str, Any]] = {}
        deadline = time.monotonic() + timeout_s
        while not set(WANT) <= set(channels):
            m = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            if isinstance(m, str) and json.loads(m)["op"] == "advertise":
                channels.update({c["topic"]: c for c in json.loads(m)["channels"]})
        subs = {k: channels[t] for k, t in enumerate(WANT, start=1)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": k, "channelId": c["id"]} for k, c in subs.items()]}))
        while any(len(v) < per_topic for v in got.values()) or len(times) < 3:
            m = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            if isinstance(m, bytes) and m[0] == OP_MESSAGE:
                sub, log_ns = struct.unpack_from("<IQ", m, 1)
                got[subs[sub]["topic"]].append((log_ns, json.loads(m[13:])))
            elif isinstance(m, bytes) and m[0] == OP_TIME:
                times.append(struct.unpack_from("<Q", m, 1)[0])
    return {"channels": channels, "got": got, "times": times}


def _port_from(proc: subprocess.Popen[str], timeout_s: float) -> int:
    """The live view's port from the orchestrator's 'live view: ws://HOST:PORT' line."""
    found: list[int] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if line.startswith("live view: ws://") and not found:
                found.append(int(line.split()[2].rsplit(":", 1)[1]))
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    assert ready.wait(timeout_s), "no 'live view:' line"
    return found[0]


def test_live_view_streams_scene_plots_and_frames(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run",
         str(SCENARIOS / "paper_s1.toml"), "--set", "duration_s=30", "--live", "127.0.0.1:0",
         "--out", str(tmp_path / "run"), "--no-progress", "--no-figures", "--no-record"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = _port_from(proc, 60.0)
        seen = asyncio.run(_watch(port, per_topic=3, timeout_s=120.0))
    finally:
        code = proc.wait(240)
    assert code in (0, 4)  # 30 s is too short for the goal: exit 4 is that, not a failure
    chans = seen["channels"]
    assert chans["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert chans["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert {"/plot/r4/h", "/plot/r4/speed"} <= set(chans)
    for topic, msgs in seen["got"].items():
        ch = chans[topic]
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        schema = json.loads(ch["schema"])
        cls = jsonschema.validators.validator_for(schema,
                                                  default=jsonschema.Draft202012Validator)
        for log_ns, msg in msgs:
            cls(schema).validate(msg)
            # log time = simulated time of the content (plots: their t; scene: sim_t, which
            # has millisecond resolution)
            assert abs(log_ns - _sim_ns(topic, msg)) <= 1_000_000, (topic, log_ns, msg)
    tf = seen["got"]["/tf"][0][1]["transforms"]
    assert [t["child_frame_id"] for t in tf] == [f"r{k}/base_footprint" for k in range(1, 5)]
    scene = seen["got"]["/scene"][0][1]
    ids = {e["id"] for e in scene["entities"]}
    assert {"robot/r1", "edges/g1", "obstacle/0", "goal/g1", "ellipse/g1"} <= ids
    # per family minima of the believed h (family names are the controller's)
    hs = [m for _, m in seen["got"]["/plot/r1/h"]]
    assert all(any(k.endswith("_min") for k in h) for h in hs), hs
    # the server's clock moves with simulated time
    assert seen["times"] == sorted(seen["times"]) and seen["times"][-1] <= 30 * 10**9
