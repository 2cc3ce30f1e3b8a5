"""Injected link faults, end to end on ground truth (docs/FAULTS.md): a formation edge down,
random loss on every link, and lockstep determinism with seeded faults."""

from __future__ import annotations

import json

import pytest

from .conftest import SCENARIOS, beyond_noise, strip_wall_clock

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]


def test_formation_edge_down_for_5_s(run_fleet) -> None:  # type: ignore[no-untyped-def]
    r = run_fleet("run", str(SCENARIOS / "paper_s1.toml"), "--no-record", "--no-figures",
                  "--fault", "link_outage:edge=r1-r2,at=15,for=5,dir=both")
    rep = r.report
    assert not beyond_noise(rep, "paper_s1.toml"), rep["safety"]["violations"]
    assert rep["goal"]["reached"], (r.code, r.stderr[-2000:])
    f = rep["faults"]
    assert f["windows"] == [{"index": 0, "kind": "link_outage",
                             "spec": "link_outage:at_s=15,duration_s=5,edge=r1-r2",
                             "start_s": 15.0, "end_s": 20.0}]
    # lockstep: states stamped in [15, 20) s are ticks 300..399, 100 each way, all lost,
    # and the centroid consensus on the edge (one round per tick: the group's circulation
    # reads the centroid; it rides in the State and the fault filter judges it on its own)
    assert f["dropped_by_link"] == {
        "r2->robot-r1": {"formation_state": 100, "consensus": 100},
        "r1->robot-r2": {"formation_state": 100, "consensus": 100}}
    assert f["per_fault"][0]["dropped"] == f["per_fault"][0]["considered"] == 400
    inside = f["margins"]["inside"]
    assert inside["samples"] > 0 and inside["min_h"]["formation"] is not None
    assert f["margins"]["outside"]["samples"] > inside["samples"]


@pytest.mark.parametrize("scenario", ["paper_s1.toml", "paper_s2.toml"])
def test_random_loss_20_percent_on_every_link(run_fleet, scenario: str) -> None:  # type: ignore[no-untyped-def]
    r = run_fleet("run", str(SCENARIOS / scenario), "--no-record", "--no-figures",
                  "--fault", "random_loss:p=0.2,links=all")
    rep = r.report
    assert not beyond_noise(rep, scenario), rep["safety"]["violations"]
    assert rep["goal"]["reached"], (r.code, r.stderr[-2000:])
    pf = rep["faults"]["per_fault"][0]
    loss = pf["loss"]
    assert loss["considered"] > 1000
    assert loss["within_tolerance"], loss
    # the per-fault count and the processes' per-link `dropped` counters agree, up to the
    # run's last tick (the counters include it, the per-fault count leaves it out: it races
    # with the stop)
    total = sum(sum(v.values()) for v in rep["faults"]["dropped_by_link"].values())
    assert pf["dropped"] == loss["dropped"] <= total <= pf["dropped"] + 30
    # every modelled link lost something: poses, states and commands at least
    cats = {c for v in rep["faults"]["dropped_by_link"].values() for c in v}
    assert {"camera_pose", "formation_state", "command"} <= cats


def test_seeded_faults_are_deterministic_in_lockstep(run_fleet) -> None:  # type: ignore[no-untyped-def]
    args = ("run", str(SCENARIOS / "paper_s2.toml"), "--no-record", "--no-figures",
            "--set", "duration_s=6", "--run-id", "det-faults",
            "--fault", "random_loss:p=0.3,links=all",
            "--fault", "delay:s=0.05,links=category:state+category:command",
            "--fault", "link_outage:leaders=g1-g2,at=1,for=1.5,dir=forward",
            "--fault", "camera_dropout:robot=b1,at=2,for=0.5")
    a, b = run_fleet(*args), run_fleet(*args)
    ra, rb = strip_wall_clock(a.report), strip_wall_clock(b.report)
    # Left out: message sizes carry wall-clock numbers (solve times in telemetry), and
    # whether robots act on the final tick races with Control(stop) (traffic counters, QP
    # counts); the fault counts leave that tick out and must match exactly.
    for rep in (ra, rb):
        rep.pop("communication", None)
        rep.pop("qp", None)
        rep["faults"].pop("dropped_by_link", None)
    assert json.dumps(ra, sort_keys=True) == json.dumps(rb, sort_keys=True)
    f = a.report["faults"]
    kinds = {p["kind"]: p for p in f["per_fault"]}
    assert kinds["random_loss"]["dropped"] > 0
    assert kinds["delay"]["delayed"] > 0
    assert kinds["link_outage"]["dropped"] > 0
    assert kinds["camera_dropout"]["dropped"] == 10  # 0.5 s of 20 Hz poses
