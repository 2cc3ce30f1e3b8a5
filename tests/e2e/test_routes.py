"""Issue 20 end to end: groups find their way. Two suite scenarios written for issue 20 as a
user would, which stalled before routes and right of way (BENCHMARKS.md "Scenario suite
(issue 20 baseline)"): two triangles meeting head-on in a corridor one group wide, and a
triangle that starts inside a U pocket of posts facing its closed end. Lockstep, so the
outcome does not depend on the machine's load; safety on the plant's ground truth, bodies
included."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e


def _run(tmp_path: Path, name: str) -> dict:
    out = tmp_path / name
    p = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "run",
         str(ROOT / "scenarios" / "suite" / f"{name}.toml"), "--mode", "lockstep",
         "--no-record", "--no-figures", "--no-progress", "--out", str(out)],
        capture_output=True, text=True, timeout=1200, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["goal"]["reached"], rep["goal"]
    assert rep["safety"]["violations"] == []
    bodies = rep["safety"]["bodies"]
    for fam in ("body_obstacle", "body_intergroup"):
        assert bodies[fam]["worst_penetration_m"] == 0.0, bodies[fam]
    resolved = json.loads((out / "scenario.resolved.json").read_text())
    for g in resolved["groups"]:
        assert len(g["route"]) >= 2, g["id"]  # the run planned every group's route
    return resolved


def test_corridor_head_on_both_pass(tmp_path: Path) -> None:
    _run(tmp_path, "corridor_head_on")


def test_u_pocket_the_group_leaves_the_pocket(tmp_path: Path) -> None:
    resolved = _run(tmp_path, "u_pocket_inside")
    (route,) = [g["route"] for g in resolved["groups"]]
    assert len(route) > 2  # not the straight line into the closed end: a way round
