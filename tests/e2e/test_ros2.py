"""paper_s1 end to end through plant = "ros2": the robots' commands go out as Twist /
TwistStamped CDR through ros2_bridge to ROS-shaped simulated robots (ros2_sim: rosbags
decodes, a unicycle moves, PoseStamped / Odometry CDR comes back), realtime; the report is
checked like any other run's, and the simulated robots' account says every payload was
rosbags' own encoding and the last command each robot got was zero."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from fleet.net import free_loopback_port
from tests.e2e.conftest import ROOT, SCENARIOS, run_orchestrator

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(420)]

# r2 speaks Jazzy's TwistStamped; r3's pose is Odometry from a topic of its own namespace;
# r4's pose comes from a motion-capture topic outside any robot namespace.
OVERRIDES = (
    # paper_s1 takes 36 s in lockstep; realtime robots on a loaded machine act on older
    # data and need longer (at load 39 one run had not arrived after 120 s)
    "duration_s=180",
    'groups.0.robots.1.ros2={cmd_type = "geometry_msgs/msg/TwistStamped"}',
    'groups.0.robots.2.ros2={pose_topic = "/odom", pose_type = "nav_msgs/msg/Odometry"}',
    'groups.0.robots.3.ros2={pose_namespace = "", pose_topic = "/vrpn_mocap/tb3_4/pose"}',
)


def _wait_line(proc: subprocess.Popen[str], text: str, timeout_s: float) -> bool:
    """True once `text` appears on proc's stdout (read in a thread: a bounded wait)."""
    seen = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if text in line:
                seen.set()
                return

    threading.Thread(target=read, daemon=True).start()
    return seen.wait(timeout_s)


def test_paper_s1_through_the_ros2_bridge(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    summary = tmp_path / "sim.json"
    sets = [a for o in OVERRIDES for a in ("--set", o)]
    sim = subprocess.Popen(
        [sys.executable, "-m", "ros2_sim", str(SCENARIOS / "paper_s1.toml"), *sets,
         "--listen", endpoint, "--noise", "0.002", "--summary", str(summary)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert _wait_line(sim, "publishing poses", 60.0)
        run = run_orchestrator(tmp_path / "run", "run", str(SCENARIOS / "paper_s1.toml"),
                               *sets, "--plant", "ros2", "--mode", "realtime",
                               "--connect", endpoint, "--no-figures", timeout=400)
    finally:
        sim.terminate()
        sim.wait(20)
    r = run.report
    assert r["goal"]["reached"] is True, run.stdout
    # realtime robots act on whatever has arrived: on a loaded 2-core machine (load 30 seen
    # while this was written) data can be a few ticks old, so the band is checked with the
    # 1 cm margin test_orchestrator's realtime test uses; collisions never
    assert run.code in (0, 3), run.stderr[-3000:]
    assert all(v["family"] == "formation" for v in r["safety"]["violations"]), r["safety"]
    assert r["safety"]["formation_max_abs_error_m"] <= 0.05 + 0.01
    assert r["safety"]["min_h_obstacle"] > 0
    assert r["recording"]["complete"] is True
    assert {"ros2_bridge", "robot-r1", "robot-r4"} <= set(r["metrics_from"])
    assert "camera" not in r["metrics_from"] and "plant" not in r["metrics_from"]
    assert "measured poses" in r["plant"]["ground_truth"]
    assert "Safety figures are computed on measured poses" in (run.out / "report.md").read_text()
    keys = {rid: (v["cmd_key"], v["pose_key"]) for rid, v in r["plant"]["robots"].items()}
    assert keys["r3"] == ("r3/cmd_vel", "r3/odom")
    assert keys["r4"] == ("r4/cmd_vel", "vrpn_mocap/tb3_4/pose")
    assert r["qp"]["solves"] > 0
    acct = json.loads(summary.read_text())
    assert acct["r2"]["cmd_type"] == "geometry_msgs/msg/TwistStamped"
    for rid, a in acct.items():
        # every command payload was byte for byte what rosbags makes of its own decoding
        assert a["received"] > 100 and a["mismatched"] == 0, (rid, a)
        # the end of the run stopped every robot
        assert a["last_cmd"] == [0.0, 0.0], (rid, a["last_commands"][-3:])
