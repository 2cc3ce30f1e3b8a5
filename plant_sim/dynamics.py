"""Unicycle kinematics of the plant (pure numpy, no I/O).

State of robot i: wheel-centre pose [x m, y m, phi rad] in the world frame (phi counter-
clockwise from +x). Input: [v m/s, omega rad/s]. Model: x' = v cos phi, y' = v sin phi,
phi' = omega. Every function returns new arrays and never mutates its inputs; arguments it
cannot use raise DynamicsInputError (a ValueError; the plant process maps it to its exit
code).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.geometry import wrap_angles

FloatArray = NDArray[np.float64]


class DynamicsInputError(ValueError):
    """An argument of the unicycle maths is unusable (shape, sign, finiteness); the message
    names it and the value."""


def _as_poses_commands(poses: ArrayLike, commands: ArrayLike) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(poses, dtype=float)
    u = np.asarray(commands, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DynamicsInputError(f"poses must have shape (N, 3) [x, y, phi], got {p.shape}")
    if u.shape != (p.shape[0], 2):
        raise DynamicsInputError(
            f"commands must have shape ({p.shape[0]}, 2) [v, omega], got {u.shape}"
        )
    return p, u


def step_unicycle(poses: ArrayLike, commands: ArrayLike, dt: float) -> FloatArray:
    """Exact integration over `dt` [s] with commands held constant (zero-order hold).

    poses (N, 3) [x m, y m, phi rad]; commands (N, 2) [v m/s, omega rad/s]; returns (N, 3),
    heading wrapped into (-pi, pi].

    The arc ends at chord length v dt sinc(omega dt / 2) along the mean heading
    phi + omega dt / 2: this single expression is exact for every omega and reduces to the
    straight line as omega -> 0 without a branch or a division by a small omega.
    """
    if dt < 0 or not math.isfinite(dt):
        raise DynamicsInputError(f"dt = {dt}: must be finite and >= 0 [s]")
    p, u = _as_poses_commands(poses, commands)
    v = u[:, 0]
    dphi = u[:, 1] * dt
    # numpy's sinc is sin(pi x) / (pi x): pass x = dphi / (2 pi) to get sin(dphi/2)/(dphi/2).
    chord = v * dt * np.sinc(dphi / (2.0 * math.pi))
    mid = p[:, 2] + 0.5 * dphi
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + chord * np.cos(mid)
    out[:, 1] = p[:, 1] + chord * np.sin(mid)
    out[:, 2] = wrap_angles(p[:, 2] + dphi)
    return out


class Unicycle:
    """The exact step of `step_unicycle` applied in place, for the plant's loop: the same
    floating-point operations in the same order (so the same poses, bit for bit: a lockstep
    run's report does not change), without the per-call checks and temporaries.

    What a step needs of the commands (chord, heading increment) is computed once per
    `set_commands`, not per step: in lockstep the commands are held for a whole control
    period (5 plant steps of paper_s1). The state is kept as rows x, y, phi (3, N) so that
    each is one contiguous array, sliced once here instead of at every step; `poses` is
    its (N, 3) [x m, y m, phi rad] view (heading in (-pi, pi]), updated in place by
    `step`: copy it to keep an old value."""

    def __init__(self, poses: ArrayLike, dt: float) -> None:
        if dt < 0 or not math.isfinite(dt):
            raise DynamicsInputError(f"dt = {dt}: must be finite and >= 0 [s]")
        p = np.asarray(poses, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise DynamicsInputError(f"poses must have shape (N, 3) [x, y, phi], got {p.shape}")
        self.dt = float(dt)
        self._rows: FloatArray = np.array(p.T, order="C")  # (3, N), never the caller's
        self.poses: FloatArray = self._rows.T
        self._x, self._y, self._phi = self._rows
        n = p.shape[0]
        # per command: heading increment, half of it [rad], chord length [m], each (N,)
        self._dphi = np.zeros(n)
        self._half = np.zeros(n)
        self._chord = np.zeros(n)
        # scratch (N,) of each step
        self._mid = np.empty(n)
        self._ang = np.empty(n)
        self._s = np.empty(n)
        self._c = np.empty(n)
        self._low = np.empty(n, dtype=bool)

    def set_commands(self, commands: ArrayLike) -> None:
        """Hold commands (N, 2) [v m/s, omega rad/s] from the next `step` on."""
        _, u = _as_poses_commands(self.poses, commands)
        dt = self.dt
        dphi = u[:, 1] * dt
        # exactly step_unicycle's expressions (same operands, same order)
        self._chord[:] = u[:, 0] * dt * np.sinc(dphi / (2.0 * math.pi))
        self._dphi[:] = dphi
        self._half[:] = 0.5 * dphi

    def step(self) -> None:
        """Advance every pose by dt under the held commands (in place)."""
        x, y, phi = self._x, self._y, self._phi
        mid, ang, s, c = self._mid, self._ang, self._s, self._c
        np.add(phi, self._half, out=mid)
        np.cos(mid, out=c)
        np.sin(mid, out=s)
        np.multiply(self._chord, c, out=c)
        np.multiply(self._chord, s, out=s)
        np.add(x, c, out=x)
        np.add(y, s, out=y)
        # wrap_angles(phi + dphi): atan2(sin, cos), then -pi -> pi
        np.add(phi, self._dphi, out=ang)
        np.sin(ang, out=s)
        np.cos(ang, out=c)
        np.arctan2(s, c, out=phi)
        np.less_equal(phi, -math.pi, out=self._low)
        np.copyto(phi, math.pi, where=self._low)


def _rhs(poses: FloatArray, commands: FloatArray) -> FloatArray:
    """Time derivative (N, 3) [m/s, m/s, rad/s] of the unicycle state."""
    d = np.empty_like(poses)
    d[:, 0] = commands[:, 0] * np.cos(poses[:, 2])
    d[:, 1] = commands[:, 0] * np.sin(poses[:, 2])
    d[:, 2] = commands[:, 1]
    return d


def rk4_step(poses: ArrayLike, commands: ArrayLike, dt: float) -> FloatArray:
    """Classical Runge-Kutta 4 step over `dt` [s] (for comparison with the exact step).

    poses (N, 3) [x m, y m, phi rad]; commands (N, 2) [v m/s, omega rad/s]; returns (N, 3)
    with the heading wrapped into (-pi, pi]."""
    if dt < 0 or not math.isfinite(dt):
        raise DynamicsInputError(f"dt = {dt}: must be finite and >= 0 [s]")
    p, u = _as_poses_commands(poses, commands)
    k1 = _rhs(p, u)
    k2 = _rhs(p + 0.5 * dt * k1, u)
    k3 = _rhs(p + 0.5 * dt * k2, u)
    k4 = _rhs(p + dt * k3, u)
    out = p + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:, 2] = wrap_angles(out[:, 2])
    return out


def saturate(commands: ArrayLike, v_max: float, omega_max: float) -> FloatArray:
    """Clip commands (N, 2) [v m/s, omega rad/s] to |v| <= v_max, |omega| <= omega_max.

    Each component is clipped independently (the robot's wheel controller limits them
    separately); non-finite values are replaced by 0 (a garbled command must not move a
    robot). Returns a new (N, 2) array."""
    if not (v_max > 0 and omega_max > 0):
        raise DynamicsInputError(f"v_max = {v_max}, omega_max = {omega_max}: must be > 0")
    u = np.asarray(commands, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise DynamicsInputError(f"commands must have shape (N, 2) [v, omega], got {u.shape}")
    # min/max instead of nan_to_num and clip: the same values once non-finite ones are 0,
    # at a fraction of the cost (those two are Python-level wrappers, run every tick)
    out = np.where(np.isfinite(u), u, 0.0)
    for col, lim in ((out[:, 0], v_max), (out[:, 1], omega_max)):
        np.maximum(col, -lim, out=col)
        np.minimum(col, lim, out=col)
    return out
