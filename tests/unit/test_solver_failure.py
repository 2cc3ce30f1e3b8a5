"""The solver's failure reaches exit 6 as README documents (issue 22, case 4): at 65c3a39
`CbfError` was no `FleetError`, so a failed solve was a traceback in the robot and the run
exited 5. The maths keeps its own error (tests/unit/test_architecture.py: it may not import
the CLI's tree); the robot's tick turns it into `SolverError` (exit 6), and a run whose
failed processes all exited 6 exits 6."""

from __future__ import annotations

import time
from typing import Any

import pytest

import agents.cbf.qp as cbf_qp
from agents.robot import Robot
from fleet.errors import FleetError, SolverError
from fleet.runtime import run_cli
from fleet.scenario import load_scenario
from fleet.testing import FakeRuntime
from fleet.wire.messages import Pose, State
from orchestration.outcome import exit_status
from tests.unit.test_exit_codes import _report


def _failing_piqp(monkeypatch: pytest.MonkeyPatch) -> None:
    """piqp itself fails: a solver whose settings it rejects (PIQP_INVALID_SETTINGS); the
    inputs of a tick are validated before they reach it, so no NaN can get that far."""
    new_solver = cbf_qp._new_solver

    def bad_settings() -> Any:
        s = new_solver()
        s.settings.eps_abs = -1.0
        return s

    monkeypatch.setattr(cbf_qp, "_new_solver", bad_settings)


def _tick_needing_the_qp() -> None:
    """One tick of robot r1 (paper_s1) whose neighbours sit where its nominal input leaves
    the formation band: the filter must solve QP (12)."""
    sc = load_scenario("scenarios/paper_s1.toml", ["controller.profile=paper"])
    rt = FakeRuntime(ident="r1", lockstep_timeout_s=0.2)
    robot = Robot(rt, sc, "r1")
    robot.declare()
    ell = sc.robot.lookahead_m
    for rid in ("r2", "r3", "r4"):
        x, y, _ = sc.robot_by_id(rid).start
        rt.node.deliver(rt.keys.state("g1", rid), State(
            seq=0, stamp=0.0, tick=0, sender=f"robot-{rid}", robot=rid,
            point=(x + ell - 0.3, y)))
    x, y, phi = sc.robot_by_id("r1").start
    robot.step(Pose(seq=0, stamp=0.0, tick=0, sender="camera", robot="r1", x=x, y=y,
                    phi=phi), time.perf_counter())


def test_a_failed_solve_is_a_solver_error_with_exit_6(monkeypatch: pytest.MonkeyPatch) -> None:
    _tick_needing_the_qp()  # the real solver: no error
    _failing_piqp(monkeypatch)
    with pytest.raises(SolverError, match=r"robot r1: the QP solver failed.*INVALID_SETTINGS"):
        _tick_needing_the_qp()
    assert issubclass(SolverError, FleetError) and SolverError.exit_code == 6


def test_a_robot_process_whose_solver_fails_exits_6_with_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    _failing_piqp(monkeypatch)

    def main(_cfg: Any) -> int:
        _tick_needing_the_qp()
        return 0

    code = run_cli("agents", main, ["--run", "r", "--scenario-json", "x.json", "--id", "r1"])
    err = capsys.readouterr().err
    assert code == 6, err
    assert "Traceback" not in err and err.count("\n") == 1 and "QP solver failed" in err


def test_a_run_whose_failed_robots_all_exited_6_exits_6() -> None:
    from analysis.report_model import FailedProcess

    s1 = load_scenario("scenarios/paper_s1.toml")
    solver = _report(s1, failure="robot-r1 died", failed=[
        FailedProcess(name="robot-r1", exit_code=6, why="exit code 6")])
    assert exit_status(solver).code == 6
    assert exit_status(solver).meaning == "the QP solver failed"
    mixed = _report(s1, failure="x", failed=[
        FailedProcess(name="robot-r1", exit_code=6, why="exit code 6"),
        FailedProcess(name="plant", exit_code=1, why="exit code 1")])
    assert exit_status(mixed).code == 5
