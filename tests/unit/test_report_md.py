"""report.md for people (issue 21): every outcome row with its unit, a dash with its meaning
where a figure does not exist, no dangling "by kind: ." with one group, and the QP time said
to be the in-fleet one."""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis.figures import _rate_text
from analysis.report import Observations, Outcome, RunInfo, WallTimes, build_report
from analysis.report_md import markdown
from analysis.safety import SafetyMonitor
from fleet.scenario import Scenario, load_scenario
from fleet.wire.messages import ProcessMetrics

ROOT = Path(__file__).resolve().parents[2]


def _report_dict(sc: Scenario) -> dict[str, object]:
    monitor = SafetyMonitor(sc)
    starts = [tuple(r.start) for g in sc.groups for r in g.robots]
    sample = monitor.update_many([1.0], [starts])
    plant = ProcessMetrics(seq=0, stamp=1.0, sender="plant", name="plant", role="plant",
                           pid=2, traffic=[], counters={}, extra={})
    seen = Observations(monitor=monitor, metrics={"plant": plant}, final=None,
                        last_truth=None, last_sample=sample)
    report = build_report(sc, RunInfo("r-1", "lockstep", 1.0), seen,
                          WallTimes(wall_time_s=1.0, budget_s=2.0), Outcome())
    return report.model_dump()


@pytest.mark.parametrize("name", ["paper_s1", "paper_s2"])
def test_report_md_has_units_and_no_dangling_text(name: str) -> None:
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    md = markdown(_report_dict(sc), [])
    assert "None" not in md and "by kind: ." not in md
    for row in ("| min h formation [m²] |", "| min h group [no unit] |",
                "| min h obstacle [m² for circles; no unit for ellipses] |",
                "| QP solve time median / p99 [µs] |", "| published [1/s] |"):
        assert row in md, row
    assert "measured inside the running fleet" in md and "bench.bench_qp" in md
    if len(sc.groups) == 1:
        assert "none (one group: no traffic between groups)." in md
        assert "| min h group [no unit] | – (no other group) |" in md
    else:
        assert "| min h obstacle [m² for circles; no unit for ellipses] | – (no obstacle) |" \
            in md


def test_bar_annotations_give_a_rare_category_its_count() -> None:
    assert _rate_text(240.0, 8000) == "240/s"
    assert _rate_text(0.0595, 2) == "0.059/s (2 in the run)"
    assert _rate_text(0.0, 0) == "0/s (0 in the run)"
    assert _rate_text(2.5, None) == "2.5/s"
