"""The finite-number rule of every numeric scenario and fault field, the body-radius placement
rules and errors named after what the user wrote (issue 12, "Scenario boundary").

The numeric fields are enumerated by walking the pydantic models of loaded scenarios (every
shipped paper/project scenario, and paper_s1 with one fault of each kind), so a field added
to the schema is covered without touching this file."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import tomllib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Union

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from fleet.errors import ScenarioError
from fleet.faults import parse_spec
from fleet.scenario import apply_overrides, load_scenario, scenario_from_data
from fleet.scenario.fail import format_loc

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "scenarios"
S1 = SCEN / "paper_s1.toml"
FAULTS = [
    "link_outage:edge=r1-r2,at=1,for=2",
    "random_loss:p=0.1,at=1,for=3,seed=4",
    "delay:s=0.1,at=2,for=2",
    "camera_dropout:robot=r1,at=1,for=1",
    "kill:robot=r2,at=5",
    "freeze:robot=r3,at=2,for=1",
]
NON_FINITE = (math.nan, math.inf, -math.inf)

Path_ = tuple[str | int, ...]


def _numeric_kind(tp: Any) -> str | None:
    """'float' or 'int' when the annotation admits that number (through Optional and
    Annotated), else None. bool is not a number here."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (Union, types.UnionType):
            kinds = {_numeric_kind(a) for a in typing.get_args(tp)} - {None}
            return kinds.pop() if len(kinds) == 1 else None
        else:
            return {float: "float", int: "int"}.get(tp)


def _element_kind(tp: Any, index: int) -> str | None:
    """The numeric kind of element `index` of a list or tuple annotation (Optional,
    Annotated and unions with a literal, e.g. edges' "complete", looked through)."""
    while typing.get_origin(tp) not in (list, tuple):
        if typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        seqs = [a for a in typing.get_args(tp) if _strip(a) is not None]
        if not seqs:
            return None
        tp = _strip(seqs[0])
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and index < len(args):
        return _numeric_kind(args[index])
    return _numeric_kind(args[0]) if args else None


def _strip(tp: Any) -> Any:
    """tp without Annotated when it is a list or tuple type, else None."""
    while typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    return tp if typing.get_origin(tp) in (list, tuple) else None


def numeric_fields(model: BaseModel, path: Path_ = ()) -> list[tuple[Path_, str]]:
    """(path, 'float' | 'int') of every numeric field of a model instance: scalars (None
    optionals too, from their annotation), elements of poses and lists, nested models."""
    out: list[tuple[Path_, str]] = []
    for name, info in type(model).model_fields.items():
        value, here = getattr(model, name), (*path, name)
        if isinstance(value, BaseModel):
            out += numeric_fields(value, here)
        elif isinstance(value, list | tuple):
            for i, item in enumerate(value):
                if isinstance(item, BaseModel):
                    out += numeric_fields(item, (*here, i))
                else:
                    kind = _element_kind(info.annotation, i)
                    if kind is not None:
                        out.append(((*here, i), kind))
        else:
            kind = _numeric_kind(info.annotation)
            if kind is not None:
                out.append((here, kind))
    return out


def _file_data(name: str) -> dict[str, Any]:
    if name == "paper_s1+faults":
        data = tomllib.loads(S1.read_text())
        data["faults"] = [parse_spec(s) for s in FAULTS]
        return data
    return tomllib.loads((SCEN / f"{name}.toml").read_text())


BASES = ("paper_s1", "paper_s2", "six_robot", "paper_s1+faults")
RESOLVED = {b: scenario_from_data(_file_data(b), b) for b in BASES}
CASES = [(b, p, kind) for b in BASES for p, kind in numeric_fields(RESOLVED[b])]


