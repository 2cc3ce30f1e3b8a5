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

import math
import types
from collections.abc import Sequence
from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, Strict, create_model, field_validator, model_validator

from fleet.faults import KINDS, ConfigModel, Fault, FaultKinds  # Fault: the kinds' union
from fleet.geometry import ellipse_h, lookahead_point
from fleet.scenario.ros2 import Ros2, Ros2Robot

# Strict numbers: an int is a fine float, but a bool or a string is an error, never coerced.
# Every float is finite: the rule lives in the models' base (fleet.faults.ConfigModel).
SFloat = Annotated[float, Strict()]
SInt = Annotated[int, Strict()]
SBool = Annotated[bool, Strict()]

Vec2 = tuple[SFloat, SFloat]
Pose3 = tuple[SFloat, SFloat, SFloat]

# Simple key chunk: ids become parts of Zenoh key expressions and file names.
Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]
Pos = Annotated[float, Strict(), Field(gt=0)]
# Bounds of the run's size in time (issue 22, case 6): one day of simulated time [s], and
# rates [Hz] no plant or camera of this project comes near.
MAX_DURATION_S = 86400.0
MAX_PLANT_HZ = 10000.0
MAX_LOOP_HZ = 1000.0

# A leader closer than this to its centroid cannot define the ellipse angle [m].
LEADER_CENTROID_MIN_M = 1e-3


class _Model(ConfigModel):
    """Every part of a scenario: unknown keys are errors, floats are finite (ConfigModel)."""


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

    # Finite but absurd rates are refused with the bound named (issue 22): a plant past
    # MAX_PLANT_HZ or a camera / control loop past MAX_LOOP_HZ is no robot this runs.
    plant_hz: SFloat = Field(default=100.0, gt=0, le=MAX_PLANT_HZ)
    camera_hz: SFloat = Field(default=20.0, gt=0, le=MAX_LOOP_HZ)
    control_hz: SFloat = Field(default=20.0, gt=0, le=MAX_LOOP_HZ)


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


# The settings of `controller.profile = "paper"`: the paper's algorithm (section III).
PAPER_CONTROLLER: dict[str, Any] = {
    "circulation": False,
    "own_circulation": False,
    "deadlock_resolution": False,
    "formation_rows": "static",
    "estimate_sigmas": 0.0,
    "negative_h_slope": False,
    "planner": "off",
    "body_rows": False,
    "band_tightening": "noise",
    "band_slowdown": False,
    "ellipse_sharing": "all",
}


class Controller(_Model):
    kp: SFloat = Field(default=0.8, gt=0)  # nominal P gain (14) [1/s]
    speed_limit: SFloat = Field(default=0.1, gt=0)  # |u_hat| <= speed_limit [m/s]
    # |u_x|, |u_y| <= u_box [m/s] in the QP; None = no box
    u_box: SFloat | None = Field(default=0.15, gt=0)
    group_avoidance: Literal["paper", "moving"] = "moving"
    inter_group: Literal["leaders", "all_pairs"] = "leaders"
    dissemination: Literal["auto", "direct", "consensus"] = "auto"
    # which other groups' ellipses a leader receives (issue 24): "all" (the paper's scheme,
    # every leader hears every other leader) or "area" (by area of interest: the cells of
    # fleet.aoi sized by fleet.scenario.aoi). Validated; robots do not read it yet: every run
    # shares "all" (docs/SCENARIO.md)
    ellipse_sharing: Literal["all", "area"] = "all"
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
    # --- issue 11: liveness and ground-truth safety (docs/DESIGN.md "Liveness") ---
    # "paper" fills every setting below that the file does not give with the paper's
    # algorithm (no circulation, no nudge, no margins, static rows, flat class-K);
    # "project" keeps the project's defaults written here.
    profile: Literal["project", "paper"] = "project"
    # group circulation (agents/circulation.py): |w| <= gain * speed_limit, objects count
    # once the group's clearance is below range [m]
    circulation: SBool = True
    circulation_gain: SFloat = Field(default=1.0, gt=0)
    circulation_range_m: SFloat = Field(default=0.5, gt=0)
    # each robot also circulates about the static obstacles from its own point
    own_circulation: SBool = True
    # formation rows (8)/(9): "static" (paper: neighbours stand still) or "shared" (the
    # neighbour's reported point velocity enters the row, as the moving rule's ellipses do)
    formation_rows: Literal["static", "shared"] = "shared"
    # the estimate-error bound the collision and band rows are tightened by, in standard
    # deviations of the camera noise (0: no tightening); agents/params.py computes it
    estimate_sigmas: SFloat = Field(default=3.0, ge=0)
    # the band rows' tightening (issue 20, docs/DESIGN.md "Band on ground truth"): "bound"
    # sums every truth-versus-estimate error (fleet.scenario.band: camera noise, latency,
    # one control period, the unicycle's point, sampling), "noise" only twice
    # `estimate_error_m` (before issue 20; with estimate_sigmas = 0 no tightening at all)
    band_tightening: Literal["bound", "noise"] = "bound"
    # the nominal input slows while the band's worst edge uses more than 90 % of the
    # (tightened) band, and holds while it is broken (agents.control.BandSlowdown)
    band_slowdown: SBool = True
    # recovery for h < 0: beta(h) = min(gamma h^p, slope * h) [row units per s]; None:
    # the flat gamma h^p of the paper
    negative_h_slope: SFloat | None = Field(default=1.0, gt=0)
    # --- issue 20: the group's route (agents/route.py, planner/) ---
    # "se2": each group tracks a formation path planned in SE(2) through the static map
    # (every member plans the same path from the scenario); "off": the straight line (14)
    planner: Literal["se2", "off"] = "se2"
    # how far [m] along the path the tracked reference runs ahead of the group's centroid
    planner_lookahead_m: SFloat = Field(default=0.3, gt=0, le=5.0)
    # clearance [m] the path keeps beyond look-ahead offset and estimate error (halved,
    # then dropped, where no path keeps it)
    planner_clearance_m: SFloat = Field(default=0.1, ge=0, le=1.0)
    # --- issue 20: bodies, not points (docs/DESIGN.md "Liveness and ground-truth safety") ---
    # the collision rows on the look-ahead point keep the BODY clear (fleet.scenario.bodies):
    # obstacles grown by lookahead_m, the field shrunk to radius_m + lookahead_m, other
    # groups' ellipses and all_pairs circles grown to keep 2 (radius_m + lookahead_m)
    body_rows: SBool = True

    @model_validator(mode="before")
    @classmethod
    def _profile(cls, data: Any) -> Any:
        # the paper's algorithm for every setting the file leaves open
        if isinstance(data, dict) and data.get("profile") == "paper":
            return {**PAPER_CONTROLLER, **data}
        return data

    @field_validator("negative_h_slope", mode="before")
    @classmethod
    def _slope_off(cls, value: Any) -> Any:
        return None if value is False else value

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
    # plant = "ros2": this robot's ROS 2 topics (None: the defaults, fleet.scenario.ros2)
    ros2: Ros2Robot | None = None


