"""The group ellipse zeta = (centre, a, b, theta) of section III-C: computed by a leader
from its own point and its centroid estimate, and the rate estimate of another group's
ellipse from its successive states (the `moving` rule).

Pure: numpy in, numbers out.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.geometry import as_positive as _positive
from fleet.geometry import as_vector as _vec
from fleet.geometry import ellipse_angle, unwrap_angle, wrap_angle

FloatArray = NDArray[np.float64]

__all__ = ["EllipseRateEstimator", "ellipse_state"]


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

