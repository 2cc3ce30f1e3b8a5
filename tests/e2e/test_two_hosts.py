"""One fleet across two "hosts": two Linux network namespaces joined by a veth pair, one
Zenoh router in each (`orchestrator.py router`, the second connected to the first). The
orchestrator, plant, camera and group A's robots run in namespace A, group B's robots in
namespace B (started by hand as on another machine, `run --external`), paper_s2 in
lockstep: the report is the one a single host gives, timing aside.

Every process of the test runs inside `ip netns exec`; nothing in the root namespace
connects to a namespace address (from there those addresses would route off the machine).
`ip route get` inside each namespace is checked before anything connects. Where
namespaces cannot be created (no root, no CAP_NET_ADMIN, no `ip`), the test skips and says
why.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.conftest import ROOT, SCENARIOS, differences, run_orchestrator, strip_wall_clock

PORT = 7447
# The namespaces' addresses: a private /30 that no real network here uses.
NET_A, NET_B = "10.213.77.1", "10.213.77.2"
RUN_ID = "twohosts"
# two paper_s2 runs plus routers: minutes on a loaded 2-core machine
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(1200)]
# paper_s2's groups: a (a1, a2) runs with the plant in namespace A, b (b1, b2) in B
GROUP_B = ("b1", "b2")


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture
def namespaces() -> Iterator[tuple[str, str, str, str]]:
    """Two namespaces and their veth ends: (ns_a, ns_b, dev_a, dev_b), dev_a in ns_a with
    NET_A, dev_b in ns_b with NET_B, loopback up in both."""
    tag = f"ff{os.getpid() % 100000}"
    ns_a, ns_b = f"{tag}a", f"{tag}b"
    if shutil.which("ip") is None:
        pytest.skip("two-namespace test: no `ip` command (iproute2) on this machine")
    made = _ip("netns", "add", ns_a)
    if made.returncode != 0:
        pytest.skip(f"two-namespace test: cannot create a network namespace here "
                    f"(`ip netns add` says: {made.stderr.strip()}); it needs root or "
                    "CAP_NET_ADMIN")
    try:
        steps = [
            ("netns", "add", ns_b),
            ("link", "add", f"{tag}va", "type", "veth", "peer", "name", f"{tag}vb"),
            ("link", "set", f"{tag}va", "netns", ns_a),
            ("link", "set", f"{tag}vb", "netns", ns_b),
            ("-n", ns_a, "addr", "add", f"{NET_A}/30", "dev", f"{tag}va"),
            ("-n", ns_b, "addr", "add", f"{NET_B}/30", "dev", f"{tag}vb"),
            ("-n", ns_a, "link", "set", f"{tag}va", "up"),
            ("-n", ns_b, "link", "set", f"{tag}vb", "up"),
            ("-n", ns_a, "link", "set", "lo", "up"),
            ("-n", ns_b, "link", "set", "lo", "up"),
        ]
        for step in steps:
            r = _ip(*step)
            if r.returncode != 0:
                pytest.skip(f"two-namespace test: `ip {' '.join(step)}` failed: "
                            f"{r.stderr.strip()}")
        yield ns_a, ns_b, f"{tag}va", f"{tag}vb"
    finally:
        for ns in (ns_a, ns_b):  # the veth pair goes with its namespaces
            _ip("netns", "del", ns)


def _in(ns: str, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", ns, *cmd]


def _route_dev(ns: str, dest: str) -> str:
    """The device `ip route get DEST` picks inside namespace `ns`."""
    out = subprocess.run(_in(ns, "ip", "-json", "route", "get", dest), capture_output=True,
                         text=True, timeout=30, check=True).stdout
    return str(json.loads(out)[0]["dev"])


def _start(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
                                start_new_session=True)


def _wait_line(log: Path, text: str, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in log.read_text(errors="replace"):
        assert proc.poll() is None, f"{log.name} exited: {log.read_text()[-2000:]}"
        assert time.monotonic() < deadline, f"no {text!r} in {log.name} within {timeout_s} s"
        time.sleep(0.1)  # a log file has no event to wait on


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def test_paper_s2_across_two_namespaces_matches_one_host(
        namespaces: tuple[str, str, str, str], tmp_path: Path) -> None:
    ns_a, ns_b, dev_a, dev_b = namespaces
    # before anything connects: each side reaches the other over the veth pair, not through
    # the root namespace's routes
    assert _route_dev(ns_a, NET_B) == dev_a
    assert _route_dev(ns_b, NET_A) == dev_b
    py = sys.executable
    orch = str(ROOT / "orchestrator.py")
    ep_a, ep_b = f"tcp/{NET_A}:{PORT}", f"tcp/{NET_B}:{PORT}"
    procs: list[subprocess.Popen[bytes]] = []
    out = tmp_path / "split"
    try:
        ra = _start(_in(ns_a, py, orch, "router", "--listen", ep_a), tmp_path / "router_a.log")
        procs.append(ra)
        _wait_line(tmp_path / "router_a.log", "listening on", ra, 60)
        rb = _start(_in(ns_b, py, orch, "router", "--listen", ep_b, "--connect", ep_a),
                    tmp_path / "router_b.log")
        procs.append(rb)
        _wait_line(tmp_path / "router_b.log", "listening on", rb, 60)
        run = _start(_in(ns_a, py, orch, "run", str(SCENARIOS / "paper_s2.toml"), "--out",
                         str(out), "--no-progress", "--no-figures", "--no-record",
                         "--connect", ep_a, "--run-id", RUN_ID,
                         *[a for r in GROUP_B for a in ("--external", f"robot-{r}")]),
                     tmp_path / "run.log")
        procs.append(run)
        scen = out / "scenario.resolved.json"
        deadline = time.monotonic() + 120
        while not scen.exists():  # written by the orchestrator once its session is open
            assert run.poll() is None, (tmp_path / "run.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "the orchestrator wrote no scenario"
            time.sleep(0.1)
        for r in GROUP_B:
            procs.append(_start(_in(ns_b, py, "-m", "agents", "--run", RUN_ID,
                                    "--scenario-json", str(scen), "--id", r,
                                    "--connect", ep_b), tmp_path / f"robot-{r}.log"))
        code = run.wait(timeout=900)
        for p in procs[3:]:
            p.wait(timeout=60)
    finally:
        _stop(procs)
    log = (tmp_path / "run.log").read_text()
    assert code == 0, log[-3000:]
    for r in GROUP_B:
        assert procs[3 + GROUP_B.index(r)].returncode == 0, (
            (tmp_path / f"robot-{r}.log").read_text()[-2000:])
    split = json.loads((out / "report.json").read_text())
    one = run_orchestrator(tmp_path / "one", "run", str(SCENARIOS / "paper_s2.toml"),
                           "--no-figures", "--no-record", "--run-id", RUN_ID)
    assert one.code == 0, one.stderr[-3000:]
    assert {p["name"] for p in split["processes"]} == {p["name"] for p in one.report[
        "processes"]}
    _same_run(strip_wall_clock(one.report), strip_wall_clock(split))


def _same_run(one: dict[str, Any], split: dict[str, Any]) -> None:
    """Everything of the two reports is identical (trajectories, goal, safety, QP counts,
    faults, every message sent per category), except that a message published at the last
    control tick and awaited by nobody (a leader's ellipse is read one tick later) may or
    may not reach its receiver before Control(stop) does: its delivery is a race in both
    set-ups (the split one's stop takes two router hops), so deliveries per edge and
    category may differ by one."""
    a, b = dict(one), dict(split)
    ca, cb = a.pop("communication"), b.pop("communication")
    diffs = differences(a, b)
    assert not diffs, "\n".join(diffs[:30])
    for cat in set(ca["by_category"]) | set(cb["by_category"]):
        sa, sb = ca["by_category"].get(cat, {}), cb["by_category"].get(cat, {})
        assert sa.get("messages") == sb.get("messages"), (cat, sa, sb)
    assert set(ca["by_edge"]) == set(cb["by_edge"])
    for edge, da in ca["by_edge"].items():
        db = cb["by_edge"][edge]
        for cat in (set(da) | set(db)) - {"bytes"}:
            assert abs(da.get(cat, 0) - db.get(cat, 0)) <= 1, (edge, cat, da, db)
