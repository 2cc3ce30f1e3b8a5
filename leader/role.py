"""The leader role of a group (paper III-C), without any transport.

A leader computes its own formation's ellipse zeta_k from its look-ahead point and its
centroid estimate, keeps theta continuous (unwrapped) and estimates zeta's rates, and keeps
the latest ellipse it received from every other leader. The robot process moves messages;
this module only holds state and does arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.geometry import unwrap_angle
from fleet.wire.messages import EllipseState
from leader.ellipse import EllipseRateEstimator, ellipse_state

FloatArray = NDArray[np.float64]

# Consensus dissemination packs each group's ellipse as this vector; the first entry is an
# indicator (the leader's reference is n_k * [1, zeta...]), so estimate / indicator is a
# ratio estimator that is already right before the consensus has fully converged, and a
# member can tell "not known yet" (indicator ~ 0) from "ellipse at the origin".
PACK_LEN = 8  # [1, cx, cy, theta, vcx, vcy, theta_rate, stamp]


def pack(e: EllipseState, scale: float) -> FloatArray:
    """Dissemination vector (8,) of ellipse `e` times `scale` (n_k at the leader); the stamp
    [s] rides along so that members can tell the ellipse's age (0 when unknown)."""
    return scale * np.array(
        [1.0, e.centre[0], e.centre[1], e.theta, e.centre_velocity[0], e.centre_velocity[1],
         e.theta_rate, e.stamp if e.stamp is not None else 0.0]
    )


def unpack(group: str, v: FloatArray, a: float, b: float, min_indicator: float = 0.5
           ) -> EllipseState | None:
    """Inverse of `pack` for a consensus estimate; None while the indicator is < min_indicator
    (the group's ellipse is not known well enough yet)."""
    ind = float(v[0])
    if ind < min_indicator:
        return None
    z = v[1:] / ind
    return EllipseState(
        group=group, centre=(float(z[0]), float(z[1])), a=a, b=b, theta=float(z[2]),
        centre_velocity=(float(z[3]), float(z[4])), theta_rate=float(z[5]),
        stamp=float(z[6]),
    )


@dataclass
class LeaderRole:
    """State of group `group`'s leader.

    theta_form: the leader's angular coordinate in its formation [rad]; a, b: semi-axes [m];
    rate_window: samples used to estimate zeta's rates."""

    group: str
    theta_form: float
    a: float
    b: float
    rate_window: int = 5

    def __post_init__(self) -> None:
        self._theta: float | None = None
        self._rates = EllipseRateEstimator(self.rate_window)
        self.known: dict[str, EllipseState] = {}
        self.known_tick: dict[str, int] = {}
        self._rates_last_t = float("-inf")

    def own_ellipse(self, t: float, point: FloatArray, centroid: FloatArray) -> EllipseState:
        """zeta of the leader's own group at time t [s] from its point and centroid estimate
        (both (2,) [m], world frame), with theta unwrapped and rates estimated."""
        centre, a, b, theta = ellipse_state(point, centroid, self.theta_form, self.a, self.b)
        if self._theta is not None:
            theta = unwrap_angle(self._theta, theta)
        self._theta = theta
        if len(self._rates) and t <= self._rates_last_t:
            vel, rate = self._rates.rates()
        else:
            vel, rate = self._rates.update(t, centre, theta)
            self._rates_last_t = t
        return EllipseState(
            group=self.group, centre=(float(centre[0]), float(centre[1])), a=a, b=b,
            theta=theta, centre_velocity=(float(vel[0]), float(vel[1])), theta_rate=rate,
            stamp=t,
        )

    def receive(self, e: EllipseState, tick: int) -> None:
        """Keep another leader's ellipse if it is newer than what we have."""
        if e.group == self.group:
            return
        if tick >= self.known_tick.get(e.group, -(10**9)):
            self.known[e.group] = e
            self.known_tick[e.group] = tick

    def forget(self, group: str) -> None:
        """Stop knowing `group`'s ellipse (area of interest: it cannot matter any more);
        its tick is kept, so only a newer ellipse makes it known again."""
        self.known.pop(group, None)
