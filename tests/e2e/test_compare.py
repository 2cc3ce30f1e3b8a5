"""`orchestrator.py compare` and `sweep`: both schemes run, measured inter-group traffic per
control step agrees with each scheme's formula (2x2 and 4x4), compare.json and sweep.json."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from orchestration.compare import CompareConfig
from orchestration.compare import main as compare_main
from orchestration.sweep import SweepConfig, expected_per_step
from orchestration.sweep import main as sweep_main

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e


def test_compare_paper_s2_prints_both_schemes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cmp"
    code = compare_main(CompareConfig(scenario=str(ROOT / "scenarios" / "paper_s2.toml"),
                                      overrides=("duration_s=2",), out_dir=str(out),
                                      figures=False))
    # 2 s of simulated time: neither run reaches the goal, so compare exits 4 (the worst
    # of its runs' codes), and says so per run
    assert code == 4
    text = capsys.readouterr().out
    assert "leaders: exit 4, goal not reached by 2 s (final max error " in text
    assert "all_pairs: exit 4, goal not reached by 2 s" in text
    assert "exit 4: the worse of the two runs' codes" in text
    assert "None" not in text
    assert "deliveries per control step (measured)" in text and "min h group" in text
    result = json.loads((out / "compare.json").read_text())
    lead, ap = result["schemes"]["leaders"], result["schemes"]["all_pairs"]
    # paper_s2: c = 2 groups of n = 2 (direct dissemination): 2 ellipses + 2 disseminations;
    # all_pairs: N(N - n) = 4 * 2
    assert lead["inter_group"]["expected_per_control_step"] == 4
    assert ap["inter_group"]["expected_per_control_step"] == 8
    assert lead["inter_group"]["matches_expected"] and ap["inter_group"]["matches_expected"]
    assert set(lead["inter_group"]["deliveries"]) == {"leader_ellipse", "leader_dissemination"}
    assert set(ap["inter_group"]["deliveries"]) == {"allpairs_state"}
    assert "allpairs_state" not in lead["per_second"]
    assert "leader_ellipse" not in ap["per_second"]
    for s in (lead, ap):
        assert s["safety"]["violations"] == 0
        assert s["safety"]["min_intergroup_distance_m"] > 0
    assert result["inter_group_ratio"] == pytest.approx(2.0, rel=0.05)


def test_compare_rejects_an_inter_group_override(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "compare",
         str(ROOT / "scenarios" / "paper_s2.toml"), "--set", "controller.inter_group=leaders",
         "--out", str(tmp_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2
    assert p.stderr.startswith("error: --set controller.inter_group=leaders")
    assert "Traceback" not in p.stderr


def test_sweep_counts_follow_the_formulas(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    # 1 s runs never reach the goal: the sweep exits with its runs' worst code, 4
    assert sweep_main(SweepConfig(sizes=((2, 2), (4, 4)), duration_s=1.0,
                                  out_dir=str(out))) == 4
    result = json.loads((out / "sweep.json").read_text())
    assert {s["exit_code"] for r in result["sizes"] for s in r["schemes"].values()} == {4}
    assert [r["size"] for r in result["sizes"]] == ["2x2", "4x4"]
    for row in result["sizes"]:
        c, n = row["groups"], row["robots_per_group"]
        for scheme, s in row["schemes"].items():
            exp = expected_per_step(scheme, c, n)
            assert s["expected_per_control_step"] == exp
            steps = s["control_steps"]
            total = s["measured_per_control_step"] * steps
            # the last tick may be cut short by the stop: within one step of the formula
            assert exp * (steps - 1) - 0.5 <= total <= exp * steps + 0.5, (row["size"], scheme)
            assert s["matches_expected"]
    four = result["sizes"][1]
    assert four["schemes"]["leaders"]["expected_per_control_step"] == 4 * 3 + 4 * 3
    assert four["schemes"]["all_pairs"]["expected_per_control_step"] == 16 * 12
    assert four["ratio_all_pairs_over_leaders"] > 7
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
