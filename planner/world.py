"""The planner's inputs: the static map of a scenario and a formation's footprint.

Pure data (numpy arrays in frozen dataclasses); no pydantic, no transport. `from_scenario`
and `formation_problem` read a validated scenario duck-typed (attributes only), so this
module never imports fleet.scenario (tests/unit/test_architecture.py, maths rule).
Frames: world frame [m], angles [rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.geometry import lookahead_points

FloatArray = NDArray[np.float64]

__all__ = ["Footprint", "StaticMap", "fit_rotation", "formation_pose", "formation_problem",
           "reference_point", "reference_points"]


def _frozen(a: ArrayLike, cols: int, name: str) -> FloatArray:
    """A read-only finite float (K, cols) copy of `a`, or ValueError naming `name`."""
    out = np.array(a, dtype=np.float64).reshape(-1, cols) if np.size(a) else np.zeros((0, cols))
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {out.tolist()}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class StaticMap:
    """The static obstacles and the drivable field, world frame.

    circles: (M, 3) [x m, y m, r m], r > 0, sizes as in the scenario (not grown).
    ellipses: (E, 5) [x m, y m, a m, b m, theta rad], a, b > 0 semi-axes, a along theta.
    field: (x_min, x_max, y_min, y_max) [m]: the region every footprint point must stay in
        (less its clearance); from a scenario it is the field less `field.margin_m`.
    """

    circles: FloatArray
    ellipses: FloatArray
    field: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        c = _frozen(self.circles, 3, "circles")
        e = _frozen(self.ellipses, 5, "ellipses")
        if c.size and not np.all(c[:, 2] > 0):
            raise ValueError(f"circles radii must be > 0, got {c[:, 2].tolist()}")
        if e.size and not np.all(e[:, 2:4] > 0):
            raise ValueError(f"ellipses semi-axes must be > 0, got {e[:, 2:4].tolist()}")
        f = tuple(float(v) for v in self.field)
        if len(f) != 4 or not all(map(math.isfinite, f)) or not (f[0] < f[1] and f[2] < f[3]):
            raise ValueError(f"field must be finite (x_min < x_max, y_min < y_max), got {f}")
        object.__setattr__(self, "circles", c)
        object.__setattr__(self, "ellipses", e)
        object.__setattr__(self, "field", f)

    @classmethod
    def from_scenario(cls, sc: Any) -> StaticMap:
        """The map of a validated scenario (fleet.scenario.Scenario, read duck-typed):
        its circle and ellipse obstacles, and its field less `field.margin_m`."""
        circles = [(o.centre[0], o.centre[1], o.radius) for o in sc.obstacles
                   if o.shape == "circle"]
        ellipses = [(o.centre[0], o.centre[1], o.a, o.b, o.theta) for o in sc.obstacles
                    if o.shape == "ellipse"]
        m = float(sc.field.margin_m)
        fx, fy = sc.field.x, sc.field.y
        return cls(np.array(circles, dtype=np.float64).reshape(-1, 3),
                   np.array(ellipses, dtype=np.float64).reshape(-1, 5),
                   (fx[0] + m, fx[1] - m, fy[0] + m, fy[1] - m))

    def smallest_feature_m(self) -> float:
        """Half the smallest obstacle width [m] (min circle radius, min ellipse semi-axis);
        inf for an empty map. Sets how finely a motion is checked (planner.se2)."""
        sizes = [*self.circles[:, 2].tolist(), *self.ellipses[:, 2:4].ravel().tolist()]
        return min(sizes) if sizes else math.inf


@dataclass(frozen=True)
class Footprint:
    """A formation's controlled points and the clearance each must keep.

    offsets: (N, 2) [m] the points (look-ahead points) relative to the formation centroid,
        formation frame at rotation 0 = the start shape as placed in the scenario.
    clearance_m: >= 0 [m] every point keeps this distance from every obstacle and the field
        edge (the caller adds body radius, look-ahead offset and estimate margins).
    """

    offsets: FloatArray
    clearance_m: float

    def __post_init__(self) -> None:
        off = _frozen(self.offsets, 2, "offsets")
        if off.shape[0] == 0:
            raise ValueError("offsets must hold at least one point, got shape (0, 2)")
        c = float(self.clearance_m)
        if not (c >= 0.0 and math.isfinite(c)):
            raise ValueError(f"clearance_m must be finite and >= 0, got {self.clearance_m!r}")
        object.__setattr__(self, "offsets", off)
        object.__setattr__(self, "clearance_m", c)

    @classmethod
    def from_points(cls, points: ArrayLike, clearance_m: float) -> tuple[Footprint, FloatArray]:
        """The footprint of points (N, 2) [m] world frame, and their centroid (2,) [m]."""
        p = _frozen(points, 2, "points")
        centroid = p.mean(axis=0)
        return cls(p - centroid, clearance_m), centroid

    def radius_m(self) -> float:
        """The largest distance of a point from the centroid [m] (0 for one point)."""
        return float(np.max(np.hypot(self.offsets[:, 0], self.offsets[:, 1])))


def reference_points(footprint: Footprint, pose: ArrayLike) -> FloatArray:
    """Every point's reference (N, 2) [m] world frame: (x, y) + R(theta) offsets[i] for
    pose (3,) [x m, y m, theta rad] (e.g. the carrot of planner.track)."""
    x, y, th = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    c, s = math.cos(th), math.sin(th)
    o = footprint.offsets
    return np.column_stack((x + c * o[:, 0] - s * o[:, 1], y + s * o[:, 0] + c * o[:, 1]))


def reference_point(footprint: Footprint, pose: ArrayLike, index: int) -> tuple[float, float]:
    """Robot `index`'s reference point (x, y) [m] world frame: (x, y) + R(theta)
    offsets[index] for pose (3,) [x m, y m, theta rad]."""
    n = footprint.offsets.shape[0]
    if not 0 <= index < n:
        raise ValueError(f"index must be in [0, {n}), got {index!r}")
    x, y, th = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    ox, oy = footprint.offsets[index].tolist()
    c, s = math.cos(th), math.sin(th)
    return (x + c * ox - s * oy, y + s * ox + c * oy)


def fit_rotation(src: FloatArray, dst: FloatArray) -> float:
    """The rotation [rad] that best maps centred points src onto centred dst (N, 2)
    (least squares, 2-D Kabsch)."""
    num = float(np.sum(src[:, 0] * dst[:, 1] - src[:, 1] * dst[:, 0]))
    den = float(np.sum(src[:, 0] * dst[:, 0] + src[:, 1] * dst[:, 1]))
    return math.atan2(num, den) if (num or den) else 0.0


def formation_pose(footprint: Footprint, points: ArrayLike) -> FloatArray:
    """The pose (3,) [x m, y m, theta rad] of a formation whose points (N, 2) [m] world
    frame (rows as footprint.offsets) are given: their centroid and the least-squares
    rotation of the offsets onto them (theta in (-pi, pi]; unwrap it against the path's,
    e.g. planner.track.carrot does). For a single point theta is 0."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if p.shape != footprint.offsets.shape or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be finite with shape {footprint.offsets.shape}, "
                         f"got {p.shape}")
    c = p.mean(axis=0)
    return np.array([c[0], c[1], fit_rotation(footprint.offsets, p - c)])


