"""docs/ROS2.md section 3 as a user runs it, security on: the `formation-fleet run`
command and the `python -m ros2_sim` command are read out of the document's code blocks
and run with only these substitutions: `formation-fleet` and `python` are this venv's,
`my_lab.toml` a scenario written here, `runs/my_lab` a folder of the test's, ports 7447
and 8765 free ones, and `--summary FILE` added to ros2_sim (its account of the commands).
The simulated robots connect with the identity the run wrote, so a policy that lacked a
rule, or a config the docs name wrongly, fails here. Also: without the robots' side the
run exits 10, "robot input missing", naming the silent robots, their keys, and that
nothing connected."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from fleet.net import free_loopback_port, load_credentials
from tests.e2e.conftest import ROOT, SCENARIOS

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(480)]

DOC = ROOT / "docs" / "ROS2.md"
BIN = Path(sys.executable).parent


def section_3_commands() -> dict[str, list[str]]:
    """The commands of docs/ROS2.md section 3, by program (continuation lines joined)."""
    text = DOC.read_text()
    sec = text[text.index("## 3. Running"):text.index("## 4.")]
    out: dict[str, list[str]] = {}
    for block in re.findall(r"```sh\n(.*?)```", sec, flags=re.S):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            if line.strip() and not line.lstrip().startswith("#"):
                argv = shlex.split(line)
                key = argv[0] if argv[0] != "python" else " ".join(argv[:3])
                out[key] = argv
    return out


def substitute(argv: list[str], subs: dict[str, str]) -> list[str]:
    out = []
    for a in argv:
        for old, new in subs.items():
            a = a.replace(old, new)
        out.append(a)
    if out[0] == "formation-fleet":
        out[0] = str(BIN / "formation-fleet")
    elif out[0] == "python":
        out[0] = sys.executable
    return out


def my_lab(tmp: Path) -> Path:
    """paper_s1 (4 robots, Twist), r1 under the namespace tb3_1 that section 3's bridge
    command names, a longer duration for a loaded machine."""
    text = (SCENARIOS / "paper_s1.toml").read_text()
    text = re.sub(r"(?m)^duration_s\s*=.*$", "duration_s = 180.0", text)
    text = text.replace('id = "r1"\n', 'id = "r1"\nros2 = { namespace = "tb3_1" }\n')
    assert "duration_s = 180.0" in text and "tb3_1" in text
    path = tmp / "my_lab.toml"
    path.write_text(text)
    return path


def _wait_for(pred: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():  # type: ignore[operator]
            return True
        time.sleep(0.2)  # polling a file another process writes (bounded)
    return False


def _subs(tmp: Path, scenario: Path) -> tuple[dict[str, str], int]:
    port = free_loopback_port()
    return ({"my_lab.toml": str(scenario), "runs/my_lab": str(tmp / "run"),
             ":7447": f":{port}", ":8765": f":{free_loopback_port()}"}, port)


def _drain(proc: subprocess.Popen[str], into: list[str]) -> threading.Thread:
    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            into.append(line)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


def test_section_3_with_security_on_reaches_the_goal(tmp_path: Path) -> None:
    cmds = section_3_commands()
    assert {"formation-fleet", "python -m ros2_sim", "zenoh-bridge-ros2dds"} <= set(cmds)
    subs, _ = _subs(tmp_path, my_lab(tmp_path))
    run_argv = [*substitute(cmds["formation-fleet"], subs), "--no-progress", "--no-figures"]
    assert "--insecure" not in run_argv
    fleet = subprocess.Popen(run_argv, cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    _drain(fleet, lines)
    summary = tmp_path / "sim.json"
    sim_argv = [*substitute(cmds["python -m ros2_sim"], subs), "--summary", str(summary)]
    ident = Path(sim_argv[sim_argv.index("--identity") + 1])
    sim = None
    try:
        def written() -> bool:
            # access.json is the last file the run writes there (orchestration.security)
            try:
                load_credentials(ident)
                return (ident.parent / "access.json").is_file()
            except Exception:
                return False

        assert _wait_for(written, 120.0), "".join(lines)
        # the bridge config the docs name exists for the whole fleet and per namespace
        zdir = ident.parent
        conf = (zdir / "ros2dds_bridge.json5").read_text()
        body = json.loads(conf[conf.index("{"):])
        assert body["plugins"]["ros2dds"]["allow"]["subscribers"] == [
            "/tb3_1/cmd_vel", "/r2/cmd_vel", "/r3/cmd_vel", "/r4/cmd_vel", "/tf",
            "/formation_fleet/markers"]
        assert body["transport"]["auth"]["usrpwd"]["user"] == "ros2dds"
        # the file section 3's zenoh-bridge-ros2dds command names: r1's own bridge
        named = Path(substitute(cmds["zenoh-bridge-ros2dds"], subs)[2])
        text = named.read_text()
        assert named.stat().st_mode & 0o077 == 0
        own = json.loads(text[text.index("{"):])["plugins"]["ros2dds"]
        assert own["namespace"] == "/tb3_1"
        assert own["allow"]["subscribers"] == ["/cmd_vel"]
        assert own["allow"]["publishers"] == ["/pose"]
        sim = subprocess.Popen(sim_argv, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.STDOUT)
        code = fleet.wait(420)
    finally:
        if fleet.poll() is None:
            fleet.terminate()
            fleet.wait(30)
        if sim is not None:
            sim.terminate()
            sim.wait(20)
    out = "".join(lines)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["goal"]["reached"] is True, out[-3000:]
    assert code == 0, out[-3000:]
    acct = json.loads(summary.read_text())
    assert set(acct) == {"r1", "r2", "r3", "r4"}
    for rid, a in acct.items():
        # every cmd_vel was decoded by rosbags as the configured type, and re-encoded to
        # the same bytes
        assert a["cmd_type"] == "geometry_msgs/msg/Twist"
        assert a["received"] > 100 and a["mismatched"] == 0, (rid, a)
        assert a["last_cmd"] == [0.0, 0.0], rid
    _check_recorded_commands(tmp_path / "run" / "run.mcap", acct)


def _check_recorded_commands(path: Path, acct: dict[str, dict[str, object]]) -> None:
    """run.mcap holds the CDR each robot was sent, on its ROS 2 command topic (encoding
    cdr, ros2msg schema): rosbags decodes every one, in simulated time, at least as many
    as the robot received, the last one zero."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    topics = {"r1": "/tb3_1/cmd_vel", "r2": "/r2/cmd_vel", "r3": "/r3/cmd_vel",
              "r4": "/r4/cmd_vel"}
    got: dict[str, list[tuple[int, float, float]]] = {t: [] for t in topics.values()}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=list(got)):
            assert channel.message_encoding == "cdr" and schema is not None
            assert schema.encoding == "ros2msg" and schema.name == "geometry_msgs/msg/Twist"
            tw: Any = ts.deserialize_cdr(msg.data, schema.name)
            got[channel.topic].append((msg.log_time, tw.linear.x, tw.angular.z))
    for rid, topic in topics.items():
        sent = got[topic]
        assert len(sent) >= int(str(acct[rid]["received"])), (rid, len(sent))
        assert all(0 <= t < 300 * 10**9 for t, _, _ in sent), rid  # simulated time [ns]
        assert sent[-1][1:] == (0.0, 0.0), rid


def test_no_robots_exits_robot_input_missing(tmp_path: Path) -> None:
    cmds = section_3_commands()
    scen = my_lab(tmp_path)
    subs, _ = _subs(tmp_path, scen)
    run_argv = [*substitute(cmds["formation-fleet"], subs), "--no-progress", "--no-figures",
                "--set", "ros2.pose_wait_s=3"]
    p = subprocess.run(run_argv, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 10, p.stderr[-3000:]
    err = p.stderr
    for rid, ns in (("r1", "tb3_1"), ("r2", "r2"), ("r3", "r3"), ("r4", "r4")):
        assert f"{rid} (PoseStamped on '{ns}/pose')" in err, err[-3000:]
    assert "nothing of the robots' side is connected" in err
    assert "exit 10: robot input missing" in p.stdout
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["exit"]["code"] == 10