def test_the_walk_finds_every_kind_of_numeric_field() -> None:
    paths = {format_loc(p) for b, p, _ in CASES}
    for expected in ("duration_s", "seed", "field.x[1]", "rates.plant_hz", "noise.latency_s",
                     "robot.radius_m", "controller.kp", "controller.u_box",
                     "controller.max_data_age_s", "controller.dissemination_rounds",
                     "gains.robot.gamma", "obstacles[1].centre[0]", "obstacles[0].a",
                     "groups[0].robots[0].start[2]", "groups[0].robots[0].goal[1]",
                     "groups[0].robots[0].theta_form", "groups[0].distances[0]",
                     "groups[0].ellipse.margin", "groups[0].ellipse.theta0",
                     "groups[0].goal.centre[1]", "groups[0].goal.rotation_deg",
                     "faults[0].at_s", "faults[1].p", "faults[1].seed", "faults[2].delay_s",
                     "faults[5].duration_s"):
        assert expected in paths, expected
    assert len(CASES) > 300


def _expect_named(msg: str, path: Path_, kind: str, value: float) -> None:
    """The error names the field as written, the value and the rule, on one line."""
    assert "\n" not in msg and "Traceback" not in msg, msg
    where = format_loc(path)
    if kind == "int":
        assert f"{where} = {value!r}: must be an integer" in msg, msg
    elif isinstance(path[-1], int):  # an element: its list shown, the element named
        assert f"{format_loc(path[:-1])} = [" in msg, msg
        assert "must be finite numbers" in msg and f"({where} is {value!r})" in msg, msg
    else:
        assert f"{where} = {value!r}: must be a finite number" in msg, msg


def _set_in(data: dict[str, Any], path: Path_, value: Any) -> None:
    node: Any = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value  # the JSON form: tuples are lists


def _toml(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _override(base: str, path: Path_, value: float) -> str:
    """A --set for `value` at `path`: the element itself when the file holds its list, else
    the whole list (with the resolved values) or the field."""
    node: Any = _file_data(base)
    for part in path[:-1]:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            node = None
            break
    dotted = ".".join(str(p) for p in path)
    if not isinstance(path[-1], int) or isinstance(node, list):
        return f"{dotted}={_toml(value)}"
    whole = list(_get(RESOLVED[base].model_dump(mode="json"), path[:-1]))
    whole[path[-1]] = value
    return f"{'.'.join(str(p) for p in path[:-1])}={_toml(whole)}"


def _get(data: Any, path: Path_) -> Any:
    for part in path:
        data = data[part]
    return data


@pytest.mark.parametrize(("base", "path", "kind"), CASES,
                         ids=[f"{b}:{format_loc(p)}" for b, p, _ in CASES])
def test_every_numeric_field_refuses_non_finite_values(base: str, path: Path_, kind: str
                                                       ) -> None:
    """Through the data dict (the resolved scenario, every field present) and through
    --set on the file's data: one ScenarioError naming the field, never another exception."""
    for value in NON_FINITE:
        data = RESOLVED[base].model_dump(mode="json")
        _set_in(data, path, value)
        with pytest.raises(ScenarioError) as info:
            scenario_from_data(data, base)
        _expect_named(str(info.value), path, kind, value)
        item = _override(base, path, value)
        with pytest.raises(ScenarioError) as info:
            scenario_from_data(apply_overrides(_file_data(base), [item], base), base)
        msg = str(info.value)
        assert msg.startswith(f"{base}: "), msg
        _expect_named(msg, path, kind, value)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_several_non_finite_fields_at_once_are_one_scenario_error(data: st.DataObject) -> None:
    """Any set of numeric fields set to nan/inf/-inf at once: a ScenarioError naming one of
    them (pydantic's first), never another exception."""
    base = data.draw(st.sampled_from(BASES))
    fields = [(p, k) for b, p, k in CASES if b == base]
    chosen = data.draw(st.lists(st.sampled_from(fields), min_size=1, max_size=4,
                                unique_by=lambda f: f[0]))
    scn = RESOLVED[base].model_dump(mode="json")
    for path, _ in chosen:
        _set_in(scn, path, data.draw(st.sampled_from(NON_FINITE)))
    with pytest.raises(ScenarioError) as info:
        scenario_from_data(scn, base)
    msg = str(info.value)
    assert any(format_loc(p) in msg for p, _ in chosen), msg


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([b for b in BASES if b != "six_robot"]), st.data(),
       st.sampled_from([1e308, -1e308, 1e300, -1e300, 1e-308, 5e-324, 0.0]))
