"""Pure control helpers of one robot (paper eqs. (13), (14), section III-C).

numpy in, numbers/arrays out. No I/O, no module state; inputs are never mutated (every
function copies what it keeps). Frames: everything is in the world frame, x/y in metres,
angles in radians (counter-clockwise from +x), velocities in m/s and rad/s, time in seconds.

Controlled point: the paper's p_i is the look-ahead point l metres ahead of the wheel centre
(near-identity diffeomorphism, eq. (13)); formation distances, ellipses and goals refer to it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.geometry import as_positive as _positive
from fleet.geometry import as_vector as _vec

FloatArray = NDArray[np.float64]

__all__ = [
    "BandSlowdown",
    "DeadlockRule",
    "deadlock_nudge",
    "nominal_input",
    "point_velocity_from_unicycle",
    "unicycle_from_point_velocity",
    "update_still_timer",
]



# --- kinematics -------------------------------------------------------------------------



def nominal_input(point: ArrayLike, goal: ArrayLike, kp: float, speed_limit: float) -> FloatArray:
    """Nominal go-to-goal input, eq. (14): u_hat = kp (G - p), saturated to the disc
    ||u_hat||_2 <= speed_limit by scaling (direction kept).

    point, goal: (2,) [x m, y m] world frame. kp: gain [1/s] (> 0). speed_limit: [m/s] (> 0).
    Returns (2,) [m/s] world frame.
    """
    p = _vec(point, 2, "point")
    g = _vec(goal, 2, "goal")
    k = _positive(kp, "kp")
    vmax = _positive(speed_limit, "speed_limit")
    u = k * (g - p)
    n = math.hypot(u[0], u[1])
    if n > vmax:
        u *= vmax / n
    return u


def unicycle_from_point_velocity(u: ArrayLike, phi: float, l: float) -> tuple[float, float]:  # noqa: E741
    """Map a look-ahead-point velocity to unicycle commands, eq. (13).

    u: (2,) [m/s] world frame. phi: heading [rad]. l: look-ahead distance [m] (> 0).
    Returns (v m/s, omega rad/s): v = cos(phi) u_x + sin(phi) u_y,
    omega = (-sin(phi) u_x + cos(phi) u_y) / l.
    """
    uu = _vec(u, 2, "u")
    ll = _positive(l, "l")
    c, s = math.cos(phi), math.sin(phi)
    return (c * uu[0] + s * uu[1], (-s * uu[0] + c * uu[1]) / ll)


def point_velocity_from_unicycle(v: float, omega: float, phi: float, l: float) -> FloatArray:  # noqa: E741
    """Inverse of eq. (13): velocity of the look-ahead point of a unicycle.

    v [m/s], omega [rad/s], phi [rad], l [m] (> 0).
    Returns (2,) [m/s] world frame: [v cos phi - l omega sin phi, v sin phi + l omega cos phi].
    """
    ll = _positive(l, "l")
    c, s = math.cos(phi), math.sin(phi)
    return np.array([v * c - ll * omega * s, v * s + ll * omega * c])


# --- deadlock resolution ------------------------------------------------------------------


def update_still_timer(still_s: float, speed: float, dt: float, speed_threshold: float) -> float:
    """Time [s] the robot has been nearly still: still_s + dt if speed [m/s] is below
    speed_threshold [m/s], else 0. The caller keeps the returned value for the next tick."""
    return float(still_s) + float(dt) if float(speed) < float(speed_threshold) else 0.0


def _finite(x: float, name: str, minimum: float = -math.inf) -> float:
    v = float(x)
    if not (minimum <= v < math.inf):
        bound = "" if minimum == -math.inf else f" >= {minimum:g}"
        raise ValueError(f"{name} must be a finite number{bound}, got {x!r}")
    return v


@dataclass(frozen=True, slots=True)
class DeadlockRule:
    """Deadlock resolution (docs/CBF_API.md), validated once.

    CBF-QPs can stall where the nominal input is exactly opposed by constraints (e.g. two
    groups crossing symmetrically). If the robot has been nearly still (speed <
    speed_threshold [m/s]) for longer than time_threshold [s] while its goal is farther
    than goal_tolerance [m], `nudge` adds gain * speed_limit [m/s] perpendicular to the goal
    direction, always to the right (every robot turning the same way breaks the symmetry
    without negotiation), then re-saturates to ||u|| <= speed_limit [m/s].

    Raises ValueError naming the field and the value: thresholds and tolerance finite and
    >= 0, speed_limit finite and > 0, gain finite.
    """

    speed_threshold: float
    time_threshold: float
    goal_tolerance: float
    speed_limit: float
    gain: float = 0.5

    def __post_init__(self) -> None:
        checked = {
            "speed_threshold": _finite(self.speed_threshold, "speed_threshold", 0.0),
            "time_threshold": _finite(self.time_threshold, "time_threshold", 0.0),
            "goal_tolerance": _finite(self.goal_tolerance, "goal_tolerance", 0.0),
            "speed_limit": _positive(self.speed_limit, "speed_limit"),
            "gain": _finite(self.gain, "gain"),
        }
        for name, v in checked.items():
            object.__setattr__(self, name, v)  # frozen: store the checked floats

    def nudge(
        self, u_nominal: ArrayLike, point: ArrayLike, goal: ArrayLike, *, speed: float,
        still_s: float,
    ) -> FloatArray:
        """u_nominal plus the nudge when stuck, else a copy of u_nominal.

        u_nominal: (2,) [m/s]; point, goal: (2,) [m] world frame; speed: current speed
        [m/s]; still_s: time [s] nearly still (kept by the caller, `update_still_timer`).
        Returns (2,) [m/s]. The safety filter still runs after this, so the nudge can never
        break a constraint."""
        u = _vec(u_nominal, 2, "u_nominal")
        p = _vec(point, 2, "point")
        g = _vec(goal, 2, "goal")
        vmax = self.speed_limit
        d = g - p
        dist = math.hypot(d[0], d[1])
        if not (
            float(speed) < self.speed_threshold
            and float(still_s) > self.time_threshold
            and dist > self.goal_tolerance
        ):
            return u
        right = np.array([d[1], -d[0]]) / dist  # goal direction rotated by -90 degrees
        u = u + self.gain * vmax * right
        n = math.hypot(u[0], u[1])
        if n > vmax:
            u *= vmax / n
        return u


def deadlock_nudge(
    u_nominal: ArrayLike,
    point: ArrayLike,
    goal: ArrayLike,
    *,
    speed: float,
    still_s: float,
    speed_threshold: float,
    time_threshold: float,
    goal_tolerance: float,
    speed_limit: float,
    gain: float = 0.5,
) -> FloatArray:
    """`DeadlockRule(speed_threshold, time_threshold, goal_tolerance, speed_limit,
    gain).nudge(u_nominal, point, goal, speed=speed, still_s=still_s)`: the keyword form
    kept for callers that have not moved to a `DeadlockRule` built once.

    u_nominal: (2,) [m/s]; point, goal: (2,) [m] world frame. Returns (2,) [m/s]."""
    rule = DeadlockRule(speed_threshold, time_threshold, goal_tolerance, speed_limit, gain)
    return rule.nudge(u_nominal, point, goal, speed=speed, still_s=still_s)


# --- the band's slow-down rule (issue 20) -------------------------------------------------


@dataclass(frozen=True, slots=True)
class BandSlowdown:
    """The nominal input's scale from the band's worst edge (docs/DESIGN.md, "Band on
    ground truth"), validated once.

    epsilon: the band half-width the rows keep [m] (the tightened one, > 0); free: the share
    of it an edge may use at full nominal speed; floor: the scale at the band's edge. With
    w = max_j | ||p - p_j|| - a_j | / epsilon over the robot's edges: scale 1 for w <= free,
    falling linearly to floor at w = 1, and 0 (hold: only what the rows ask for) for w > 1,
    i.e. while the band is broken on the estimate, until the rows have brought it back.
    Every member of an edge sees it, so both ends slow; the filter runs after the scale, so
    it only takes away nominal speed, never a row.

    Raises ValueError naming the field: epsilon finite > 0, 0 <= free < 1, 0 < floor <= 1."""

    epsilon: float
    free: float = 0.9
    floor: float = 0.25

    def __post_init__(self) -> None:
        _positive(self.epsilon, "epsilon")
        if not 0.0 <= float(self.free) < 1.0:
            raise ValueError(f"free must be in [0, 1), got {self.free!r}")
        if not 0.0 < float(self.floor) <= 1.0:
            raise ValueError(f"floor must be in (0, 1], got {self.floor!r}")

    def used(self, point: FloatArray, neighbours: Sequence[tuple[FloatArray, float]]) -> float:
        """w: the largest share of the band any edge uses (0 with no neighbour).
        point: (2,) [m]; neighbours: (point (2,) [m], desired distance [m]) per edge."""
        px, py = float(point[0]), float(point[1])
        worst = 0.0
        for q, a in neighbours:
            dev = abs(math.hypot(px - float(q[0]), py - float(q[1])) - float(a))
            worst = max(worst, dev)
        return worst / self.epsilon

    def scale(self, used: float) -> float:
        """The nominal input's factor in [0, 1] for a band share `used` (see the class)."""
        if used <= self.free:
            return 1.0
        if used > 1.0:
            return 0.0
        return 1.0 - (1.0 - self.floor) * (used - self.free) / (1.0 - self.free)

    def apply(self, u_nominal: ArrayLike, point: FloatArray,
              neighbours: Sequence[tuple[FloatArray, float]]) -> FloatArray:
        """u_nominal (2,) [m/s] scaled for the band at `point` (a new array)."""
        u = _vec(u_nominal, 2, "u_nominal")
        return u * self.scale(self.used(point, neighbours))
