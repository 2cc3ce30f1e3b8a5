"""scenarios/turtlebot3_jazzy.toml out of the box, security on: three TurtleBot3-like
simulated robots (ros2_sim) on Jazzy's TwistStamped whose odometry starts at (0, 0, 0)
where each stands, as a real TurtleBot3's does; the fleet's only pose input is that
odometry, aligned to the world by the offset of each robot's first pose. The run reaches
its goal: the alignment works (without it all three would believe they stand on one spot,
and the formation could not be kept)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet.net import free_loopback_port, load_credentials
from tests.e2e.conftest import ROOT, SCENARIOS

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(480)]


def test_turtlebot3_jazzy_on_odometry_from_zero_reaches_its_goal(tmp_path: Path) -> None:
    scen = SCENARIOS / "turtlebot3_jazzy.toml"
    port = free_loopback_port()
    out = tmp_path / "run"
    fleet = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run", str(scen), "--mode", "realtime",
         "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), "--no-progress",
         "--no-figures"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ident = out / "zenoh" / "ros2_sim.json5"
    summary = tmp_path / "sim.json"
    sim = None
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                load_credentials(ident)
                break
            except Exception:
                assert time.monotonic() < deadline and fleet.poll() is None
                time.sleep(0.2)  # polling a file another process writes (bounded)
        sim = subprocess.Popen(
            [sys.executable, "-m", "ros2_sim", str(scen), "--connect", f"tcp/127.0.0.1:{port}",
             "--identity", str(ident), "--odom-at-zero", "--summary", str(summary)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        stdout, _ = fleet.communicate(timeout=420)
    finally:
        if fleet.poll() is None:
            fleet.kill()
            fleet.wait(30)
        if sim is not None:
            sim.terminate()
            sim.wait(20)
    report = json.loads((out / "report.json").read_text())
    assert report["goal"]["reached"] is True, stdout[-3000:]
    assert fleet.returncode == 0, stdout[-3000:]
    robots = report["plant"]["robots"]
    starts = {"tb3_1": [-0.66, 0.0, 0.0], "tb3_2": [-1.18, 0.3, 0.0],
              "tb3_3": [-1.18, -0.3, 0.0]}
    for rid, start in starts.items():
        r = robots[rid]
        assert r["pose_key"] == f"{rid}/odom" and r["pose_type"] == "nav_msgs/msg/Odometry"
        # odometry from (0, 0, 0) at the start pose: the offset is the start pose itself
        assert r["odom_offset"] == pytest.approx(start, abs=1e-9)
        assert r["bad_frames"] == 0 and r["poses"] > 100
    acct = json.loads(summary.read_text())
    for rid, a in acct.items():
        assert a["cmd_type"] == "geometry_msgs/msg/TwistStamped"
        assert a["received"] > 100 and a["mismatched"] == 0, (rid, a)
        assert a["last_cmd"] == [0.0, 0.0], rid
