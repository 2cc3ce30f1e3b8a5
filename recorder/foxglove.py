"""Foxglove visual messages derived from ground truth, telemetry and the scenario (pure).

Topics written by the recorder:

- ``/scene`` (``foxglove.SceneUpdate``, JSON, schema vendored in ``recorder/schemas``): frame
  "world" = the scenario's world frame [m], z up (the plane is z = 0). Entities:
  ``robot/<id>`` (body cylinder at the wheel centre, heading arrow, look-ahead point sphere,
  label), ``obstacle/<k>`` (cylinder; an ellipse obstacle is a cylinder scaled 2a x 2b and
  turned by theta), ``ellipse/<g>`` (the group's ellipse from truth, flat translucent
  cylinder plus outline), ``edges/<g>`` (formation graph between look-ahead points, green
  inside the +/- epsilon band, red outside), ``goal/<g>`` (goal markers of the look-ahead
  points), ``field`` (working-area outline).
- ``/plot/<robot>/h`` (``fleet.plot.SafetyValues``): from each Telemetry, the minimum believed
  value of every h family (``<family>_min``), slack, |u| [m/s] and the solve time [us].
- ``/plot/edges`` (``fleet.plot.EdgeDistances``): from truth, every formation edge's
  look-ahead distance [m], desired distance [m] and error [m].
- ``/tf`` (``foxglove.FrameTransforms``) and ``/plot/<robot>/speed`` (``fleet.plot.Speed``):
  world -> ``<robot>/base_footprint`` and the applied (v, omega), with each scene
  (``recorder.frames``).

Entity timestamps are the receive (log) time, which is Foxglove's playback clock for a
recording; the simulated time [s] is in each entity's metadata ("sim_t") and in the plots' "t".
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from fleet.geometry import ellipse_angle, lookahead_point, principal_angle
from fleet.scenario import Scenario
from fleet.wire.messages import Telemetry, Truth

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"
SCENE_TOPIC = "/scene"
EDGES_TOPIC = "/plot/edges"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
H_SCHEMA_NAME = "fleet.plot.SafetyValues"
EDGES_SCHEMA_NAME = "fleet.plot.EdgeDistances"
FRAME = "world"

# Display sizes [m]: thin enough to read the geometry, tall enough to see in 3D.
_BODY_HEIGHT = 0.06
_FLAT = 0.004
_OBSTACLE_HEIGHT = 0.15
_POINT_DIAMETER = 0.03
_GOAL_DIAMETER = 0.04
_LINE = 0.01
_ELLIPSE_SEGMENTS = 48
# Every SceneEntity must list all of these (required by the schema), empty when unused.
_PRIMITIVE_KINDS = (
    "arrows",
    "cubes",
    "spheres",
    "cylinders",
    "lines",
    "triangles",
    "texts",
    "models",
)

# One colour per group (cycled), RGBA in [0, 1].
_PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
)
_OK = (0.1, 0.75, 0.2)
_BAD = (0.9, 0.1, 0.1)
_GREY = (0.5, 0.5, 0.5)

H_PLOT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": H_SCHEMA_NAME,
    "description": "Believed safety values of one robot per control step (from Telemetry). "
    "t: simulated time [s]; <family>_min: minimum h of that family (formation, obstacle, "
    "group, boundary, robot...) [m^2 or dimensionless, as defined by the family]; slack: "
    "max slack of a relaxed QP; u_norm: |u| [m/s]; solve_time_us: QP time [us].",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "tick": {"type": "integer"},
        "robot": {"type": "string"},
        "status": {"type": "string"},
        "slack": {"type": "number"},
        "u_norm": {"type": "number"},
        "solve_time_us": {"type": "number"},
        "holding": {"type": "boolean"},
    },
    "patternProperties": {"^[A-Za-z0-9_]+_min$": {"type": "number"}},
    "required": ["t", "tick", "robot", "status", "slack", "u_norm", "solve_time_us"],
    "additionalProperties": False,
}

EDGES_PLOT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": EDGES_SCHEMA_NAME,
    "description": "Formation edge lengths from ground truth. t: simulated time [s]; per edge "
    "the look-ahead-point distance [m], the desired distance [m] and error = distance - "
    "desired [m]; max_abs_error over all edges [m].",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "max_abs_error": {"type": "number"},
        "edges": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "name": {"type": "string"},
                    "group": {"type": "string"},
                    "a": {"type": "string"},
                    "b": {"type": "string"},
                    "distance": {"type": "number"},
                    "desired": {"type": "number"},
                    "error": {"type": "number"},
                },
                "required": ["name", "group", "a", "b", "distance", "desired", "error"],
                "additionalProperties": False,
            },
        },
    },
    "required": ["t", "max_abs_error", "edges"],
    "additionalProperties": False,
}


@cache
def scene_schema_bytes() -> bytes:
    """The vendored foxglove.SceneUpdate JSON schema, byte for byte."""
    return (SCHEMA_DIR / "SceneUpdate.json").read_bytes()


@cache
def h_schema_bytes() -> bytes:
    return json.dumps(H_PLOT_SCHEMA).encode()


@cache
def edges_schema_bytes() -> bytes:
    return json.dumps(EDGES_PLOT_SCHEMA).encode()


@cache
def _field_name(family: str) -> str:
    """An h family name as a plot field chunk: [A-Za-z0-9_] only."""
    return "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in family)


def h_topic(robot: str) -> str:
    return f"/plot/{robot}/h"


# ------------------------------------------------------------------------- primitives


def _time(ns: int) -> dict[str, int]:
    ns = max(0, int(ns))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict[str, Any]:
    """Position [m] and a rotation of `yaw` [rad] about +z, as a quaternion."""
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
    }


def _cylinder(
    x: float, y: float, sx: float, sy: float, h: float, yaw: float, rgba: dict[str, float]
) -> dict[str, Any]:
    """Cylinder standing on z = 0, footprint sx x sy [m] (an ellipse when sx != sy)."""
    return {
        "pose": _pose(x, y, h / 2, yaw),
        "size": {"x": sx, "y": sy, "z": h},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": rgba,
    }


def _sphere(x: float, y: float, d: float, rgba: dict[str, float]) -> dict[str, Any]:
    return {"pose": _pose(x, y, d / 2), "size": {"x": d, "y": d, "z": d}, "color": rgba}


def _line(
    kind: int,
    pts: list[tuple[float, float]],
    rgba: dict[str, float],
    colors: list[dict[str, float]] | None = None,
) -> dict[str, Any]:
    """A LinePrimitive (kind 0 strip, 1 loop, 2 list) through planar points [m] at z ~ 0."""
    return {
        "type": kind,
        "pose": _pose(0.0, 0.0),
        "thickness": _LINE,
        "scale_invariant": False,
        "points": [{"x": p[0], "y": p[1], "z": 0.002} for p in pts],
        "color": rgba,
        "colors": colors or [],
        "indices": [],
    }


def _text(x: float, y: float, text: str, rgba: dict[str, float]) -> dict[str, Any]:
    return {
        "pose": _pose(x, y, 0.12),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": rgba,
        "text": text,
    }


def _entity(eid: str, stamp_ns: int, sim_t: float, **prims: list[dict[str, Any]]) -> dict[str, Any]:
    ent: dict[str, Any] = {
        "timestamp": _time(stamp_ns),
        "frame_id": FRAME,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": "sim_t", "value": f"{sim_t:.3f}"}],
    }
    for kind in _PRIMITIVE_KINDS:
        ent[kind] = prims.get(kind, [])
    return ent


def ellipse_outline(
    cx: float, cy: float, a: float, b: float, theta: float, n: int = _ELLIPSE_SEGMENTS
) -> list[tuple[float, float]]:
    """n points [m] on the ellipse with centre (cx, cy), semi-axes a, b, major-axis angle
    theta [rad]."""
    c, s = math.cos(theta), math.sin(theta)
    out = []
    for k in range(n):
        t = 2 * math.pi * k / n
        u, v = a * math.cos(t), b * math.sin(t)
        out.append((cx + c * u - s * v, cy + s * u + c * v))
    return out


# ------------------------------------------------------------------------------ builder


class SceneBuilder:
    """Turns Truth/Telemetry into Foxglove JSON messages for one scenario. Holds only values
    derived from the scenario at construction (never mutated afterwards); every method
    returns a new dict and leaves its arguments alone."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._lookahead = scenario.robot.lookahead_m
        self._radius = scenario.robot.radius_m
        self._group_of: dict[str, int] = {}
        for gi, g in enumerate(scenario.groups):
            for r in g.robots:
                self._group_of[r.id] = gi
        self._static = self._static_entities()

    def _rgb(self, gi: int) -> tuple[float, float, float]:
        return _PALETTE[gi % len(_PALETTE)]

    def _static_entities(self) -> list[tuple[str, dict[str, list[dict[str, Any]]]]]:
        """(id, primitives) of what does not move: obstacles, goals, field outline."""
        scn = self.scenario
        out: list[tuple[str, dict[str, list[dict[str, Any]]]]] = []
        grey = _color(_GREY, 0.8)
        for k, ob in enumerate(scn.obstacles):
            if ob.shape == "circle":
                d = 2 * (ob.radius or 0.0)
                cyl = _cylinder(ob.centre[0], ob.centre[1], d, d, _OBSTACLE_HEIGHT, 0.0, grey)
            else:
                cyl = _cylinder(
                    ob.centre[0],
                    ob.centre[1],
                    2 * (ob.a or 0.0),
                    2 * (ob.b or 0.0),
                    _OBSTACLE_HEIGHT,
                    ob.theta,
                    grey,
                )
            out.append((f"obstacle/{k}", {"cylinders": [cyl]}))
        for gi, g in enumerate(scn.groups):
            col = _color(self._rgb(gi), 0.5)
            goals = [
                _sphere(r.goal[0], r.goal[1], _GOAL_DIAMETER, col)
                for r in g.robots
                if r.goal is not None
            ]
            if goals:
                out.append((f"goal/{g.id}", {"spheres": goals}))
        (x0, x1), (y0, y1) = scn.field.x, scn.field.y
        outline = _line(1, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)], _color(_GREY, 1.0))
        out.append(("field", {"lines": [outline]}))
        return out

    def lookahead_points(self, truth: Truth) -> dict[str, tuple[float, float]]:
        """Look-ahead point (x, y) [m], world frame, of every robot in `truth` (eq. 13,
        fleet.geometry.lookahead_point); (nan, nan) for a pose that is not finite, so that one
        bad sample is drawn nowhere instead of ending the recording."""
        ell = self._lookahead
        out: dict[str, tuple[float, float]] = {}
        for rid, pose in zip(truth.robots, truth.poses, strict=False):
            try:
                x, y = lookahead_point(pose, ell).tolist()
            except ValueError:
                x = y = math.nan
            out[rid] = (x, y)
        return out

    def group_ellipse(
        self, gi: int, points: dict[str, tuple[float, float]]
    ) -> tuple[float, float, float, float, float] | None:
        """(cx, cy, a, b, theta) of group gi from true look-ahead points [m, rad]: centre =
        centroid; theta = angle(p_leader - c) - leader.theta_form (principal axis when the
        leader or its theta_form is unknown); a, b from the scenario. None without a, b or
        without any of the group's robots in `points`."""
        g = self.scenario.groups[gi]
        pts = [points[r.id] for r in g.robots if r.id in points]
        a, b = g.ellipse.a, g.ellipse.b
        if not pts or a is None or b is None:
            return None
        cx = sum(p[0] for p in pts) / len(pts)
        cy = sum(p[1] for p in pts) / len(pts)
        leader = next((r for r in g.robots if r.id == g.leader), None)
        if leader is not None and leader.theta_form is not None and leader.id in points:
            lx, ly = points[leader.id]
            if math.hypot(lx - cx, ly - cy) > 1e-9:
                theta = ellipse_angle((lx, ly), (cx, cy), leader.theta_form)
                return cx, cy, a, b, theta
        return cx, cy, a, b, principal_angle(np.array(pts))

    def scene_update(self, truth: Truth, stamp_ns: int) -> dict[str, Any]:
        """A complete foxglove.SceneUpdate for one truth sample (every entity replaced)."""
        t = truth.stamp
        pts = self.lookahead_points(truth)
        ents: list[dict[str, Any]] = [
            _entity(eid, stamp_ns, t, **prims) for eid, prims in self._static
        ]
        braked = set(truth.braked)
        for rid, pose in zip(truth.robots, truth.poses, strict=False):
            gi = self._group_of.get(rid, 0)
            rgb = self._rgb(gi)
            x, y, phi = pose
            d = 2 * self._radius
            body = _cylinder(x, y, d, d, _BODY_HEIGHT, phi, _color(rgb, 0.6))
            arrow = {
                "pose": _pose(x, y, _BODY_HEIGHT + 0.01, phi),
                "shaft_length": self._radius,
                "shaft_diameter": 0.015,
                "head_length": 0.05,
                "head_diameter": 0.04,
                "color": _color(_BAD if rid in braked else rgb, 1.0),
            }
            px, py = pts[rid]
            ents.append(
                _entity(
                    f"robot/{rid}",
                    stamp_ns,
                    t,
                    cylinders=[body],
                    arrows=[arrow],
                    spheres=[_sphere(px, py, _POINT_DIAMETER, _color(rgb, 1.0))],
                    texts=[_text(x, y, rid, _color((1.0, 1.0, 1.0), 1.0))],
                )
            )
        for gi, g in enumerate(self.scenario.groups):
            rgb = self._rgb(gi)
            ell = self.group_ellipse(gi, pts)
            if ell is not None:
                cx, cy, a, b, th = ell
                ents.append(
                    _entity(
                        f"ellipse/{g.id}",
                        stamp_ns,
                        t,
                        cylinders=[_cylinder(cx, cy, 2 * a, 2 * b, _FLAT, th, _color(rgb, 0.15))],
                        lines=[_line(1, ellipse_outline(cx, cy, a, b, th), _color(rgb, 0.9))],
                    )
                )
            seg: list[tuple[float, float]] = []
            cols: list[dict[str, float]] = []
            dists = g.distances or []
            for k, (ra, rb) in enumerate(g.edge_list()):
                if ra not in pts or rb not in pts:
                    continue
                pa, pb = pts[ra], pts[rb]
                err = math.dist(pa, pb) - dists[k] if k < len(dists) else 0.0
                c = _color(_OK if abs(err) <= g.epsilon else _BAD, 1.0)
                seg += [pa, pb]
                cols += [c, c]
            if seg:
                ents.append(
                    _entity(
                        f"edges/{g.id}",
                        stamp_ns,
                        t,
                        lines=[_line(2, seg, _color(_OK, 1.0), cols)],
                    )
                )
        return {"deletions": [], "entities": ents}

    def edge_plot(self, truth: Truth) -> dict[str, Any]:
        """fleet.plot.EdgeDistances for one truth sample."""
        pts = self.lookahead_points(truth)
        edges = []
        worst = 0.0
        for g in self.scenario.groups:
            dists = g.distances or []
            for k, (ra, rb) in enumerate(g.edge_list()):
                if ra not in pts or rb not in pts or k >= len(dists):
                    continue
                dist = math.dist(pts[ra], pts[rb])
                err = dist - dists[k]
                worst = max(worst, abs(err))
                edges.append(
                    {
                        "name": f"{ra}-{rb}",
                        "group": g.id,
                        "a": ra,
                        "b": rb,
                        "distance": dist,
                        "desired": float(dists[k]),
                        "error": err,
                    }
                )
        return {"t": truth.stamp, "max_abs_error": worst, "edges": edges}


def h_plot(tel: Telemetry) -> dict[str, Any]:
    """fleet.plot.SafetyValues for one Telemetry message (non-finite values left out: JSON
    has no NaN/inf)."""
    out: dict[str, Any] = {
        "t": tel.stamp,
        "tick": tel.tick,
        "robot": tel.robot,
        "status": tel.status,
        "slack": tel.slack if math.isfinite(tel.slack) else 0.0,
        "u_norm": math.hypot(tel.u[0], tel.u[1]),
        "solve_time_us": tel.solve_time_us if math.isfinite(tel.solve_time_us) else 0.0,
        "holding": tel.holding,
    }
    for fam, vals in tel.h.items():
        finite = [v for v in vals if math.isfinite(v)]
        safe = _field_name(fam)
        if finite and safe:
            out[f"{safe}_min"] = min(finite)
    if not math.isfinite(out["u_norm"]):
        out["u_norm"] = 0.0
    return out