def test_huge_or_tiny_finite_numbers_never_escape_as_another_exception(
        base: str, data: st.DataObject, value: float) -> None:
    """Finite extremes pass the finite rule: the derivations must then give a scenario or a
    ScenarioError, never an overflow or a maths exception."""
    path, kind = data.draw(st.sampled_from([(p, k) for b, p, k in CASES if b == base]))
    scn = RESOLVED[base].model_dump(mode="json")
    _set_in(scn, path, value if kind == "float" else 10**30)
    try:
        scenario_from_data(scn, base)
    except ScenarioError as exc:
        assert "\n" not in str(exc)


def test_margin_too_large_for_floating_point_names_the_margin() -> None:
    with pytest.raises(ScenarioError, match=r"groups\[0\]\.ellipse\.margin = 1e\+308: too large"):
        load_scenario(S1, ["groups.0.ellipse.margin=1e308"])


# --------------------------------------------------------------------- the command line


def _cli(*args: str, tmp: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), *args], cwd=tmp,
                          capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize(("args", "field"), [
    (["--set", "duration_s=inf"], "duration_s = inf: must be a finite number > 0 and <= 86400 [s]"),
    (["--set", "groups.0.goal.centre.1=nan"], "(groups[0].goal.centre[1] is nan)"),
    (["--set", "rates.plant_hz=inf"], "rates.plant_hz = inf"),
    (["--set", "groups.0.robots.0.start.2=-inf"], "(groups[0].robots[0].start[2] is -inf)"),
    (["--fault", "kill:robot=r2,at=inf"], "faults[0].at_s = inf"),
])
def test_check_and_run_exit_2_with_one_line_before_anything_launches(
        tmp_path: Path, args: list[str], field: str) -> None:
    for command in (["check", str(S1)], ["run", str(S1), "--out", str(tmp_path / "run")]):
        if command[0] == "check" and args[0] == "--fault":
            continue  # check takes no --fault
        proc = _cli(*command, *args, tmp=tmp_path)
        lines = proc.stderr.splitlines()
        assert proc.returncode == 2, (command, proc.stderr)
        assert len(lines) == 1 and field in lines[0], proc.stderr
        assert lines[0].startswith(f"error: {S1}: "), lines
        assert "Traceback" not in proc.stderr + proc.stdout
        assert not (tmp_path / "run").exists()  # nothing launched, nothing written


def test_check_reads_inf_from_the_file_too(tmp_path: Path) -> None:
    text = S1.read_text().replace("duration_s = 120.0", "duration_s = inf")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    proc = _cli("check", str(bad), tmp=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"error: {bad}: duration_s = inf: must be a finite number "
                                   "> 0 and <= 86400 [s]")


# ------------------------------------------------------------------------------ bodies


def _s1() -> dict[str, Any]:
    return copy.deepcopy(_file_data("paper_s1"))


def test_overlapping_bodies_are_refused_across_groups() -> None:
    # A one-robot group whose wheel centre is 0.2 m from r1's (< 2 * 0.105), its look-ahead
    # point outside g1's (tight) start ellipse, so the body rule is the one that catches it.
    # (body_rows off: with them, g1's ellipse is grown to keep bodies 2 r apart and that
    # rule catches it first, test_grown_ellipse_refuses_a_start_inside_it)
    data = _s1()
    data["controller"]["body_rows"] = False
    data["groups"][0]["ellipse"] = {"margin": 0.01}
    data["groups"].append({"id": "g2", "ellipse": {"a": 0.05, "b": 0.05},
                           "robots": [{"id": "x1", "start": [-1.16, -0.85, 0.0]}],
                           "goal": {"centre": [1.4, 1.0]}})
    with pytest.raises(ScenarioError) as info:
        scenario_from_data(data, "s")
    msg = str(info.value)
    assert msg.startswith("s: groups[1].robots[0].start = [-1.16, -0.85, 0.0]: "), msg
    assert "overlaps robot 'r1'" in msg and "groups[0].robots[0].start" in msg, msg
    assert "0.2 m apart < 2 * robot.radius_m = 0.21 m" in msg, msg
    data["groups"][1]["robots"][0]["start"] = [-1.14, -0.85, 0.0]  # 0.22 m apart: clear
    scenario_from_data(data, "s")


