"""Pure control helpers of one robot (paper eqs. (13), (14), section III-C).

numpy in, numbers/arrays out. No I/O, no module state; inputs are never mutated (every
function copies what it keeps). Frames: everything is in the world frame, x/y in metres,
angles in radians (counter-clockwise from +x), velocities in m/s and rad/s, time in seconds.

Controlled point: the paper's p_i is the look-ahead point l metres ahead of the wheel centre
(near-identity diffeomorphism, eq. (13)); formation distances, ellipses and goals refer to it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "EllipseRateEstimator",
    "apply_reference_increment",
    "consensus_step",
    "deadlock_nudge",
    "ellipse_state",
    "lookahead_point",
    "metropolis_weights",
    "nominal_input",
    "point_velocity_from_unicycle",
    "saturate_unicycle",
    "unicycle_from_point_velocity",
    "unwrap_angle",
    "update_still_timer",
    "wrap_angle",
]


def _vec(x: ArrayLike, n: int, name: str) -> FloatArray:
    """Copy `x` to a finite float (n,) array or raise ValueError naming the argument."""
    a = np.array(x, dtype=np.float64)  # np.array copies: callers' arrays are never aliased
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    # math.isfinite over n <= 3 floats: several times cheaper than np.all(np.isfinite(a)),
    # and this runs several times per robot per control tick
    if not all(map(math.isfinite, a.tolist())):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _positive(x: float, name: str) -> float:
    v = float(x)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite number > 0, got {x!r}")
    return v


def wrap_angle(angle: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]."""
    a = math.remainder(float(angle), 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if a == -math.pi else a


def unwrap_angle(prev: float, new: float) -> float:
    """Return `new` + 2 pi k [rad] closest to `prev` [rad], so a sequence of angles stays
    continuous (e.g. the leader's ellipse angle theta, whose rate is then estimated)."""
    return float(prev) + math.remainder(float(new) - float(prev), 2.0 * math.pi)


# --- kinematics -------------------------------------------------------------------------


def lookahead_point(pose: ArrayLike, l: float) -> FloatArray:  # noqa: E741 (paper's symbol)
    """Look-ahead point of a unicycle.

    pose: (3,) [x m, y m, phi rad] wheel centre, world frame.
    l: look-ahead distance [m] (> 0).
    Returns (2,) [x m, y m] world frame: (x + l cos phi, y + l sin phi).
    """
    p = _vec(pose, 3, "pose")
    ll = _positive(l, "l")
    return np.array([p[0] + ll * math.cos(p[2]), p[1] + ll * math.sin(p[2])])


def lookahead_points(poses: ArrayLike, l: float) -> FloatArray:  # noqa: E741 (paper's symbol)
    """Vectorised `lookahead_point`: poses (..., 3) [x m, y m, phi rad] wheel centres ->
    (..., 2) [m] look-ahead points, world frame (e.g. (N, 3) or (T, N, 3)). No validation:
    it serves per-sample loops (plant, ground-truth monitor, figures)."""
    q = np.asarray(poses, dtype=np.float64)
    return q[..., :2] + l * np.stack([np.cos(q[..., 2]), np.sin(q[..., 2])], axis=-1)


def ellipse_angle(leader_point: ArrayLike, centroid: ArrayLike, theta_form_leader: float
                  ) -> float:
    """The paper's ellipse angle theta = atan2(y_L - y_c, x_L - x_c) - theta_form [rad], not
    wrapped (the ellipse, and h of eq. 7, are the same for theta + 2 pi).

    leader_point, centroid: (2,) [m] world frame; theta_form_leader [rad]."""
    return float(ellipse_angles(leader_point, centroid, theta_form_leader))


def ellipse_angles(leader_points: ArrayLike, centroids: ArrayLike, theta_form_leader: float
                   ) -> FloatArray:
    """Vectorised `ellipse_angle`: leader_points, centroids (..., 2) [m] -> (...) [rad]
    (e.g. one angle per instant of a (T, 2) series)."""
    p = np.asarray(leader_points, dtype=np.float64)
    c = np.asarray(centroids, dtype=np.float64)
    return np.asarray(
        np.arctan2(p[..., 1] - c[..., 1], p[..., 0] - c[..., 0]) - float(theta_form_leader)
    )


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


def saturate_unicycle(
    v: float, omega: float, v_max: float, omega_max: float
) -> tuple[float, float]:
    """Clip each command to its limit: |v| <= v_max [m/s], |omega| <= omega_max [rad/s].

    Clipping per component changes the direction of the point velocity; the QP box
    (u_box) is meant to keep it rare (see docs/CBF_API.md)."""
    vm = _positive(v_max, "v_max")
    om = _positive(omega_max, "omega_max")
    return (min(max(float(v), -vm), vm), min(max(float(omega), -om), om))


# --- group ellipse (section III-C) --------------------------------------------------------


def ellipse_state(
    leader_point: ArrayLike, centroid: ArrayLike, theta_form_leader: float, a: float, b: float
) -> tuple[FloatArray, float, float, float]:
    """Ellipse zeta = (centre, a, b, theta) of a group, computed by its leader (III-C).

    leader_point: (2,) [m] the leader's look-ahead point, world frame.
    centroid: (2,) [m] the (estimated) centroid of the group's points, world frame.
    theta_form_leader: the leader's angular coordinate w.r.t. the centroid and the ellipse's
        major axis [rad] (fixed by the formation's shape).
    a, b: semi-axes [m] (> 0), constant for the group.
    Returns (centre (2,) [m], a [m], b [m], theta [rad] wrapped to (-pi, pi]) with
    theta = atan2(y_L - y_c, x_L - x_c) - theta_form. Use `unwrap_angle` against the previous
    theta to keep it continuous over time.
    """
    p = _vec(leader_point, 2, "leader_point")
    c = _vec(centroid, 2, "centroid")
    aa = _positive(a, "a")
    bb = _positive(b, "b")
    if not math.isfinite(theta_form_leader):
        raise ValueError(f"theta_form_leader must be finite, got {theta_form_leader!r}")
    theta = ellipse_angle(p, c, theta_form_leader)
    return c, aa, bb, wrap_angle(theta)


class EllipseRateEstimator:
    """Estimate the velocity of another group's ellipse from its successive states.

    Holds the last `window` samples (t [s], centre (2,) [m], theta [rad] unwrapped here) and
    fits a straight line by least squares to each coordinate; the slopes are the centre
    velocity (2,) [m/s] and theta rate [rad/s]. With fewer than 2 samples the rates are zero
    (no motion information yet: the `moving` rule then degrades to the paper's static rule).
    """

    def __init__(self, window: int = 5) -> None:
        if int(window) != window or window < 2:
            raise ValueError(f"window must be an integer >= 2, got {window!r}")
        self._window = int(window)
        self._samples: deque[tuple[float, float, float, float]] = deque(maxlen=self._window)

    @property
    def window(self) -> int:
        return self._window

    def __len__(self) -> int:
        return len(self._samples)

    def reset(self) -> None:
        """Forget every sample (e.g. when the other group's ellipse stopped arriving)."""
        self._samples.clear()

    def update(self, t: float, centre: ArrayLike, theta: float) -> tuple[FloatArray, float]:
        """Add a sample and return (centre_velocity (2,) [m/s], theta_rate [rad/s]).

        t must be strictly later than the previous sample's time (ValueError otherwise).
        """
        c = _vec(centre, 2, "centre")
        tt = float(t)
        if not (math.isfinite(tt) and math.isfinite(theta)):
            raise ValueError(f"t and theta must be finite, got t={t!r}, theta={theta!r}")
        th = float(theta)
        if self._samples:
            last = self._samples[-1]
            if tt <= last[0]:
                raise ValueError(f"sample times must increase: got t={tt} after t={last[0]}")
            th = unwrap_angle(last[3], th)  # the ellipse angle must not jump by 2 pi
        self._samples.append((tt, float(c[0]), float(c[1]), th))
        return self.rates()

    def rates(self) -> tuple[FloatArray, float]:
        """Current estimate: (centre_velocity (2,) [m/s], theta_rate [rad/s])."""
        n = len(self._samples)
        if n < 2:
            return np.zeros(2), 0.0
        s = np.array(self._samples)  # (n, 4): t, cx, cy, theta
        t = s[:, 0] - s[:, 0].mean()  # centred times: slope = sum(t x) / sum(t^2)
        den = float(t @ t)
        slopes = (t @ (s[:, 1:] - s[:, 1:].mean(axis=0))) / den
        return np.array(slopes[:2]), float(slopes[2])


# --- dynamic average consensus (paper ref. [14]) -----------------------------------------


def metropolis_weights(degree_self: int, degrees_neighbours: Sequence[int]) -> FloatArray:
    """Metropolis-Hastings weights w_j = 1 / (1 + max(d_i, d_j)) for each neighbour j.

    degree_self: d_i, number of graph neighbours of this robot.
    degrees_neighbours: d_j of each neighbour (same order as the neighbours' values).
    Returns (k,) weights; with them the consensus matrix is symmetric and doubly stochastic
    (self weight 1 - sum w_j >= 0), so sums are preserved and a connected graph converges.
    """
    di = int(degree_self)
    dj = [int(d) for d in degrees_neighbours]
    if di != len(dj):
        raise ValueError(
            f"degree_self ({di}) must equal the number of neighbour degrees ({len(dj)})"
        )
    if any(d < 1 for d in dj):
        raise ValueError(f"every neighbour degree must be >= 1, got {dj}")
    return np.array([1.0 / (1.0 + max(di, d)) for d in dj], dtype=np.float64)


def consensus_step(
    x_self: ArrayLike, x_neighbours: Sequence[ArrayLike], weights: ArrayLike
) -> FloatArray:
    """One consensus round: x + sum_j w_j (x_j - x).

    x_self: (d,) this robot's estimate; x_neighbours: one (d,) estimate per neighbour (the
    values of the same round); weights: (k,) e.g. from `metropolis_weights`.
    Returns a new (d,) array.

    Dynamic average consensus (Zhu & Martinez 2010; Freeman et al. 2006, discrete form):
    every robot i starts with x_i(0) = r_i(0) and, at the start of each control tick k,
    applies the reference increment x_i += r_i(k) - r_i(k-1) (`apply_reference_increment`),
    then runs R rounds of `consensus_step` with its neighbours. Because the weights are
    symmetric, sum_i x_i = sum_i r_i(k) is preserved, so each x_i tracks the average of the
    references. References used by the runtime: r_i = p_i for the centroid; for
    dissemination r = n_k zeta_m at the leader and 0 elsewhere, whose average is zeta_m.
    """
    x = np.array(x_self, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"x_self must be a 1-D array, got shape {x.shape}")
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(x_neighbours),):
        raise ValueError(f"weights must have shape ({len(x_neighbours)},), got {w.shape}")
    acc = np.zeros_like(x)
    for wj, xj in zip(w, x_neighbours, strict=True):
        xa = np.asarray(xj, dtype=np.float64)
        if xa.shape != x.shape:
            raise ValueError(f"neighbour value shape {xa.shape} differs from x_self {x.shape}")
        acc += wj * (xa - x)
    return x + acc