def formation_problem(sc: Any, group_index: int, clearance_m: float | None = None
                      ) -> tuple[Footprint, FloatArray, FloatArray]:
    """Group `group_index` of a resolved scenario (duck-typed) as a planning problem:
    its footprint (start look-ahead points about their centroid), start (3,) and goal (3,)
    [x m, y m, theta rad] poses of the centroid. The goal is the group goal (centre,
    rotation_deg), or else the rigid fit of the members' goals. clearance_m defaults to
    robot.radius_m + robot.lookahead_m (the body around the look-ahead point)."""
    g = sc.groups[group_index]
    poses = np.array([r.start for r in g.robots], dtype=np.float64)
    pts = lookahead_points(poses, float(sc.robot.lookahead_m))
    clear = (float(sc.robot.radius_m) + float(sc.robot.lookahead_m)
             if clearance_m is None else clearance_m)
    fp, centroid = Footprint.from_points(pts, clear)
    start = np.array([centroid[0], centroid[1], 0.0])
    if g.goal is not None:
        goal = np.array([g.goal.centre[0], g.goal.centre[1], math.radians(g.goal.rotation_deg)])
    else:
        gp = np.array([r.goal for r in g.robots], dtype=np.float64)
        gc = gp.mean(axis=0)
        goal = np.array([gc[0], gc[1], fit_rotation(fp.offsets, gp - gc)])
    return fp, start, goal
