"""The fault-kind registry (fleet.faults.registry): a kind is one module with its model and
hooks, and the registry is all the rest of the code needs. A sample kind defined here (not
in the tree) is registered and then parsed from a `--fault` SPEC and a `[[faults]]` table,
checked against the scenario, applied by the transport filter, left alone by the runner's
kill/freeze schedule, and measured in the report, through the same code as the built-in
kinds. The in-tree kinds are found by their modules alone."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from pydantic import Field

from analysis.faults import faults_report
from fleet.errors import ConfigError, ScenarioError
from fleet.faults import (
    DELIVER,
    KINDS,
    LOSE,
    FaultKinds,
    FaultScene,
    FaultSpec,
    Probe,
    Selector,
    Verdict,
    format_spec,
    injector_for,
)
from fleet.faults.base import Id, SFloat, SInt
from fleet.faults.checks import check_robot
from fleet.faults.registry import discover
from fleet.scenario import load_scenario, validate_fault
from fleet.wire.messages import ProcessMetrics, State
from orchestration.supervisor import process_actions

S1 = Path(__file__).resolve().parents[2] / "scenarios" / "paper_s1.toml"


class Blackout(FaultSpec):
    """Sample kind: robot `robot` hears nothing from its peers for duration_s [s] but every
    `keep`-th message (by seq); the report states the fraction that got through."""

    kind: Literal["blackout"] = "blackout"
    robot: Id
    duration_s: SFloat = Field(gt=0)
    keep: SInt = Field(default=2, ge=1)

    def selectors(self) -> list[Selector]:
        return [Selector("robot", self.robot)]

    def verdict(self, probe: Probe) -> Verdict:
        return DELIVER if probe.seq % self.keep == 0 else LOSE

    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def check(self, scene: FaultScene, path: str) -> None:
        check_robot(self.robot, f"{path}.robot", scene)
        if scene.robots[self.robot] != scene.groups[0].id:
            raise scene.fail(f"{path}.robot", "must be in the first group", self.robot)

    def report(self, considered: int, dropped: int, delayed: int) -> dict[str, Any]:
        return {"through": None if considered == 0 else (considered - dropped) / considered}


SAMPLE = KINDS.with_kind(Blackout)


def _state(sender: str, seq: int, stamp: float) -> State:
    return State(seq=seq, stamp=stamp, tick=round(stamp * 20), sender=f"robot-{sender}",
                 robot=sender, point=(0.0, 0.0))


def test_in_tree_kinds_are_their_modules() -> None:
    kinds_dir = Path(__file__).resolve().parents[2] / "fleet" / "faults" / "kinds"
    modules = sorted(p.stem for p in kinds_dir.glob("*.py") if p.stem != "__init__")
    assert list(KINDS.names) == modules
    assert set(modules) == {"link_outage", "random_loss", "delay", "camera_dropout", "kill",
                            "freeze"}


def test_a_kind_is_one_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # discovery: a package whose one module defines KIND yields that kind, nothing else
    pkg = tmp_path / "extra_kinds"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "helpers.py").write_text("X = 1\n")
    (pkg / "stall.py").write_text(textwrap.dedent('''
        from typing import Literal
        from fleet.faults.base import FaultSpec, Id

        class Stall(FaultSpec):
            kind: Literal["stall"] = "stall"
            robot: Id

        KIND = Stall
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        import extra_kinds

        assert discover(extra_kinds).names == ("stall",)
    finally:
        for name in [n for n in sys.modules if n.startswith("extra_kinds")]:
            del sys.modules[name]


def test_sample_kind_parsed_from_spec_and_table(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"kind 'blackout' must be one of"):
        load_scenario(S1, faults=["blackout:robot=r3,for=2"])  # not registered
    sc = load_scenario(S1, faults=["blackout:robot=r3,at=1,for=2,keep=3"], kinds=SAMPLE)
    assert sc.faults == [Blackout(robot="r3", at_s=1.0, duration_s=2.0, keep=3)]
    assert format_spec(sc.faults[0]) == "blackout:at_s=1,robot=r3,duration_s=2,keep=3"
    again = load_scenario(S1, faults=[format_spec(sc.faults[0])], kinds=SAMPLE)
    assert again.faults == sc.faults
    f = tmp_path / "s.toml"
    f.write_text(S1.read_text() + '\n[[faults]]\nkind = "blackout"\nrobot = "r2"\n'
                 'duration_s = 1.0\n')
    assert load_scenario(f, kinds=SAMPLE).faults == [Blackout(robot="r2", duration_s=1.0)]
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.kind = \"blackout\": must be one "
                                            r"of \[.*'random_loss'\]"):
        load_scenario(f)
    # the registry's kinds are the valid ones in every message; the built-ins still parse
    with pytest.raises(ScenarioError, match=r"\['camera_dropout', .*'blackout'\]"):
        load_scenario(S1, faults=["meteor:robot=r1"], kinds=SAMPLE)
    both = load_scenario(S1, faults=["kill:robot=r1,at=3", "blackout:robot=r1,for=1"],
                         kinds=SAMPLE)
    assert [x.kind for x in both.faults] == ["kill", "blackout"]


@pytest.mark.parametrize(("spec", "message"), [
    ("blackout:robot=r9,for=1", r"faults\[0\]\.robot = \"r9\": unknown robot"),
    ("blackout:robot=r1,for=1,keep=0", r"faults\[0\]\.keep = 0: must be >= 1"),
    ("blackout:robot=r1,for=1,keep=x", r"keep = 'x': must be an integer"),
    ("blackout:robot=r1", r"faults\[0\]\.duration_s: required"),
    ("blackout:robot=r1,for=1,p=0.5", r"faults\[0\]\.p = 0\.5: unknown field"),
])
def test_sample_kind_checked(spec: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario(S1, faults=[spec], kinds=SAMPLE)


def test_sample_kind_checked_against_the_scenario_by_its_own_rule() -> None:
    sc = load_scenario(Path(S1).parent / "paper_s2.toml", kinds=SAMPLE)
    other = sc.groups[1].robots[0].id
    with pytest.raises(ScenarioError, match=rf"faults\[0\]\.robot = \"{other}\": must be in "
                                            "the first group"):
        validate_fault(sc, {"spec": f"blackout:robot={other},for=1"})
    assert validate_fault(sc, {"spec": f"blackout:robot={sc.groups[0].robots[0].id},for=1"}
                          ).kind == "blackout"


def test_sample_kind_filtered_scheduled_and_reported() -> None:
    sc = load_scenario(S1, faults=["blackout:robot=r3,at=1,for=2,keep=3",
                                   "random_loss:p=0.5,links=robot:r4"], kinds=SAMPLE)
    inj = injector_for(sc, "robot-r3")
    got = [inj.admit("formation_state", "r1", "robot-r3", _state("r1", seq, 1.0 + seq / 20))
           for seq in range(6)]
    assert got == [0.0, None, None, 0.0, None, None]
    # outside its window, and on a link it does not name, nothing happens
    assert inj.admit("formation_state", "r1", "robot-r3", _state("r1", 1, 3.0)) == 0.0
    assert injector_for(sc, "robot-r2").admit("formation_state", "r1", "robot-r2",
                                              _state("r1", 1, 1.5)) == 0.0
    assert process_actions(sc.faults) == []  # it sends no signal to a process
    metrics = {"robot-r3": ProcessMetrics(seq=0, stamp=0.0, tick=0, sender="robot-r3",
                                          name="robot-r3", role="robot", pid=1, traffic=[],
                                          extra={"faults": inj.stats()})}
    rep = faults_report(sc.faults, metrics, {}, np.zeros(0), sim_end_s=10.0)
    assert rep["windows"][0] == {"index": 0, "kind": "blackout",
                                 "spec": "blackout:at_s=1,robot=r3,duration_s=2,keep=3",
                                 "start_s": 1.0, "end_s": 3.0}
    entry = rep["per_fault"][0]
    assert (entry["considered"], entry["dropped"], entry["delayed"]) == (6, 4, 0)
    assert entry["through"] == pytest.approx(2 / 6)
    assert "loss" in rep["per_fault"][1] and "through" not in rep["per_fault"][1]


def test_registry_refuses_a_clash() -> None:
    with pytest.raises(ConfigError, match=r"\['blackout'\] are registered twice"):
        SAMPLE.with_kind(Blackout)

    class BadKeep(FaultSpec):
        kind: Literal["bad_keep"] = "bad_keep"
        p: str = "x"  # random_loss's p is a number: one SPEC key, two readings

    with pytest.raises(ConfigError, match=r"field 'p' is read as text"):
        KINDS.with_kind(BadKeep)

    class NoTag(FaultSpec):
        kind: str = "untagged"

    with pytest.raises(ConfigError, match=r"NoTag: needs kind: Literal"):
        FaultKinds((NoTag,))
