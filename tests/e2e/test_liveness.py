"""Issue 11 end to end: two 4-robot squares driving head-on along one line (the suite's
head_on_squares, the classic symmetric CBF deadlock). Before the group circulation both
rules stalled in the middle for the whole 180 s (BENCHMARKS.md, "Scenario suite",
baseline); with the project's defaults both squares arrive with no violation on ground
truth. Lockstep, so the outcome does not depend on the machine's load."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e


def test_head_on_squares_no_longer_stall(tmp_path: Path) -> None:
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "run",
         str(ROOT / "scenarios" / "suite" / "head_on_squares.toml"), "--mode", "lockstep",
         "--no-record", "--no-figures", "--no-progress", "--set", "duration_s=140",
         "--out", str(out)],
        capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["goal"]["reached"], rep["goal"]
    assert rep["safety"]["violations"] == []
    assert rep["safety"]["min_h_group"] > 0.0
    assert rep["qp"]["stopped"] == 0
