"""scenarios/turtlebot3_jazzy.toml out of the box, security on: three TurtleBot3-like
simulated robots (ros2_sim) on Jazzy's TwistStamped whose odometry starts at (0, 0, 0)
where each stands, as a real TurtleBot3's does; the fleet's only pose input is that
odometry, aligned to the world by the offset of each robot's first pose. The run reaches
its goal: the alignment works (without it all three would believe they stand on one spot,
and the formation could not be kept). The same over rmw_zenoh: keys with type and hash,
33-byte attachments both ways, liveliness tokens of both sides' ROS nodes."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from fleet.net import free_loopback_port, load_credentials
from fleet.rmw_zenoh import ADMIN_SPACE
from tests.e2e.conftest import ROOT, SCENARIOS

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(480)]
SCEN = SCENARIOS / "turtlebot3_jazzy.toml"
STARTS = {"tb3_1": [-0.66, 0.0, 0.0], "tb3_2": [-1.18, 0.3, 0.0], "tb3_3": [-1.18, -0.3, 0.0]}


def run_with_sim(tmp: Path, sets: list[str]) -> tuple[dict[str, Any], dict[str, Any], str, int]:
    """The fleet with --listen (security on) and ros2_sim --odom-at-zero connected with the
    identity the run wrote: (report, the sim's account, stdout, exit code)."""
    port = free_loopback_port()
    out = tmp / "run"
    fleet = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run", str(SCEN), *sets,
         "--mode", "realtime", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out),
         "--no-progress", "--no-figures"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ident = out / "zenoh" / "ros2_sim.json5"
    summary = tmp / "sim.json"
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
            [sys.executable, "-m", "ros2_sim", str(SCEN), *sets, "--connect",
             f"tcp/127.0.0.1:{port}", "--identity", str(ident), "--odom-at-zero",
             "--summary", str(summary)],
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
    return report, json.loads(summary.read_text()), stdout, fleet.returncode


def _check_common(report: dict[str, Any], acct: dict[str, Any], stdout: str, code: int) -> None:
    assert report["goal"]["reached"] is True, stdout[-3000:]
    assert code == 0, stdout[-3000:]
    robots = report["plant"]["robots"]
    for rid, start in STARTS.items():
        r = robots[rid]
        assert r["pose_type"] == "nav_msgs/msg/Odometry"
        # odometry from (0, 0, 0) at the start pose: the offset is the start pose itself
        assert r["odom_offset"] == pytest.approx(start, abs=1e-9)
        assert r["bad_frames"] == 0 and r["bad_poses"] == 0 and r["poses"] > 100
    for rid, a in acct.items():
        assert a["cmd_type"] == "geometry_msgs/msg/TwistStamped"
        # every command decoded by rosbags and re-encoded to the same bytes
        assert a["received"] > 100 and a["mismatched"] == 0, (rid, a)
        assert a["last_cmd"] == [0.0, 0.0], rid


def test_turtlebot3_jazzy_on_odometry_from_zero_reaches_its_goal(tmp_path: Path) -> None:
    report, acct, stdout, code = run_with_sim(tmp_path, [])
    _check_common(report, acct, stdout, code)
    assert report["plant"]["robots"]["tb3_1"]["pose_key"] == "tb3_1/odom"


def test_turtlebot3_jazzy_over_rmw_zenoh_reaches_its_goal(tmp_path: Path) -> None:
    report, acct, stdout, code = run_with_sim(tmp_path, ["--set", 'ros2.transport="rmw_zenoh"'])
    _check_common(report, acct, stdout, code)
    r1 = report["plant"]["robots"]["tb3_1"]
    assert r1["cmd_key"] == ("0/tb3_1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/"
                             "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121"
                             "db6f64")
    assert r1["pose_key"].startswith("0/tb3_1/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_")
    for rid, a in acct.items():
        # every command carried a 33-byte attachment with a rising sequence number and the
        # GID of the bridge's publisher token on that topic
        assert a["bad_attachments"] == 0 and a["attachments_ok"] == a["received"], (rid, a)
        assert a["seq_not_rising"] == 0 and a["gid_unmatched"] == 0, (rid, a)
        # the bridge is a node of the graph, with a publisher on this robot's cmd_vel
        node = [k for k in a["graph"] if k.endswith("/NN/%/%/formation_fleet_bridge")]
        assert len(node) == 1 and node[0].startswith(f"{ADMIN_SPACE}/0/")
        assert any(f"/MP/%/%/formation_fleet_bridge/%{rid}%cmd_vel/geometry_msgs::msg::dds_::"
                   "TwistStamped_/RIHS01_5f0fcd4f" in k for k in a["graph"]), a["graph"]
