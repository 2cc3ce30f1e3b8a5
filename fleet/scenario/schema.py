"""Scenario files: one TOML file describes a whole run (see docs/SCENARIO.md).

CONTRACT (field names are used by the runtime; do not rename):

After `load_scenario(path)` every derived value is filled in, so that processes only read:
- `Scenario.groups[k].edges`: list of (robot_a, robot_b) pairs (resolved from "complete")
- `Scenario.groups[k].distances`: list of desired distances [m], aligned with `edges`
- `Scenario.groups[k].leader`: the leader's robot id (resolved)
- `Scenario.groups[k].ellipse.a`, `.b`: semi-axes [m] (resolved from `margin` if needed)
- `Scenario.groups[k].ellipse.theta0`: major-axis angle of the start shape [rad]
- `Scenario.groups[k].robots[i].theta_form`: robot's angular coordinate w.r.t. centroid and
  major axis at the start shape [rad]
- `Scenario.groups[k].robots[i].goal`: goal of the robot's look-ahead point [x m, y m]

Positions: `start = [x, y, phi]` is the wheel-centre pose; the controlled point (paper's p_i)
is l ahead of it: p = (x + l cos phi, y + l sin phi). Formation distances, the ellipse and goals
refer to look-ahead points.

Frames: every position is in the world frame [m], every angle [rad] counter-clockwise from +x
(except `Goal.rotation_deg`, in degrees, also counter-clockwise).
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator

from fleet.errors import ScenarioError
from fleet.faults import FAULT_KINDS, Fault, check_faults, parse_spec  # Fault: union on kind
from fleet.geometry import (
    choose_leader,
    ellipse_h,
    hop_distances,
    principal_angle,
    rigidity_rank,
    to_frame,
    wrap_angle,
)

# Strict numbers: an int is a fine float, but a bool or a string is an error, never coerced.
SFloat = Annotated[float, Strict()]
SInt = Annotated[int, Strict()]
SBool = Annotated[bool, Strict()]

Vec2 = tuple[SFloat, SFloat]
Pose3 = tuple[SFloat, SFloat, SFloat]

# Simple key chunk: ids become parts of Zenoh key expressions and file names.
Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]
Pos = Annotated[float, Strict(), Field(gt=0)]

# A leader closer than this to its centroid cannot define the ellipse angle [m].
LEADER_CENTROID_MIN_M = 1e-3
# Derived values given back (a resolved scenario re-validated) must match this closely.
_DERIVED_TOL = 1e-9
# Explicit robot goals given alongside a group goal must match the derived ones [m].
_GOAL_TOL_M = 1e-6


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ClassK(_Model):
    """beta(h) = gamma * h**power (extended class-K for odd power)."""

    gamma: SFloat = Field(default=1.0, gt=0)
    power: SFloat = Field(default=3.0, gt=0)


class Gains(_Model):
    formation: ClassK = ClassK(gamma=1000.0)
    obstacle: ClassK = ClassK(gamma=1000.0)
    group: ClassK = ClassK(gamma=0.1)
    boundary: ClassK = ClassK(gamma=1000.0)
    # baseline all_pairs scheme: robots of other groups as circles
    robot: ClassK = ClassK(gamma=0.1)


class Field2D(_Model):
    """Working area [m] in the world frame: x in [x[0], x[1]], y in [y[0], y[1]]."""

    x: Vec2 = (-2.64, 2.64)
    y: Vec2 = (-1.49, 1.49)
    boundary_cbf: SBool = True
    # keep look-ahead points this far inside the field [m]
    margin_m: SFloat = Field(default=0.0, ge=0)


class Rates(_Model):
    """[Hz]. plant_hz must be an integer multiple of camera_hz, camera_hz of control_hz."""

    plant_hz: SFloat = Field(default=100.0, gt=0)
    camera_hz: SFloat = Field(default=20.0, gt=0)
    control_hz: SFloat = Field(default=20.0, gt=0)


class Noise(_Model):
    """Camera measurement noise: std of position [m] and heading [rad]; latency [s]."""

    position_std_m: SFloat = Field(default=0.0, ge=0)
    heading_std_rad: SFloat = Field(default=0.0, ge=0)
    latency_s: SFloat = Field(default=0.0, ge=0)


class RobotModel(_Model):
    """Unicycle model and limits (TurtleBot3 Burger by default). [m], [m/s], [rad/s], [s]."""

    lookahead_m: SFloat = Field(default=0.06, gt=0)
    v_max: SFloat = Field(default=0.22, gt=0)
    omega_max: SFloat = Field(default=2.84, gt=0)
    radius_m: SFloat = Field(default=0.105, gt=0)
    command_timeout_s: SFloat = Field(default=0.5, gt=0)


class Controller(_Model):
    kp: SFloat = Field(default=0.8, gt=0)  # nominal P gain (14) [1/s]
    speed_limit: SFloat = Field(default=0.1, gt=0)  # |u_hat| <= speed_limit [m/s]
    # |u_x|, |u_y| <= u_box [m/s] in the QP; None = no box
    u_box: SFloat | None = Field(default=0.15, gt=0)
    group_avoidance: Literal["paper", "moving"] = "moving"
    inter_group: Literal["leaders", "all_pairs"] = "leaders"
    dissemination: Literal["auto", "direct", "consensus"] = "auto"
    dissemination_rounds: SInt = Field(default=10, ge=1)
    consensus_rounds: SInt = Field(default=1, ge=1)
    # radius of the circle each other-group robot is avoided as (all_pairs baseline) [m]
    robot_avoid_radius_m: SFloat = Field(default=0.3, gt=0)
    deadlock_resolution: SBool = True
    deadlock_speed_m_s: SFloat = Field(default=0.01, gt=0)
    deadlock_time_s: SFloat = Field(default=2.0, gt=0)
    # data (own pose, neighbours, ellipses) older than this is not trusted: the robot holds
    # (docs/FAILURES.md) [s]; None = camera latency + 2 control periods
    max_data_age_s: SFloat | None = Field(default=None, gt=0)
    # `moving` rule: a leader estimates its ellipse's velocity by least squares over this
    # many control ticks; longer windows filter camera and consensus noise out of theta_rate
    ellipse_rate_window: SInt = Field(default=10, ge=2)

    @field_validator("u_box", mode="before")
    @classmethod
    def _u_box_off(cls, value: Any) -> Any:
        # TOML has no null: `u_box = false` means "no box" (None).
        return None if value is False else value


class Obstacle(_Model):
    """Static obstacle, world frame [m]; circle (radius) or ellipse (a >= b, theta [rad])."""

    shape: Literal["circle", "ellipse"] = "circle"
    centre: Vec2
    radius: Pos | None = None  # circle
    a: Pos | None = None  # ellipse semi-axes, theta [rad]
    b: Pos | None = None
    theta: SFloat = 0.0

    def h(self, p: Sequence[float]) -> float:
        """Safety function of a point p [m]: (6) for a circle, (7) for an ellipse; < 0 inside."""
        dx, dy = p[0] - self.centre[0], p[1] - self.centre[1]
        if self.shape == "circle":
            r = self.radius or 0.0
            return dx * dx + dy * dy - r * r
        return float(ellipse_h(dx, dy, self.a or 1.0, self.b or 1.0, self.theta))


class EllipseSpec(_Model):
    """Either a and b, or margin (radius of the disc around every robot the ellipse must
    enclose, major axis along the start shape's principal axis). [m]; theta0 [rad]."""

    a: Pos | None = None
    b: Pos | None = None
    margin: Pos | None = None
    theta0: SFloat | None = None  # derived


class Goal(_Model):
    """Formation goal: centre [m] and rotation of the start shape about its centroid [deg]."""

    centre: Vec2
    rotation_deg: SFloat = 0.0


class Robot(_Model):
    id: Ident
    start: Pose3  # wheel-centre pose [x m, y m, phi rad]
    goal: Vec2 | None = None  # explicit, or derived from the group goal (look-ahead point)
    theta_form: SFloat | None = None  # derived


class Group(_Model):
    id: Ident
    robots: list[Robot] = Field(min_length=1)
    edges: list[tuple[str, str]] | Literal["complete"] = "complete"
    distances: list[Pos] | None = None
    leader: str | None = None
    epsilon: SFloat = Field(default=0.05, gt=0)
    ellipse: EllipseSpec = EllipseSpec(margin=0.15)
    goal: Goal | None = None

    def member_ids(self) -> list[str]:
        """Robot ids in file order."""
        return [r.id for r in self.robots]

    def edge_list(self) -> list[tuple[str, str]]:
        """Edges with "complete" expanded (pairs in file order, i before j)."""
        if self.edges == "complete":
            ids = self.member_ids()
            return [(a, b) for i, a in enumerate(ids) for b in ids[i + 1 :]]
        return list(self.edges)

    def neighbours(self, robot_id: str) -> list[tuple[str, float]]:
        """Graph neighbours of robot_id with their desired distances [m] (resolved group)."""
        dists = self.distances or []
        out: list[tuple[str, float]] = []
        for k, (a, b) in enumerate(self.edge_list()):
            d = dists[k] if k < len(dists) else math.nan
            if a == robot_id:
                out.append((b, d))
            elif b == robot_id:
                out.append((a, d))
        return out

    def degree(self, robot_id: str) -> int:
        """Number of graph neighbours of robot_id."""
        return sum(1 for a, b in self.edge_list() if robot_id in (a, b))

    def leader_adjacent_to_all(self) -> bool:
        """True when the (resolved) leader is a graph neighbour of every other member."""
        if self.leader is None:
            return False
        return self.degree(self.leader) == len(self.robots) - 1

    def dissemination_path(self, controller: Controller) -> Literal["direct", "consensus"]:
        """How the leader's other-group ellipses reach the members: `direct` (leader sends
        them) or `consensus` (dynamic average consensus). auto: direct iff the leader is
        adjacent to all members."""
        if controller.dissemination == "auto":
            return "direct" if self.leader_adjacent_to_all() else "consensus"
        return controller.dissemination


class Scenario(_Model):
    name: str
    description: str = ""
    seed: SInt = Field(default=0, ge=0)
    duration_s: SFloat = Field(default=120.0, gt=0)
    goal_tolerance_m: SFloat = Field(default=0.05, gt=0)
    field: Field2D = Field2D()
    rates: Rates = Rates()
    noise: Noise = Noise()
    robot: RobotModel = RobotModel()
    controller: Controller = Controller()
    gains: Gains = Gains()
    obstacles: list[Obstacle] = []
    groups: list[Group] = Field(min_length=1)
    faults: list[Fault] = []

    def robot_ids(self) -> list[str]:
        """All robot ids in scenario order (groups in order, robots in order)."""
        return [r.id for g in self.groups for r in g.robots]

    def group_of(self, robot_id: str) -> Group:
        """The group robot_id belongs to (KeyError if unknown)."""
        for g in self.groups:
            for r in g.robots:
                if r.id == robot_id:
                    return g
        raise KeyError(robot_id)

    def group(self, group_id: str) -> Group:
        """The group with this id (KeyError if unknown)."""
        for g in self.groups:
            if g.id == group_id:
                return g
        raise KeyError(group_id)

    def robot_by_id(self, robot_id: str) -> Robot:
        """The robot with this id (KeyError if unknown). Not called `robot`: that name is the
        contract's field holding the robot model (`scenario.robot.lookahead_m`)."""
        for g in self.groups:
            for r in g.robots:
                if r.id == robot_id:
                    return r
        raise KeyError(robot_id)

    def lookahead_point(self, pose: Sequence[float]) -> Vec2:
        """Look-ahead point p [m] of a wheel-centre pose [x m, y m, phi rad] (eq. 13)."""
        x, y, phi = pose[0], pose[1], pose[2]
        ell = self.robot.lookahead_m
        return (x + ell * math.cos(phi), y + ell * math.sin(phi))


# --------------------------------------------------------------------------- geometry (pure)



def ellipse_from_margin(uv: np.ndarray, margin: float, sides: int = 64) -> tuple[float, float]:
    """Smallest-area ellipse (a >= b) [m], axes fixed along the frame of `uv` (points (n, 2)
    in the ellipse frame: u along the major axis, centred on the ellipse centre [m]), that
    encloses a disc of radius `margin` [m] around every point.

    Sound and tight: each disc is replaced by the regular `sides`-gon circumscribed about it
    (vertices at radius margin / cos(pi / sides)); a convex ellipse holding every vertex holds
    every polygon, hence every disc. For a given a the smallest b follows in closed form; a is
    searched on a fine geometric grid, then refined; the result is checked numerically.
    """
    centres = np.asarray(uv, dtype=float).reshape(-1, 2)
    ang = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    rv = margin / math.cos(math.pi / sides)
    cu = np.abs(centres[:, :1] + rv * np.cos(ang)[None, :]).ravel()
    cv = np.abs(centres[:, 1:] + rv * np.sin(ang)[None, :]).ravel()
    a_min = float(cu.max())
    a_hi = 8.0 * max(a_min, float(cv.max()))

    def best_on(grid: np.ndarray) -> tuple[float, float, int]:
        # b(a)^2 = max_i cv_i^2 / (1 - cu_i^2 / a^2); infeasible where a <= cu_i
        denom = 1.0 - (cu[None, :] / grid[:, None]) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            b2 = np.where(denom > 0, cv[None, :] ** 2 / denom, np.inf).max(axis=1)
        b = np.sqrt(b2)
        area = np.where(b <= grid, grid * b, np.inf)
        k = int(np.argmin(area))
        return float(grid[k]), float(b[k]), k

    grid = a_min * np.geomspace(1.0 + 1e-9, a_hi / a_min, 4000)
    a, b, k = best_on(grid)
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    a, b, _ = best_on(np.linspace(lo, hi, 2001))
    # Float safety: inflate by a part in 1e9 so the verification below never fails on rounding.
    a, b = a * (1 + 1e-9), b * (1 + 1e-9)
    if b > a:  # only when the refined optimum sits exactly at a == b
        a = b
    if not _discs_inside(centres, margin, a, b):  # pragma: no cover - sound by construction
        raise ValueError("internal: ellipse from margin does not enclose the discs")
    return a, b


def _discs_inside(uv: np.ndarray, r: float, a: float, b: float, samples: int = 90) -> bool:
    """Numerical check: sampled boundary points of every disc are inside the ellipse."""
    ang = np.linspace(0.0, 2 * math.pi, samples, endpoint=False)
    u = uv[:, 0:1] + r * np.cos(ang)[None, :]
    v = uv[:, 1:2] + r * np.sin(ang)[None, :]
    return bool(((u / a) ** 2 + (v / b) ** 2 <= 1.0 + 1e-9).all())



# ------------------------------------------------------------------------ errors & formatting


def _fmt_value(value: Any) -> str:
    """A value as it would be written in TOML-ish form (short)."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, BaseModel):
        value = value.model_dump()
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fmt_loc(loc: Sequence[Any]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


class _Fail:
    """Builds ScenarioErrors that name the source, the field path, the value and the rule."""

    def __init__(self, source: str) -> None:
        self.source = source

    def __call__(
        self, path: str, rule: str, value: Any = ..., *, show: bool = True
    ) -> ScenarioError:
        if value is ... or not show:
            return ScenarioError(f"{self.source}: {path}: {rule}")
        return ScenarioError(f"{self.source}: {path} = {_fmt_value(value)}: {rule}")


_PYDANTIC_RULES: dict[str, str] = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "string_pattern_mismatch": "must match {pattern} (a simple key chunk)",
    "extra_forbidden": "unknown field (not in the schema)",
    "missing": "required field is missing",
    "too_short": "must have at least {min_length} item(s)",
    "literal_error": "must be one of {expected}",
    "float_type": "must be a number",
    "int_type": "must be an integer",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "model_type": "must be a table",
    "dict_type": "must be a table",
    "too_long": "must have at most {max_length} item(s)",
}


def _from_validation_error(source: str, exc: ValidationError) -> ScenarioError:
    """One clear message from pydantic's first error (and a count of the others)."""
    errors = exc.errors()
    # Union members (e.g. edges list | "complete") each report; prefer the most specific.
    first = errors[0]
    loc = [
        p
        for p in first["loc"]
        if not (isinstance(p, str) and p.startswith(("list[", "literal[", "tuple[")))
    ]
    template = _PYDANTIC_RULES.get(first["type"])
    ctx = first.get("ctx") or {}
    ctx = {k: (f"{v:g}" if isinstance(v, float) else v) for k, v in ctx.items()}
    rule = template.format(**ctx) if template else first["msg"]
    rule = rule.removeprefix("Value error, ")
    # A fault's kind tag (faults[i].random_loss.p) is not a field: drop it from the path.
    if len(loc) > 2 and loc[0] == "faults" and loc[2] in FAULT_KINDS:
        loc = loc[:2] + loc[3:]
    if first["type"] in ("union_tag_invalid", "union_tag_not_found"):
        loc = [*loc, "kind"]
        first = {**first, "input": ctx.get("tag")}
        rule = f"must be one of {list(FAULT_KINDS)}"
    path = _fmt_loc(loc)
    more = f" (and {len(errors) - 1} more error(s))" if len(errors) > 1 else ""
    if first["type"] == "missing":
        return ScenarioError(f"{source}: {path}: {rule}{more}")
    return ScenarioError(f"{source}: {path} = {_fmt_value(first.get('input'))}: {rule}{more}")


# ------------------------------------------------------------------------------- overrides


def _unwrap(tp: Any) -> Any:
    """Strip Optional/Annotated/Union-with-Literal down to the structural type."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        if origin in (Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            structural = [a for a in args if typing.get_origin(a) is not Literal]
            tp = structural[0] if structural else args[0]
            continue
        return tp


def _check_path(parts: list[str], data: Any) -> list[str | int]:
    """Validate a dotted override path against the schema (and list lengths in data).
    Returns the parts with list indices as ints; raises KeyError(prefix, why) if unknown."""
    tp: Any = Scenario
    node = data
    out: list[str | int] = []
    for k, part in enumerate(parts):
        prefix = ".".join(parts[: k + 1])
        tp = _unwrap(tp)
        origin = typing.get_origin(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            extra = tp.model_config.get("extra") == "allow"
            if part not in tp.model_fields and not extra:
                raise KeyError(prefix, f"unknown field {part!r}")
            tp = tp.model_fields[part].annotation if part in tp.model_fields else Any
            out.append(part)
            node = node.get(part) if isinstance(node, dict) else None
        elif origin in (list, tuple):
            if not part.isdigit():
                raise KeyError(prefix, f"{part!r} is not a list index")
            idx = int(part)
            length = len(node) if isinstance(node, list) else 0
            if origin is list and idx >= length:
                raise KeyError(prefix, f"index {idx} out of range (the file has {length})")
            if origin is tuple and idx >= len(typing.get_args(tp)):
                raise KeyError(prefix, f"index {idx} out of range")
            tp = typing.get_args(tp)[0]
            out.append(idx)
            node = node[idx] if isinstance(node, list) and idx < len(node) else None
        elif tp is Any:
            out.append(part)
            node = node.get(part) if isinstance(node, dict) else None
        else:
            raise KeyError(prefix, "is a value, not a table or list")
    return out


def _parse_value(text: str) -> Any:
    """An override VALUE: a TOML value when it parses as one, else the plain string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: Iterable[str], source: str) -> dict[str, Any]:
    """A copy of TOML data with `PATH=VALUE` overrides applied (dotted path, list indices as
    numbers, e.g. `groups.0.epsilon=0.04`). The caller's data is not modified."""
    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"{source}: --set {item!r}: must be PATH=VALUE")
        path, _, raw = item.partition("=")
        path = path.strip()
        parts = path.split(".") if path else []
        if not parts or any(not p for p in parts):
            raise ScenarioError(f"{source}: --set {item!r}: empty path")
        try:
            keys = _check_path(parts, out)
        except KeyError as exc:
            prefix, why = exc.args
            raise ScenarioError(
                f"{source}: --set {item!r}: unknown path {prefix!r}: {why}"
            ) from None
        node: Any = out
        for key in keys[:-1]:
            if isinstance(key, int):
                node = node[key]
            else:
                if not isinstance(node.get(key), dict | list):
                    node[key] = {}
                node = node[key]
        last = keys[-1]
        value = _parse_value(raw.strip())
        if isinstance(last, int):
            if isinstance(node, dict):  # a tuple (e.g. centre) not present in the file
                raise ScenarioError(f"{source}: --set {item!r}: {path} is not in the file")
            if last < len(node):
                node[last] = value
            else:
                raise ScenarioError(f"{source}: --set {item!r}: index out of range")
        else:
            node[last] = value
    return out


