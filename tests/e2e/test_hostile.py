"""A live lockstep fleet (paper_s2, 8 s) fed every hostile payload of issue 12 from a plain
Zenoh client of the run's router (the test opens the router; the run connects to it as in
tests/process/test_traffic_check.py): NaN and 1e308 in a State and a Pose, an Ellipse with
negative axes, a far-future and a past Pose tick, a Truth listing 3 of the 4 robots,
malformed metrics, a 1 MiB payload. Every process stays alive and exits 0, the run ends
as a clean run of the same scenario does, report.json counts each reject under its
process, key and reason, and, in lockstep, nothing of the hostile messages enters the
computation: goal, safety and QP figures equal the clean run's exactly."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet.net import ZenohEndpoints, free_loopback_port, open_session
from fleet.wire.keys import Keys
from tests.e2e.conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.e2e

DURATION_S = 8.0
INJECT_AT_S = 2.0  # simulated time [s] of the ground truth after which the payloads go out
DT = 0.05  # paper_s2's control period [s]


def _run(out: Path, run_id: str, ep: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run", str(SCENARIOS / "paper_s2.toml"),
         "--set", f"duration_s={DURATION_S}", "--connect", ep, "--run-id", run_id,
         "--out", str(out), "--no-record", "--no-figures", "--no-progress"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _hostile(keys: Keys, tick: int) -> list[tuple[str, bytes, str, str]]:
    """(key, payload, receiving process, expected reason) of each hostile message, at the
    fleet's current control tick `tick`."""
    t = tick * DT

    def js(d: dict[str, Any]) -> bytes:
        return json.dumps(d, allow_nan=True).encode()

    def hdr(sender: str, k: int = tick) -> dict[str, Any]:
        return {"seq": 10**6, "stamp": max(0.0, k * DT), "tick": k, "sender": sender}

    def pose(robot: str, k: int, x: float) -> bytes:
        return js({**hdr("camera", k), "robot": robot, "x": x, "y": 0.0, "phi": 0.0})

    ell = {"group": "g1", "centre": [0.0, 0.0], "a": -0.6, "b": -0.4, "theta": 0.0,
           "centre_velocity": [0.0, 0.0], "theta_rate": 0.0, "stamp": t}
    truth3 = {**hdr("plant"), "robots": ["a1", "a2", "b1"], "poses": [[0.0, 0.0, 0.0]] * 3,
              "commands": [[0.0, 0.0]] * 3, "substeps": [], "plant_dt": 0.01}
    return [
        (keys.state("g1", "a2"), js({**hdr("robot-a2"), "robot": "a2",
                                     "point": [math.nan, 0.0]}), "robot-a1", "non_finite"),
        (keys.state("g2", "b2"), js({**hdr("robot-b2"), "robot": "b2",
                                     "point": [1e308, 0.0]}), "robot-b1", "position"),
        (keys.pose("g1", "a1"), pose("a1", tick, math.nan), "robot-a1", "non_finite"),
        (keys.pose("g2", "b1"), pose("b1", tick, 1e308), "robot-b1", "position"),
        (keys.ellipse("g1"), js({**hdr("robot-a1"), "ellipse": ell}), "robot-b1", "range"),
        (keys.pose("g1", "a2"), pose("a2", tick + 60, 0.0), "robot-a2", "tick_future"),
        (keys.pose("g1", "a2"), pose("a2", 10**9, 0.0), "robot-a2", "tick_future"),
        (keys.pose("g2", "b2"), pose("b2", 0, 0.0), "robot-b2", "tick_past"),
        (keys.pose("g2", "b2"), pose("b2", -5, 0.0), "robot-b2", "tick_past"),
        (keys.truth(), js(truth3), "orchestrator", "length"),
        (keys.truth(), js(truth3), "camera", "length"),
        (keys.metrics("robot-a1"), b'{"seq": 0, "name": ', "orchestrator", "json"),
        (keys.metrics("robot-a1"), js({"seq": 0, "stamp": 0.0, "sender": "robot-a1"}),
         "orchestrator", "schema"),
        (keys.state("g1", "a1"), b"[" + b"0," * (1 << 19) + b"0]", "robot-a2", "size"),
    ]


def _fleet(tmp_path: Path, name: str, hostile: bool) -> tuple[int, dict[str, Any], list[Any]]:
    """Run paper_s2 on a router of the test's own; with `hostile`, publish the payloads
    once the ground truth passes INJECT_AT_S. Returns (exit code, report, what was sent)."""
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    keys = Keys(f"hostile{name}")
    session = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    at_tick: list[int] = []
    due = threading.Event()

    def on_truth(sample: zenoh.Sample) -> None:
        if due.is_set():
            return
        d = json.loads(sample.payload.to_bytes())
        if d.get("sender") == "plant" and d["stamp"] >= INJECT_AT_S and d["control_tick"]:
            at_tick.append(int(d["tick"]))
            due.set()

    sent: list[Any] = []
    try:
        sub = session.declare_subscriber(keys.truth(), on_truth)
        proc = _run(tmp_path / name, keys.run, ep)
        if hostile:
            assert due.wait(300.0), "no ground truth past the injection time"
            for key, payload, who, reason in _hostile(keys, at_tick[0]):
                # BLOCK: with the default (drop on congestion) the 1 MiB payload, which
                # travels in fragments since shared memory is off, was dropped under load
                # and never reached its target (CI)
                session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                sent.append((key, who, reason))
        _, err = proc.communicate(timeout=600)
        sub.undeclare()
    finally:
        session.close()
    report = json.loads((tmp_path / name / "report.json").read_text())
    assert "Traceback" not in err, err
    return proc.returncode, report, sent


def test_a_live_fleet_survives_every_hostile_payload(tmp_path: Path) -> None:
    clean_code, clean, _ = _fleet(tmp_path, "clean", hostile=False)
    code, rep, sent = _fleet(tmp_path, "hostile", hostile=True)

    # every process alive to the end and exited normally; the run ends as the clean one
    assert code == clean_code and code in (0, 4)
    assert rep["failed_processes"] == [] and rep["failure"] is None
    assert all(p["exit_code"] == 0 for p in rep["processes"]), rep["processes"]
    assert rep["sim_time_s"] == clean["sim_time_s"]

    # each hostile message counted under its receiver, key and reason
    by_proc = rep["rejected"]["by_process"]
    for key, who, reason in sent:
        assert by_proc.get(who, {}).get(key, {}).get(reason, 0) >= 1, (who, key, reason)
    assert rep["rejected"]["by_reason"].get("callback_error", 0) == 0
    assert clean["rejected"]["total"] == 0

    # lockstep: nothing of the hostile messages entered the computation
    assert rep["goal"] == clean["goal"]
    assert rep["safety"] == clean["safety"]
    for k in ("solves", "relaxed", "stopped", "deadlock_nudges", "max_slack"):
        assert rep["qp"][k] == clean["qp"][k], k
    assert rep["communication"]["by_edge"].keys() == clean["communication"]["by_edge"].keys()