def test_body_radius_is_the_scenarios_radius() -> None:
    data = _s1()
    data["robot"]["radius_m"] = 0.26  # r1, r2 wheel centres are 0.5 m apart
    with pytest.raises(ScenarioError, match=r"groups\[0\]\.robots\[1\]\.start = .*overlaps "
                       r"robot 'r1'.*0\.5 m apart < 2 \* robot\.radius_m = 0\.52 m"):
        scenario_from_data(data, "s")


def test_a_body_inside_an_obstacle_is_refused_even_when_its_lookahead_point_is_not() -> None:
    # obstacles[0]: centre (-0.4, 0.6), R_s = 0.3. Look-ahead point at (-0.4, 0.92) (outside),
    # facing away (+y): wheel centre (-0.4, 0.86), 0.26 m from the centre (inside R_s).
    data: dict[str, Any] = {"name": "body", "obstacles": [{"centre": [-0.4, 0.6], "radius": 0.3}],
            "groups": [{"id": "g", "ellipse": {"a": 0.1, "b": 0.1},
                        "robots": [{"id": "r", "start": [-0.4, 0.86, math.pi / 2]}],
                        "goal": {"centre": [1.0, 0.0]}}]}
    with pytest.raises(ScenarioError) as info:
        scenario_from_data(data, "s")
    msg = str(info.value)
    assert msg.startswith("s: groups[0].robots[0].start = [-0.4, 0.86, "), msg
    assert "robot body (wheel centre (-0.4, 0.86)) overlaps obstacles[0]" in msg, msg
    data["groups"][0]["robots"][0]["start"] = [-0.4, 0.91, math.pi / 2]  # 0.31 m: clear
    scenario_from_data(data, "s")


def test_every_shipped_scenario_passes_the_body_rules() -> None:
    files = sorted(SCEN.glob("*.toml")) + sorted((SCEN / "suite").glob("*.toml"))
    assert len(files) >= 3
    for f in files:
        load_scenario(f)


# ------------------------------------------------------- errors name what the user wrote


def test_a_derived_goal_is_reported_against_the_group_goal() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(S1, ["groups.0.goal.centre=[2.5, 0.0]"])
    msg = str(info.value)
    assert msg.startswith(f"{S1}: groups[0].goal = "), msg
    # rotated -90 deg about the centroid, r2's goal lands at x = 2.75 (r1's at 2.25)
    assert '"centre": [2.5, 0.0]' in msg and "(2.75, -0.5) of robot 'r2' (groups[0].robots[1]" \
        ".goal, derived) is outside the field" in msg, msg


def test_an_explicit_goal_is_reported_against_itself() -> None:
    data = _file_data("paper_s2")
    del data["groups"][0]["goal"]
    data["groups"][0]["robots"][0]["goal"] = [3.0, -1.0]
    data["groups"][0]["robots"][1]["goal"] = [3.0, -1.5]
    with pytest.raises(ScenarioError) as info:
        scenario_from_data(data, "s")
    assert str(info.value).startswith("s: groups[0].robots[0].goal = [3.0, -1.0]: goal "
                                      "look-ahead point (3, -1) is outside the field"), info.value


def test_a_nan_explicit_goal_is_refused() -> None:
    data = _file_data("paper_s2")
    del data["groups"][0]["goal"]
    data["groups"][0]["robots"][0]["goal"] = [math.nan, -1.0]
    data["groups"][0]["robots"][1]["goal"] = [1.0, -1.5]
    with pytest.raises(ScenarioError, match=r"groups\[0\]\.robots\[0\]\.goal = \[NaN, -1\.0\]: "
                       r"must be finite numbers \(groups\[0\]\.robots\[0\]\.goal\[0\] is nan\)"):
        scenario_from_data(data, "s")