# ------------------------------------------------------------------------------- loading


def load_scenario(
    path: str | Path, overrides: Iterable[str] = (), faults: Iterable[str] = ()
) -> Scenario:
    """Read a TOML scenario file, apply `--set PATH=VALUE` overrides, append `--fault SPEC`
    faults (fleet.faults.parse_spec), validate, derive.
    Every problem is a ScenarioError naming the file, the field, the value and the rule."""
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{source}: not UTF-8 text: {exc.reason}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    data = apply_overrides(data, overrides, source)
    specs = list(faults)
    if specs:
        data["faults"] = [*data.get("faults", []), *(parse_spec(s) for s in specs)]
    return scenario_from_data(data, source)


def scenario_from_data(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate TOML-shaped data and fill in every derived value (see the module docstring)."""
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(source, exc) from None
    return resolve(scn, source)


def scenario_from_json(text: str | bytes, source: str = "<scenario json>") -> Scenario:
    """Inverse of `Scenario.model_dump_json()` for a resolved scenario (validates again; the
    derived values must then be consistent, and the result equals the original)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ScenarioError(f"{source}: not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: must be a JSON object")
    return scenario_from_data(data, source)


def scenario_from_resolved_json(text: str | bytes, source: str = "<resolved scenario>") -> Scenario:
    """Load a scenario the orchestrator already resolved (fleet processes do this at start).

    The schema is validated again (pydantic), but the derivations are not redone: they were
    checked when the orchestrator loaded the file, and redoing them in every one of 100+
    processes costs tens of MB of peak memory (the margin-ellipse search) and start-up time.
    A file without its derived values is refused."""
    try:
        scn = Scenario.model_validate_json(text)
    except ValidationError as exc:
        raise _from_validation_error(source, exc) from None
    for k, g in enumerate(scn.groups):
        missing = [
            name for name, v in (("edges", None if g.edges == "complete" else g.edges),
                                 ("distances", g.distances), ("leader", g.leader),
                                 ("ellipse.a", g.ellipse.a), ("ellipse.b", g.ellipse.b))
            if v is None
        ] + [f"robots.{r.id}.goal" for r in g.robots if r.goal is None]
        if missing:
            raise ScenarioError(
                f"{source}: groups[{k}] ({g.id}) lacks derived values {missing}: "
                "not a resolved scenario (write it with the orchestrator)"
            )
    return scn


# ------------------------------------------------------------------------------ derivation


def resolve(scn: Scenario, source: str = "<scenario>") -> Scenario:
    """Check the cross-field rules and return a new Scenario with every derived value filled
    in (edges, distances, leader, ellipse a/b/theta0, theta_form, robot goals). Idempotent:
    resolving a resolved scenario returns an equal one. `scn` is not modified."""
    fail = _Fail(source)
    _check_globals(scn, fail)
    for k, obs in enumerate(scn.obstacles):
        _check_obstacle(obs, f"obstacles[{k}]", fail)
    groups = [_resolve_group(scn, g, k, fail) for k, g in enumerate(scn.groups)]
    out = scn.model_copy(update={"groups": groups})
    _check_placement(out, fail)
    check_faults(out, fail)
    return out


def _check_globals(scn: Scenario, fail: _Fail) -> None:
    for axis in ("x", "y"):
        lo, hi = getattr(scn.field, axis)
        if not lo < hi:
            raise fail(f"field.{axis}", f"must be [min, max] with {axis}[0] < {axis}[1]", [lo, hi])
        if 2 * scn.field.margin_m >= hi - lo:
            raise fail("field.margin_m", f"leaves no room inside field.{axis}", scn.field.margin_m)
    r = scn.rates
    for fast, slow in (("plant_hz", "camera_hz"), ("camera_hz", "control_hz")):
        fv, sv = getattr(r, fast), getattr(r, slow)
        ratio = fv / sv
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            raise fail(
                f"rates.{fast}",
                f"must be an integer multiple of rates.{slow} = {sv!r} (got ratio {ratio:g})",
                fv,
            )
    age = scn.controller.max_data_age_s
    if age is not None and age < scn.noise.latency_s + 1.0 / r.control_hz - 1e-9:
        raise fail(
            "controller.max_data_age_s",
            f"must be >= noise.latency_s + 1 / rates.control_hz = "
            f"{scn.noise.latency_s + 1.0 / r.control_hz:g} s (the age ellipses have by design)",
            age,
        )
    seen_groups: set[str] = set()
    seen_robots: dict[str, str] = {}
    for k, g in enumerate(scn.groups):
        if g.id in seen_groups:
            raise fail(f"groups[{k}].id", "duplicate group id", g.id)
        seen_groups.add(g.id)
        for i, rob in enumerate(g.robots):
            if rob.id in seen_robots:
                raise fail(
                    f"groups[{k}].robots[{i}].id",
                    f"duplicate robot id (already in group {seen_robots[rob.id]!r}); "
                    "robot ids must be unique across the scenario",
                    rob.id,
                )
            seen_robots[rob.id] = g.id


def _check_obstacle(obs: Obstacle, path: str, fail: _Fail) -> None:
    if obs.shape == "circle":
        if obs.radius is None:
            raise fail(f"{path}.radius", "a circle obstacle needs radius > 0 [m]")
        if obs.a is not None or obs.b is not None:
            raise fail(f"{path}", "a circle obstacle takes radius, not a/b")
    else:
        if obs.a is None or obs.b is None:
            raise fail(f"{path}", "an ellipse obstacle needs a and b (a >= b > 0) [m]")
        if obs.b > obs.a:
            raise fail(f"{path}.b", f"must be <= a = {obs.a!r} (a is the major semi-axis)", obs.b)
        if obs.radius is not None:
            raise fail(f"{path}.radius", "an ellipse obstacle takes a/b, not radius", obs.radius)


def _resolve_group(scn: Scenario, g: Group, k: int, fail: _Fail) -> Group:
    gp = f"groups[{k}]"
    ids = g.member_ids()
    n = len(ids)
    pts = np.array([scn.lookahead_point(r.start) for r in g.robots], dtype=float)
    index = {rid: i for i, rid in enumerate(ids)}

    # --- edges
    edges = g.edge_list()
    seen: set[frozenset[str]] = set()
    for e, (a, b) in enumerate(edges):
        for end in (a, b):
            if end not in index:
                raise fail(
                    f"{gp}.edges[{e}]", f"robot {end!r} is not a member of group {g.id!r}", [a, b]
                )
        if a == b:
            raise fail(f"{gp}.edges[{e}]", "self loop (an edge joins two different robots)", [a, b])
        key = frozenset((a, b))
        if key in seen:
            raise fail(f"{gp}.edges[{e}]", "duplicate edge", [a, b])
        seen.add(key)
    if n == 1 and edges:
        raise fail(f"{gp}.edges", "a single-robot group has no edges", [list(e) for e in edges])
    if n >= 2:
        hops = hop_distances(ids, edges, ids[0])
        if len(hops) < n:
            missing = [i for i in ids if i not in hops]
            raise fail(
                f"{gp}.edges",
                f"formation graph is not connected (cannot reach {missing})",
                show=False,
            )

    # --- distances (between look-ahead points of the start shape)
    # Rounded to 1e-12 m so that e.g. 0.9999999999999998 reads 1.0 (far below any tolerance).
    start_d = [round(float(np.linalg.norm(pts[index[a]] - pts[index[b]])), 12) for a, b in edges]
    if g.distances is None:
        distances = start_d
        for e, d in enumerate(distances):
            if d <= g.epsilon:
                raise fail(
                    f"{gp}.edges[{e}]",
                    f"start distance {d:.6g} m must be > epsilon = "
                    f"{g.epsilon!r} (robots too close)",
                    list(edges[e]),
                )
    else:
        distances = list(g.distances)
        if len(distances) != len(edges):
            raise fail(
                f"{gp}.distances",
                f"has {len(distances)} entries; must equal the number of edges ({len(edges)})",
                distances,
            )
        for e, (want, have) in enumerate(zip(distances, start_d, strict=True)):
            if want <= g.epsilon:
                raise fail(f"{gp}.distances[{e}]", f"must be > epsilon = {g.epsilon!r}", want)
            if abs(want - have) > g.epsilon:
                a, b = edges[e]
                raise fail(
                    f"{gp}.distances[{e}]",
                    f"start distance {a}-{b} between look-ahead "
                    f"points is {have:.6g} m; must agree within epsilon = {g.epsilon!r}",
                    want,
                )

    # --- rigidity
    if n >= 2:
        rank = rigidity_rank(pts, [(index[a], index[b]) for a, b in edges])
        if rank != 2 * n - 3:
            raise fail(
                f"{gp}.edges",
                f"formation graph is not rigid at the start shape: rigidity "
                f"matrix rank {rank} < 2n-3 = {2 * n - 3} (add edges)",
                show=False,
            )

    # --- leader
    centroid = pts.mean(axis=0)
    off_centre = {rid: float(np.linalg.norm(pts[index[rid]] - centroid)) for rid in ids}
    if g.leader is not None:
        if g.leader not in index:
            raise fail(f"{gp}.leader", f"not a member of group {g.id!r} (members {ids})", g.leader)
        leader = g.leader
    else:
        too_close = [rid for rid in ids if off_centre[rid] < LEADER_CENTROID_MIN_M]
        leader = choose_leader(ids, edges, too_close)
    if n >= 2 and off_centre[leader] < LEADER_CENTROID_MIN_M:
        raise fail(
            f"{gp}.leader",
            f"is {off_centre[leader]:.3g} m from the formation centroid; "
            f"must be >= {LEADER_CENTROID_MIN_M} m to define the ellipse angle",
            leader,
        )
    if (
        scn.controller.dissemination == "direct"
        and len([1 for a, b in edges if leader in (a, b)]) != n - 1
    ):
        raise fail(
            "controller.dissemination",
            f"direct needs the leader {leader!r} of group "
            f"{g.id!r} adjacent to every member (use auto or consensus)",
            "direct",
        )

    # --- ellipse and angular coordinates
    theta0 = principal_angle(pts)
    el = g.ellipse
    uv = to_frame(pts, centroid, theta0)
    if el.theta0 is not None and abs(wrap_angle(el.theta0 - theta0)) > _DERIVED_TOL:
        raise fail(
            f"{gp}.ellipse.theta0",
            f"is derived from the start shape (PCA: {theta0!r}); omit it",
            el.theta0,
        )
    if (el.a is None) != (el.b is None):
        raise fail(f"{gp}.ellipse", "give both a and b, or margin", show=False)
    if el.a is None and el.margin is None:
        raise fail(f"{gp}.ellipse", "give a and b, or margin", show=False)
    if el.margin is not None:
        a_m, b_m = ellipse_from_margin(uv, el.margin)
    ax: float
    bx: float
    if el.a is not None and el.b is not None:
        ax, bx = el.a, el.b
        if bx > ax:
            raise fail(
                f"{gp}.ellipse.b",
                f"must be <= a = {ax!r} (a is the major semi-axis, along "
                "the start shape's principal axis)",
                bx,
            )
        if el.margin is not None and (abs(ax - a_m) > _DERIVED_TOL or abs(bx - b_m) > _DERIVED_TOL):
            raise fail(
                f"{gp}.ellipse",
                f"give either a and b or margin, not both (margin "
                f"{el.margin!r} gives a = {a_m:.6g}, b = {b_m:.6g})",
                show=False,
            )
        if n == 1 and ax != bx:
            raise fail(
                f"{gp}.ellipse.b", f"a single robot has no orientation: must equal a = {ax!r}", bx
            )
        for i, (u, v) in enumerate(uv):
            if (u / ax) ** 2 + (v / bx) ** 2 > 1.0 + 1e-12:
                raise fail(
                    f"{gp}.ellipse",
                    f"a = {ax!r}, b = {bx!r} does not enclose robot "
                    f"{ids[i]!r} of the start shape (centroid-frame point "
                    f"({u:.4g}, {v:.4g}))",
                    show=False,
                )
    else:
        ax, bx = a_m, b_m
    ellipse = el.model_copy(update={"a": float(ax), "b": float(bx), "theta0": float(theta0)})

    # --- goals
    goals: list[Vec2]
    explicit = [r.goal for r in g.robots]
    if g.goal is not None:
        rot = math.radians(g.goal.rotation_deg)
        c, s = math.cos(rot), math.sin(rot)
        gc = g.goal.centre
        goals = []
        for p in pts:
            dx, dy = p - centroid
            goals.append((float(gc[0] + c * dx - s * dy), float(gc[1] + s * dx + c * dy)))
        for i, eg in enumerate(explicit):
            if eg is not None and math.dist(eg, goals[i]) > _GOAL_TOL_M:
                raise fail(
                    f"{gp}.robots[{i}].goal",
                    f"give either {gp}.goal or every robot's "
                    f"goal, not both (group goal gives {list(goals[i])})",
                    list(eg),
                )
    else:
        missing = [ids[i] for i, eg in enumerate(explicit) if eg is None]
        if missing:
            raise fail(
                f"{gp}.goal",
                f"give {gp}.goal (centre, rotation_deg) or a goal for every "
                f"robot (missing for {missing})",
                show=False,
            )
        goals = [(float(eg[0]), float(eg[1])) for eg in explicit if eg is not None]
        for e, (ra, rb) in enumerate(edges):
            d = math.dist(goals[index[ra]], goals[index[rb]])
            if abs(d - distances[e]) > g.epsilon:
                raise fail(
                    f"{gp}.robots[{index[rb]}].goal",
                    f"goal distance {ra}-{rb} is {d:.6g} "
                    f"m but the formation keeps {distances[e]:.6g} +/- {g.epsilon!r} m "
                    "(unreachable)",
                    list(goals[index[rb]]),
                )

    robots = []
    for i, rob in enumerate(g.robots):
        u, v = uv[i]
        tf = (
            wrap_angle(math.atan2(float(v), float(u)))
            if off_centre[rob.id] >= LEADER_CENTROID_MIN_M
            else 0.0
        )
        if rob.theta_form is not None and abs(wrap_angle(rob.theta_form - tf)) > _DERIVED_TOL:
            raise fail(
                f"{gp}.robots[{i}].theta_form",
                f"is derived from the start shape ({tf!r}); omit it",
                rob.theta_form,
            )
        robots.append(rob.model_copy(update={"goal": goals[i], "theta_form": float(tf)}))

    return g.model_copy(
        update={
            "robots": robots,
            "edges": [(a, b) for a, b in edges],
            "distances": [float(d) for d in distances],
            "leader": leader,
            "ellipse": ellipse,
        }
    )


def _check_placement(scn: Scenario, fail: _Fail) -> None:
    """Start and goal look-ahead points: inside the field, outside obstacles; starts outside
    other groups' start ellipses."""
    f = scn.field
    x0, x1 = f.x[0] + f.margin_m, f.x[1] - f.margin_m
    y0, y1 = f.y[0] + f.margin_m, f.y[1] - f.margin_m
    ellipses = []
    for g in scn.groups:
        pts = np.array([scn.lookahead_point(r.start) for r in g.robots])
        c = pts.mean(axis=0)
        ellipses.append((g.id, float(c[0]), float(c[1]), g.ellipse))
    for k, g in enumerate(scn.groups):
        for i, rob in enumerate(g.robots):
            rp = f"groups[{k}].robots[{i}]"
            p = scn.lookahead_point(rob.start)
            for what, q, where in (("start", p, "start"), ("goal", rob.goal, "goal")):
                if q is None:
                    continue
                if not (x0 <= q[0] <= x1 and y0 <= q[1] <= y1):
                    raise fail(
                        f"{rp}.{where}",
                        f"{what} look-ahead point ({q[0]:.4g}, {q[1]:.4g}) "
                        f"is outside the field x [{x0:.4g}, {x1:.4g}], y [{y0:.4g}, "
                        f"{y1:.4g}] (field.margin_m = {f.margin_m!r} included)",
                        list(rob.start if where == "start" else q),
                    )
                for s, obs in enumerate(scn.obstacles):
                    if obs.h(q) < 0:
                        raise fail(
                            f"{rp}.{where}",
                            f"{what} look-ahead point ({q[0]:.4g}, "
                            f"{q[1]:.4g}) is inside obstacles[{s}] (h < 0)",
                            list(rob.start if where == "start" else q),
                        )
            for gid, cx, cy, el in ellipses:
                if gid == g.id or el.a is None or el.b is None or el.theta0 is None:
                    continue
                if ellipse_h(p[0] - cx, p[1] - cy, el.a, el.b, el.theta0) < 0:
                    raise fail(
                        f"{rp}.start",
                        f"start look-ahead point ({p[0]:.4g}, {p[1]:.4g}) is "
                        f"inside group {gid!r}'s start ellipse (h_avf < 0)",
                        list(rob.start),
                    )
