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
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Vec2 = tuple[float, float]
Pose3 = tuple[float, float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ClassK(_Model):
    """beta(h) = gamma * h**power (extended class-K for odd power)."""

    gamma: float = 1.0
    power: float = 3.0


class Gains(_Model):
    formation: ClassK = ClassK(gamma=1000.0)
    obstacle: ClassK = ClassK(gamma=1000.0)
    group: ClassK = ClassK(gamma=0.1)
    boundary: ClassK = ClassK(gamma=1000.0)
    # baseline all_pairs scheme: robots of other groups as circles
    robot: ClassK = ClassK(gamma=0.1)


class Field2D(_Model):
    x: Vec2 = (-2.64, 2.64)
    y: Vec2 = (-1.49, 1.49)
    boundary_cbf: bool = True
    # keep look-ahead points this far inside the field [m]
    margin_m: float = 0.0


class Rates(_Model):
    plant_hz: float = 100.0
    camera_hz: float = 20.0
    control_hz: float = 20.0


class Noise(_Model):
    position_std_m: float = 0.0
    heading_std_rad: float = 0.0
    latency_s: float = 0.0


class RobotModel(_Model):
    """Unicycle model and limits (TurtleBot3 Burger by default)."""

    lookahead_m: float = 0.06
    v_max: float = 0.22
    omega_max: float = 2.84
    radius_m: float = 0.105
    command_timeout_s: float = 0.5


class Controller(_Model):
    kp: float = 0.8
    speed_limit: float = 0.1  # |u_hat| <= speed_limit [m/s]
    u_box: float | None = 0.15  # |u_x|, |u_y| <= u_box [m/s] in the QP; None = no box
    group_avoidance: Literal["paper", "moving"] = "moving"
    inter_group: Literal["leaders", "all_pairs"] = "leaders"
    dissemination: Literal["auto", "direct", "consensus"] = "auto"
    dissemination_rounds: int = 10
    consensus_rounds: int = 1
    # radius of the circle each other-group robot is avoided as (all_pairs baseline) [m]
    robot_avoid_radius_m: float = 0.3
    deadlock_resolution: bool = True
    deadlock_speed_m_s: float = 0.01
    deadlock_time_s: float = 2.0


class Obstacle(_Model):
    shape: Literal["circle", "ellipse"] = "circle"
    centre: Vec2
    radius: float | None = None  # circle
    a: float | None = None  # ellipse semi-axes, theta [rad]
    b: float | None = None
    theta: float = 0.0


class EllipseSpec(_Model):
    """Either a and b, or margin (radius of the disc around every robot the ellipse must
    enclose, major axis along the start shape's principal axis)."""

    a: float | None = None
    b: float | None = None
    margin: float | None = None
    theta0: float | None = None  # derived


class Goal(_Model):
    """Formation goal: centre [m] and rotation of the start shape about its centroid [deg]."""

    centre: Vec2
    rotation_deg: float = 0.0


class Robot(_Model):
    id: str
    start: Pose3
    goal: Vec2 | None = None  # explicit, or derived from the group goal
    theta_form: float | None = None  # derived


class Group(_Model):
    id: str
    robots: list[Robot]
    edges: list[tuple[str, str]] | Literal["complete"] = "complete"
    distances: list[float] | None = None
    leader: str | None = None
    epsilon: float = 0.05
    ellipse: EllipseSpec = EllipseSpec(margin=0.15)
    goal: Goal | None = None


class Fault(_Model):
    """One scheduled fault (see docs/FAULTS.md; filled in by the faults work)."""

    model_config = ConfigDict(extra="allow")
    kind: str
    at_s: float = 0.0
    duration_s: float | None = None


class Scenario(_Model):
    name: str
    description: str = ""
    seed: int = 0
    duration_s: float = 120.0
    goal_tolerance_m: float = 0.05
    field: Field2D = Field2D()
    rates: Rates = Rates()
    noise: Noise = Noise()
    robot: RobotModel = RobotModel()
    controller: Controller = Controller()
    gains: Gains = Gains()
    obstacles: list[Obstacle] = []
    groups: list[Group] = Field(min_length=1)
    faults: list[Fault] = []
