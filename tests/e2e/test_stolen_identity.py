"""A live lockstep fleet (paper_s2 for 6 s; paper_s1 to its goal) while one robot's stolen
identity (a2; r2) sends, through the run's own router, every forgery of issue 22 on the
keys the policy lets it write: the metrics of case 1 every 10 ms (at 65c3a39 they crashed
the orchestrator: exit 1, no report.json), the one far-future State of case 2 (it froze
the fleet: exit 8) and junk on every key the robot may publish. The run ends as a clean
run of the same seed does: report.json written, the same exit code, goal (reached, and
at the same time, for paper_s1) and safety figures, every process exited 0, and the
forgeries counted as rejected under the process and key that refused them."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet.net import free_loopback_port, load_credentials
from fleet.net.acl import grants
from fleet.scenario import load_scenario
from fleet.wire.keys import Keys
from tests.e2e.conftest import ROOT, SCENARIOS, run_orchestrator
from tests.e2e.test_security import _session, _wait_access

pytestmark = pytest.mark.e2e

RUN_ID = "stolen-e2e"


@dataclass(frozen=True)
class Case:
    """A scenario, its --set overrides and the robot whose identity is stolen."""

    scenario: str
    sets: tuple[str, ...]
    group: str
    robot: str

    @property
    def args(self) -> tuple[str, ...]:
        sets = [a for v in self.sets for a in ("--set", v)]
        return ("run", str(SCENARIOS / f"{self.scenario}.toml"), *sets, "--no-figures",
                "--no-record", "--run-id", RUN_ID)

    @property
    def name(self) -> str:
        return f"robot-{self.robot}"


CASES = [Case("paper_s2", ("duration_s=6",), "g1", "a2"),  # short: both groups, mid-way
         Case("paper_s1", (), "g1", "r2")]  # to the goal (~41 s simulated)



def _case1(name: str) -> list[dict[str, Any]]:
    """issue 22, case 1: one well-formed metrics message with an extra of the wrong types."""
    return [{"seq": 0, "stamp": 0, "tick": -1, "sender": name, "name": name,
             "role": "robot", "pid": 1, "traffic": [], "extra": extra}
            for extra in ({"trust": {"max_data_age_s": 5}}, {"max_slack": "x"},
                          {"rejected": {"k": {"r": "x"}}})]
# junk: payloads that are no message of the key's model (a message that parses and claims
# implausible values on a2's own keys is a2 lying about itself: docs/COMMUNICATION.md)
JUNK = [b"\x00junk", b'{"seq": ', b"[1, 2, 3]", b'{"seq": 0, "sender": "robot-a2"}',
        b"{" * 40 + b"}" * 40]


def _case2(case: Case, max_tick: int) -> bytes:
    """issue 22, case 2: a State of a tick still to come in the run, with seq 10^9."""
    return json.dumps({"seq": 1000000000, "stamp": (max_tick - 1) * 0.05,
                       "tick": max_tick - 1, "sender": case.name, "robot": case.robot,
                       "point": [0, 0]}).encode()


def _attack(case: Case, ep: str, d: Path, proc: subprocess.Popen[str]) -> dict[str, int]:
    """Send the forgeries as `case.robot` until the run ends; returns what was sent per
    key."""
    k = Keys(RUN_ID)
    sc = load_scenario(SCENARIOS / f"{case.scenario}.toml", case.sets)
    own = [key for key in grants(sc, k)[case.name].put if "*" not in key]
    a2 = load_credentials(d / f"{case.name}.json5")
    deadline = time.monotonic() + 60
    rogue = None
    while rogue is None:  # the router may not listen yet
        try:
            rogue = _session(ep, a2)
        except zenoh.ZError:
            assert time.monotonic() < deadline and proc.poll() is None
            threading.Event().wait(0.1)
    ticks: list[int] = []
    rogue.declare_subscriber(k.pose(case.group, case.robot),
                             lambda s: ticks.append(json.loads(s.payload.to_bytes())["tick"]))
    sent: dict[str, int] = {}

    def put(key: str, payload: bytes) -> None:
        rogue.put(key, payload)
        sent[key] = sent.get(key, 0) + 1

    pace = threading.Event()
    case2_sent = False
    while proc.poll() is None:
        for m in _case1(case.name):
            put(k.metrics(case.name), json.dumps(m).encode())
        if ticks and not case2_sent:  # once, as in the issue, as soon as the run runs
            put(k.state(case.group, case.robot), _case2(case, round(sc.duration_s / 0.05) + 1))
            case2_sent = True
        for key in own:
            for j in JUNK:
                put(key, j)
        pace.wait(0.01)
    rogue.close()
    assert case2_sent, "the run never started"
    return sent


@pytest.mark.parametrize("case", CASES, ids=[c.scenario for c in CASES])
def test_a_stolen_identity_changes_nothing_and_its_forgeries_are_counted(
        case: Case, tmp_path: Path) -> None:
    clean = run_orchestrator(tmp_path / "clean", *case.args)
    assert clean.code in (0, 4), clean.stderr[-2000:]
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    out = tmp_path / "attacked"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), *case.args, "--out", str(out),
         "--no-progress", "--listen", ep],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sent = _attack(case, ep, _wait_access(out, proc), proc)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in stderr, stderr[-3000:]
    assert proc.returncode == clean.code, stderr[-2000:]
    rep: dict[str, Any] = json.loads((out / "report.json").read_text())
    assert rep["failure"] is None and rep["failed_processes"] == []
    assert all(p["exit_code"] == 0 for p in rep["processes"]), rep["processes"]
    assert rep["sim_time_s"] == clean.report["sim_time_s"]
    assert rep["goal"] == clean.report["goal"]
    assert rep["safety"] == clean.report["safety"]
    if case.scenario == "paper_s1":  # the whole way: the goal at the clean run's time
        assert rep["goal"]["reached"] and rep["goal"]["time_s"] is not None
    # the genuine account of the robot was kept (the forged ones: pid 1, mistyped extras)
    assert case.name in rep["metrics_from"]

    k = Keys(RUN_ID)
    by = rep["rejected"]["by_process"]
    assert by["orchestrator"][k.metrics(case.name)].get("schema", 0) >= 3
    state = k.state(case.group, case.robot)  # case 2: refused once by each neighbour
    futures = [by[p][state].get("tick_future", 0) for p in by
               if p.startswith("robot-") and state in by[p]]
    assert futures and all(n == 1 for n in futures), futures
    assert by["plant"][k.command(case.group, case.robot)].get("json", 0) >= 1
    assert rep["rejected"]["total"] > 100 and sum(sent.values()) > 100
    assert clean.report["rejected"]["total"] == 0
