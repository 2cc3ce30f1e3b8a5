"""`orchestrator.py suite` in its CI form: two small suite scenarios, one seed, both rules,
25 s each (about a minute on 2 cores). suite.json's rows and runs must agree with each run's
own report.json; suite.md and the trajectory panels exist. The full suite is one command
(README, "Scenario suite")."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from orchestration.console import worst_exit

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e

SMALL = ("gap_swap", "rotate_180")  # 4 robots each: the cheapest of the suite
DURATION_S = 25.0


@pytest.fixture(scope="module")
def suite(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, subprocess.CompletedProcess[str]]:
    base = tmp_path_factory.mktemp("suite")
    scen = base / "scenarios"
    scen.mkdir()
    for name in SMALL:
        shutil.copy(ROOT / "scenarios" / "suite" / f"{name}.toml", scen)
    out = base / "out"
    p = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "suite", str(scen), "--seeds", "1",
         "--set", f"duration_s={DURATION_S}", "--out", str(out)],
        capture_output=True, text=True, timeout=600, cwd=ROOT)
    return out, p


def _report(entry: dict[str, Any]) -> dict[str, Any]:
    return json.loads((Path(entry["dir"]) / "report.json").read_text())


def test_suite_command_writes_json_md_and_panels(suite: tuple[Path, Any]) -> None:
    out, p = suite
    result = json.loads((out / "suite.json").read_text())
    # the suite exits with its runs' worst code (orchestration.console.worst_exit)
    codes = [e["exit_code"] for e in result["runs"]]
    assert p.returncode == worst_exit(codes), (codes, p.stderr[-2000:])
    assert p.returncode in (0, 3, 4), p.stderr[-2000:]
    assert f"exit {p.returncode}: the worst of the runs' codes" in p.stdout
    for k in range(1, 5):  # one progress line per run, with its exit code
        assert re.search(rf"suite \[{k}/4\] \S+ \S+ seed 1: exit \d+, ", p.stderr), p.stderr
    assert result["seeds"] == [1] and result["rules"] == ["moving", "paper"]
    assert [s["name"] for s in result["scenarios"]] == sorted(SMALL)
    assert all(len(s["tests"]) > 60 for s in result["scenarios"])
    assert [(r["scenario"], r["rule"]) for r in result["rows"]] == [
        (s, rule) for s in sorted(SMALL) for rule in ("moving", "paper")]
    md = (out / "suite.md").read_text()
    assert "# Scenario suite" in md and "## Results" in md and "Verdict" in md
    for name in SMALL:
        assert f"**{name}**" in md and f"| {name} | moving |" in md
    for rule in ("moving", "paper"):
        assert (out / f"suite_{rule}.png").stat().st_size > 10_000
        assert f"suite_{rule}.png" in md


def test_suite_runs_agree_with_their_reports(suite: tuple[Path, Any]) -> None:
    out, _ = suite
    result = json.loads((out / "suite.json").read_text())
    assert len(result["runs"]) == 4
    for e in result["runs"]:
        assert "error" not in e, e
        rep = _report(e)
        assert rep["seed"] == 1 and rep["group_avoidance"] == e["rule"]
        assert rep["sim_time_s"] == e["sim_time_s"] <= DURATION_S + 0.1
        s, q = rep["safety"], rep["qp"]
        assert e["success"] == (rep["goal"]["reached"] and not s["violations"]
                                and rep["failure"] is None)
        assert e["time_to_goal_s"] == rep["goal"]["time_s"]
        assert e["min_h"]["formation"] == s["min_h_formation"]
        assert e["min_h"]["obstacle"] == s["min_h_obstacle"]
        assert e["min_h"]["group"] == s["min_h_group"]
        assert e["min_h"]["boundary"] is not None and e["min_h"]["boundary"] > 0
        assert e["max_abs_edge_error_m"] == s["formation_max_abs_error_m"]
        assert e["band_error_m"] == pytest.approx(s["formation_max_abs_error_m"] - 0.05,
                                                  abs=1e-6)
        assert sum(e["violations"].values()) == len(s["violations"])
        assert (e["qp"]["relaxed"], e["qp"]["stopped"]) == (q["relaxed"], q["stopped"])
        assert e["exit_code"] in (0, 3, 4)
        # 25 s of a 150-180 s trip: nobody arrives; every group moved from its start
        assert e["arrival_s"] and all(v is None for v in e["arrival_s"].values())
        for d in e["deadlocks"]:
            assert d["ended"] in ("resolved", "no progress", "stuck at end")
            assert d["duration_s"] >= 5.0
    for row in result["rows"]:
        mine = [e for e in result["runs"]
                if (e["scenario"], e["rule"]) == (row["scenario"], row["rule"])]
        assert row["runs"] == 1 and row["successes"] == sum(e["success"] for e in mine)
        assert row["relaxed"] == sum(e["qp"]["relaxed"] for e in mine)
        assert row["min_h"]["formation"] == mine[0]["min_h"]["formation"]


def _procs_mentioning(text: str) -> list[int]:
    """pids of live processes whose command line contains text (from /proc)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            pids.append(int(d.name))
    return pids


def test_sigterm_to_the_suite_alone_stops_its_workers_runs(tmp_path: Path) -> None:
    # a scheduler or CI timeout signals the suite's own pid only: its pool workers must
    # stop their runs as a run stops on SIGTERM, not run on as orphans
    import os
    import signal
    import time

    scen = tmp_path / "scenarios"
    scen.mkdir()
    for name in SMALL:
        shutil.copy(ROOT / "scenarios" / "suite" / f"{name}.toml", scen)
    out = tmp_path / "out"
    p = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "suite", str(scen), "--seeds", "1",
         "--rules", "moving", "--jobs", "2", "--no-figures", "--set", "duration_s=600",
         "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    try:
        deadline = time.monotonic() + 240
        runs = [out / n / "moving" / "seed1" for n in SMALL]
        # both fleets are up once each recorder has a log
        while not all((r / "logs" / "recorder.log").exists() for r in runs):
            assert time.monotonic() < deadline, "the suite's runs never started"
            assert p.poll() is None, p.stderr.read().decode() if p.stderr else ""
            time.sleep(0.5)
        assert len(_procs_mentioning(str(out))) > 2
        os.kill(p.pid, signal.SIGTERM)
        p.wait(timeout=30)
        # each stopped run still writes its report (the runner's SIGTERM path: the worker
        # itself, whose command line names no run, writes it after its fleet is down)
        def stopped(r: Path) -> bool:
            summary = r / "summary.txt"
            return (r / "report.json").exists() and summary.exists() \
                and "exit 130: interrupted" in summary.read_text()

        deadline = time.monotonic() + 120
        while _procs_mentioning(str(out)) or not all(stopped(r) for r in runs):
            assert time.monotonic() < deadline, (_procs_mentioning(str(out)),
                                                 [stopped(r) for r in runs])
            time.sleep(0.5)
    finally:
        if p.poll() is None:
            p.kill()
        for pid in _procs_mentioning(str(out)):
            os.kill(pid, signal.SIGKILL)