def apply_reference_increment(x: ArrayLike, r_new: ArrayLike, r_old: ArrayLike) -> FloatArray:
    """Dynamic-consensus reference step at the start of a tick: x + (r(k) - r(k-1)).

    All arguments (d,); returns a new (d,) array."""
    xa = np.array(x, dtype=np.float64)
    rn = np.asarray(r_new, dtype=np.float64)
    ro = np.asarray(r_old, dtype=np.float64)
    if rn.shape != xa.shape or ro.shape != xa.shape:
        raise ValueError(f"shapes differ: x {xa.shape}, r_new {rn.shape}, r_old {ro.shape}")
    return xa + (rn - ro)


# --- deadlock resolution ------------------------------------------------------------------


def update_still_timer(still_s: float, speed: float, dt: float, speed_threshold: float) -> float:
    """Time [s] the robot has been nearly still: still_s + dt if speed [m/s] is below
    speed_threshold [m/s], else 0. The caller keeps the returned value for the next tick."""
    return float(still_s) + float(dt) if float(speed) < float(speed_threshold) else 0.0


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
    """Deadlock-resolution term added to the nominal input.

    CBF-QPs can stall where the nominal input is exactly opposed by constraints (e.g. two
    groups crossing symmetrically). If the robot has been nearly still (speed < speed_threshold
    [m/s]) for longer than time_threshold [s] (still_s, kept by the caller, see
    `update_still_timer`) while its goal is farther than goal_tolerance [m], add
    gain * speed_limit [m/s] perpendicular to the goal direction, always to the right (every
    robot turning the same way breaks the symmetry without negotiation), then re-saturate to
    ||u|| <= speed_limit. Otherwise u_nominal is returned unchanged (as a copy).

    u_nominal: (2,) [m/s]; point, goal: (2,) [m] world frame. Returns (2,) [m/s].
    The safety filter still runs after this, so the nudge can never break a constraint.
    """
    u = _vec(u_nominal, 2, "u_nominal")
    p = _vec(point, 2, "point")
    g = _vec(goal, 2, "goal")
    vmax = _positive(speed_limit, "speed_limit")
    d = g - p
    dist = math.hypot(d[0], d[1])
    if not (
        float(speed) < float(speed_threshold)
        and float(still_s) > float(time_threshold)
        and dist > float(goal_tolerance)
    ):
        return u
    right = np.array([d[1], -d[0]]) / dist  # goal direction rotated by -90 degrees
    u = u + float(gain) * vmax * right
    n = math.hypot(u[0], u[1])
    if n > vmax:
        u *= vmax / n
    return u
