"""Group-level liveness (issue 11, part 3): one circulation velocity per group, added to
every member's nominal input, so that a formation goes round what blocks it as one body.

Pure mathematics, plain floats in and out. World frame, metres, seconds.

Why a shared term: a per-robot nudge turns one robot while its formation rows hold it to
its neighbours (the group stays where it is); a velocity common to every member is a rigid
translation, which no formation row opposes. The CBF filter still runs after it, so it
changes only the nominal input and never the certificate.

The rule (a clockwise vortex around what is in the way, after the "right-hand rule"
perturbations of Wang, Ames and Egerstedt 2017 and the circulation fields discussed by
Grover et al. 2020 for deadlocks of CBF-QPs): for every obstacle and other group's ellipse
let n be the outward unit normal at the group centroid c, s the clearance [m] of the group
(c's distance to the object less how far the group reaches towards it: `GroupShape.reach`,
the support function of the rotated start shape, plus the body) and e the unit direction
from c to the group's goal.
The object blocks with weight g = max(0, -n . e) (it lies ahead) * clip(1 - s / range, 0, 1)
(it is near). The circulation is

    w = gain * speed_limit * fade * sum_o g_o * t_o,   t_o = (n_y, -n_x)

(clockwise about the object), saturated to gain * speed_limit, with fade = min(1, |G - c| /
radius) so it vanishes at the goal. Clockwise for every object and every group: two groups
meeting head-on both pass to their own left, three or four crossing groups circle as in a
roundabout, without negotiation; a wall is followed to one of its ends.

Every member evaluates the same rule on the same data (scenario obstacles, the other groups'
ellipses from its leader, and its consensus estimate of the centroid), so the members' w
agree to the consensus error, and w is continuous in that data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

ArrayLike = Any  # a (2,) sequence or numpy array of floats [m]

# project_out counts a post (a gated object) within this share of the range of contact
CONTACT_SHARE = 0.2

__all__ = ["Blocker", "CirculationRule", "GroupShape", "circle_blocker", "circulation",
           "ellipse_blocker", "project_out", "side_spin", "strip_gate"]


class Blocker(NamedTuple):
    """One object as the group centroid sees it: clearance s [m] (< 0: the grown object
    contains c), outward unit normal (nx, ny) at c; gate in [0, 1]: how much it blocks the
    group's straight path (`strip_gate`), or < 0 for the normal's own test (ahead when
    -n . e > 0; the other groups, which move)."""

    clearance: float
    nx: float
    ny: float
    gate: float = -1.0
    spin: float = 1.0  # +1 clockwise about the object, -1 counter-clockwise (`side_spin`)


def side_spin(c: ArrayLike, e: tuple[float, float], o: tuple[float, float],
              bias: float = 0.02, soft: float = 0.05) -> float:
    """Which way [-1, 1] to go round a post: +1 (clockwise, the post kept on the right)
    when its centre o (2,) [m] lies to the right of the group's way (c (2,) [m], unit
    direction e), -1 when it lies to the left, ramping over `soft` [m]; a post on the
    line gets clockwise (`bias` [m]). A fixed clockwise vortex about a post the group
    passes on its left pushes it backwards (paper_s1's gap under message loss, measured)."""
    left = -(o[0] - float(c[0])) * e[1] + (o[1] - float(c[1])) * e[0]  # > 0: o on the left
    return min(1.0, max(-1.0, (bias - left) / soft))


def strip_gate(c: ArrayLike, e: tuple[float, float], dist: float, o: tuple[float, float],
               extent: float, reach: float, soft: float = 0.1) -> float:
    """How much [0, 1] a static object blocks the strip the group sweeps on its straight way
    to the goal: c (2,) [m] the centroid, e the unit direction to the goal, dist [m] the
    distance to it; o (2,) [m] the object's centre, extent [m] its half-width across e (its
    support function in the direction perpendicular to e), reach [m] the group's half-width
    towards it. The strip and the object overlap by extent + reach - |offset across e|; the
    gate ramps from 0 to 1 over `soft` [m] of overlap, and is 0 for an object behind the
    centroid or beyond the goal. Why not the normal's test: two posts of a gate the group
    fits through are both 'ahead', and their clockwise vortices add up to a detour round
    the outside (ladder8_field, measured)."""
    dx, dy = o[0] - float(c[0]), o[1] - float(c[1])
    along = dx * e[0] + dy * e[1]
    if along < -extent or along > dist + extent:
        return 0.0
    across = abs(-dx * e[1] + dy * e[0])
    return min(1.0, max(0.0, (extent + reach - across) / soft))


class CirculationRule(NamedTuple):
    """gain: |w| <= gain * speed_limit; speed_limit [m/s] (> 0); range_m: clearance [m]
    (> 0) below which an object starts to count; radius_m: the group's radius [m] (> 0):
    the circulation fades out within it of the goal."""

    gain: float
    speed_limit: float
    range_m: float
    radius_m: float

    @classmethod
    def checked(cls, gain: float, speed_limit: float, range_m: float,
                radius_m: float) -> CirculationRule:
        """The rule, ValueError naming a non-finite or non-positive argument."""
        vals = {"gain": gain, "speed_limit": speed_limit, "range_m": range_m,
                "radius_m": radius_m}
        for name, v in vals.items():
            f = float(v)
            if not 0.0 < f < math.inf:
                raise ValueError(f"circulation {name} must be a finite number > 0, got {v!r}")
        return cls(float(gain), float(speed_limit), float(range_m), float(radius_m))


class GroupShape(NamedTuple):
    """The group as the circulation sees it: offsets (n_k, 2) [m] of the start shape's
    points from its centroid (start orientation), this robot's index in it, and the body
    radius [m] every point is grown by."""

    offsets: tuple[tuple[float, float], ...]
    me: int
    body_m: float

    def orientation(self, point: ArrayLike, centroid: ArrayLike) -> float:
        """The formation's rotation from its start shape [rad], as this robot sees it: the
        angle of (point - centroid) minus that of its start offset (0 when the robot sits
        within 5 cm of the centroid, where the angle says nothing)."""
        ox, oy = self.offsets[self.me]
        dx, dy = float(point[0]) - float(centroid[0]), float(point[1]) - float(centroid[1])
        if math.hypot(ox, oy) < 0.05 or math.hypot(dx, dy) < 0.05:
            return 0.0
        return math.atan2(dy, dx) - math.atan2(oy, ox)

    def max_reach(self) -> float:
        """The largest `reach` in any direction and rotation [m]: the farthest offset plus
        the body."""
        return max((math.hypot(ox, oy) for ox, oy in self.offsets), default=0.0) + self.body_m

    def reach(self, theta: float, nx: float, ny: float) -> float:
        """How far [m] the group rotated by theta [rad] reaches from its centroid towards
        -n (n: unit normal pointing from the object to the centroid): its support function
        in that direction plus the body radius."""
        co, si = math.cos(theta), math.sin(theta)
        best = 0.0
        for ox, oy in self.offsets:
            r = -((co * ox - si * oy) * nx + (si * ox + co * oy) * ny)
            if r > best:
                best = r
        return best + self.body_m


def circle_blocker(cx: float, cy: float, ox: float, oy: float, radius: float,
                   grow: float) -> Blocker:
    """A circle (centre (ox, oy), radius [m]) grown by `grow` [m], seen from c = (cx, cy)."""
    dx, dy = cx - ox, cy - oy
    r = math.hypot(dx, dy)
    if r < 1e-9:  # c at the centre: any normal; +x keeps the rule deterministic
        return Blocker(-(radius + grow), 1.0, 0.0)
    return Blocker(r - radius - grow, dx / r, dy / r)


def ellipse_blocker(cx: float, cy: float, ex: float, ey: float, a: float, b: float,
                    theta: float, grow: float) -> Blocker:
    """An ellipse (centre (ex, ey), semi-axes a, b [m], major axis at theta [rad]) grown
    by `grow` [m] on both axes, seen from c: clearance along the ray from the centre
    through c, |c - centre| (1 - 1/sqrt(q)) with q = (x'/A)^2 + (y'/B)^2, normal = the
    gradient of q (the ellipse's own normal, not the ray)."""
    A, B = a + grow, b + grow
    co, si = math.cos(theta), math.sin(theta)
    dx, dy = cx - ex, cy - ey
    x1 = co * dx + si * dy
    y1 = -si * dx + co * dy
    q = (x1 / A) ** 2 + (y1 / B) ** 2
    r = math.hypot(dx, dy)
    if q < 1e-18:
        return Blocker(-min(A, B), 1.0, 0.0)
    g1, g2 = x1 / (A * A), y1 / (B * B)
    gx, gy = co * g1 - si * g2, si * g1 + co * g2
    gn = math.hypot(gx, gy)
    return Blocker(r * (1.0 - 1.0 / math.sqrt(q)), gx / gn, gy / gn)


def circulation(rule: CirculationRule, centroid: ArrayLike, goal: ArrayLike,
                blockers: Sequence[Blocker]) -> tuple[float, float]:
    """The group's circulation velocity w (wx, wy) [m/s] at centroid c (2,) [m] for goal
    centroid G (2,) [m] and the objects `blockers` (see the module docstring)."""
    cx, cy = float(centroid[0]), float(centroid[1])  # (2,) [m]
    ex, ey = float(goal[0]) - cx, float(goal[1]) - cy
    dist = math.hypot(ex, ey)
    if dist < 1e-9:
        return 0.0, 0.0
    ex, ey = ex / dist, ey / dist
    wx = wy = 0.0
    for s, nx, ny, gate, spin in blockers:
        ahead = -(nx * ex + ny * ey) if gate < 0.0 else gate
        near = 1.0 - s / rule.range_m
        if ahead <= 0.0 or near <= 0.0:
            continue
        g = spin * ahead * min(near, 1.0)
        wx += g * ny
        wy -= g * nx
    cap = rule.gain * rule.speed_limit
    scale = cap * min(1.0, dist / rule.radius_m)
    wx, wy = wx * scale, wy * scale
    n = math.hypot(wx, wy)
    if n > cap:
        wx, wy = wx * cap / n, wy * cap / n
    return wx, wy


def project_out(rule: CirculationRule, u: tuple[float, float],
                blockers: Sequence[Blocker]) -> tuple[float, float]:
    """u (2,) [m/s] without (a share of) its component into each object in the group's
    way: the share is gate * clip(1 - s / range, 0, 1), all of it once the group's reach
    meets an object that lies across its straight way (gate 1, `strip_gate`). Only what
    blocks: a group that fits between two posts must not lose its components into both,
    which stopped paper_s1 in front of its gap (measured). An object without a strip gate
    (gate < 0: a wall, see agents/group_nominal.py) counts whenever it is near: a group
    whose centroid has passed a wall's end must not be pulled round it while its rear
    members are still behind it (ellipse_wall, measured).

    Every member projects its own nominal input along the same group normals, so a group
    whose disc touches an obstacle slides along it as one body instead of pulling its
    free members round the obstacle's end while the blocked ones stay behind (the
    formation then straddles the obstacle and cannot leave)."""
    ux, uy = float(u[0]), float(u[1])
    for s, nx, ny, gate, _ in blockers:
        into = ux * nx + uy * ny
        # a post (gated) counts near contact only, a wall over the whole range
        share = min(1.0, 1.0 - s / (rule.range_m if gate < 0.0 else
                                    CONTACT_SHARE * rule.range_m))
        if gate >= 0.0:
            share *= gate
        if into < 0.0 and share > 0.0:
            ux -= share * into * nx
            uy -= share * into * ny
    return ux, uy
