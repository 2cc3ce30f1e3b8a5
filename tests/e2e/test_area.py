"""Area-of-interest ellipse sharing (issue 24 item 1) end to end on a fleet larger than one
neighbourhood: the generated 8x4 grid (10.5 m x 5.3 m, cells of 2.2 m), real processes and
Zenoh sessions on loopback, lockstep. Leaders re-declare their cells as they move, forget
the far groups and hear them again as they come near; the run must be the one of "all" in
everything the groups do, with fewer ellipses on the wire."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml

pytestmark = pytest.mark.e2e


def test_grid_8x4_area_moves_as_all_with_fewer_ellipses(run_fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    toml = write_scenario_toml(generate_grid_scenario(8, 4), tmp_path / "grid_8x4.toml")
    common = ("run", str(toml), "--no-record", "--no-figures", "--set", "duration_s=5")
    area = run_fleet(*common, "--set", "controller.ellipse_sharing=area")
    everyone = run_fleet(*common)
    assert area.code == everyone.code, area.stderr[-2000:]
    assert "lockstep timeout" not in area.stderr, area.stderr[-2000:]
    a, b = area.report, everyone.report
    assert a["rejected"]["total"] == 0
    assert a["safety"]["violations"] == [] == b["safety"]["violations"]
    for key in ("formation_max_abs_error_m", "min_h_formation", "min_h_group",
                "min_intergroup_distance_m"):
        assert a["safety"][key] == pytest.approx(b["safety"][key], rel=1e-6), key
    assert a["goal"]["final_max_error_m"] == pytest.approx(b["goal"]["final_max_error_m"],
                                                           rel=1e-6)
    assert a["qp"]["relaxed"] == b["qp"]["relaxed"] and a["qp"]["stopped"] == 0
    ell = [r["communication"]["by_category"]["leader_ellipse"]["delivered_messages"]
           for r in (a, b)]
    assert ell[0] < 0.6 * ell[1], ell  # 2414 against 5600 when measured
    # a far group is no trust source: its silence makes nobody hold
    surv = [r["faults"]["survival"] for r in (a, b)]
    assert surv[0]["holding_s_total"] == surv[1]["holding_s_total"] == 0.0
    assert surv[0]["longest_data_age_s"] == surv[1]["longest_data_age_s"]