class Group(_Model):
    id: Ident
    robots: list[Robot] = Field(min_length=1)
    edges: list[tuple[str, str]] | Literal["complete"] = "complete"
    distances: list[Pos] | None = None
    leader: str | None = None
    epsilon: SFloat = Field(default=0.05, gt=0)
    ellipse: EllipseSpec = EllipseSpec(margin=0.15)
    goal: Goal | None = None
    # The group's route (controller.planner = "se2", agents/route.py): poses [x m, y m,
    # theta rad] of its centroid, theta the rotation of its start shape. Derived by a run
    # (orchestration/routes.py computes once what every member would plan itself from the
    # scenario, deterministically) or written by hand; [] = planned, no way found (the
    # straight line). route_clearance_m: the clearance [m] the route keeps.
    route: list[Pose3] | None = None
    route_clearance_m: SFloat | None = Field(default=None, ge=0)

    @field_validator("route")
    @classmethod
    def _route_poses(cls, value: list[Pose3] | None) -> list[Pose3] | None:
        if value is not None and len(value) == 1:
            raise ValueError("a route needs at least 2 poses (start and goal), or [] for none")
        return value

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
    # at most one day of simulated time (MAX_DURATION_S): 1e300 passed `check` at 65c3a39
    duration_s: SFloat = Field(default=120.0, gt=0, le=MAX_DURATION_S)
    goal_tolerance_m: SFloat = Field(default=0.05, gt=0)
    field: Field2D = Field2D()
    rates: Rates = Rates()
    noise: Noise = Noise()
    robot: RobotModel = RobotModel()
    controller: Controller = Controller()
    gains: Gains = Gains()
    obstacles: list[Obstacle] = Field(default_factory=list)
    groups: list[Group] = Field(min_length=1)
    faults: list[Fault] = Field(default_factory=list)
    # what moves the robots: "sim" (plant_sim and camera_sim) or "ros2" (real or simulated
    # ROS 2 robots through ros2_bridge, docs/ROS2.md; realtime mode only)
    plant: Literal["sim", "ros2"] = "sim"
    ros2: Ros2 = Ros2()

    # the fault kinds `faults` holds (scenario_model makes a Scenario of other kinds)
    fault_kinds: ClassVar[FaultKinds] = KINDS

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

    def estimate_error_m(self) -> float:
        """Bound [m] on the error of a robot's estimate of its own look-ahead point:
        controller.estimate_sigmas x (camera position std + l x heading std), plus the
        distance the point can move during the camera latency at the nominal speed limit.
        The collision rows are tightened by it (docs/DESIGN.md "Liveness"); the band rows
        by twice it only with controller.band_tightening = "noise", else by the sum of
        every error source (fleet.scenario.band, docs/DESIGN.md "Band on ground truth")."""
        k = self.controller.estimate_sigmas
        n = self.noise
        if k == 0.0:
            return 0.0
        return (k * (n.position_std_m + self.robot.lookahead_m * n.heading_std_rad)
                + n.latency_s * self.controller.speed_limit)

    def lookahead_point(self, pose: Sequence[float]) -> Vec2:
        """Look-ahead point p [m], world frame, of a wheel-centre pose [x m, y m, phi rad]
        (eq. 13, fleet.geometry.lookahead_point). ValueError for a non-finite pose."""
        p = lookahead_point(pose, self.robot.lookahead_m)
        return (float(p[0]), float(p[1]))


def scenario_model(kinds: FaultKinds) -> type[Scenario]:
    """The Scenario schema whose `faults` are the kinds of `kinds`: Scenario itself for the
    kinds of fleet.faults.kinds, else a subclass (e.g. with a kind a test registers)."""
    if kinds == Scenario.fault_kinds:
        return Scenario
    faults_type: Any = types.GenericAlias(list, (kinds.union(),))  # list[<the union>]
    model = create_model("Scenario", __base__=Scenario, __module__=__name__,
                         faults=(faults_type, Field(default_factory=list)))
    model.fault_kinds = kinds
    return model
