"""The band's tightening: a bound on how far an edge's true distance can be from what the
band rows (8)/(9) keep, from every source of truth-versus-estimate error (docs/DESIGN.md,
"Band on ground truth"). Pure: numbers in, a frozen `BandBound` out.

Every term is a distance [m] on one edge d_ij = |p_i - p_j| (look-ahead points, world
frame), summed: the band rows keep the estimated distance within a_ij +/- (epsilon - band)
at every control tick, and the true distance is then within a_ij +/- epsilon at every plant
step as long as the sum is at most `band`. Symbols: k = controller.estimate_sigmas, sigma_p,
sigma_phi the camera's position and heading std, l the look-ahead distance, tau the camera
latency [s], dt = 1 / control_hz [s], s the point speed bound [m/s]
(`fleet.geometry.point_speed_bound`), omega_max [rad/s], a_min the group's shortest desired
distance [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.geometry import point_speed_bound
from fleet.scenario.schema import Group, Scenario

__all__ = [
    "BandBound",
    "class_k_overshoot",
    "group_band_bound",
    "sampling_curvature",
    "unicycle_deviation_bound",
    "unicycle_point_deviation",
]


def unicycle_point_deviation(v: float, omega: float, lookahead_m: float, t: float) -> float:
    """Distance [m] between the look-ahead point of a unicycle driven for t [s] at constant
    (v [m/s], omega [rad/s]) and the point moved on the straight line of its initial
    velocity, p0 + p_dot(0) t (what the safety filter's single integrator assumes).

    p_dot(tau) = R(phi0 + omega tau) [v, l omega]: constant speed s = hypot(v, l omega),
    turning at omega, so p(t) - p0 - p_dot(0) t = s |(e^{i omega t} - 1) / (i omega) - t|
    (exact; 0 for omega = 0)."""
    s = math.hypot(v, lookahead_m * omega)
    th = omega * t
    if abs(th) < 1e-9:
        return 0.0
    # (e^{i th} - 1) / (i th) - 1 = (sin th / th - 1) + i (1 - cos th) / th
    re = math.sin(th) / th - 1.0
    im = (1.0 - math.cos(th)) / th
    return s * abs(t) * math.hypot(re, im)


def unicycle_deviation_bound(speed: float, omega_max: float, t: float) -> float:
    """Upper bound [m] of `unicycle_point_deviation` over |v|, |omega| within the limits
    with point speed <= speed [m/s] and |omega| <= omega_max [rad/s]: speed omega_max t^2 / 2,
    from |(e^{i th} - 1) / (i th) - 1| = |int_0^1 (e^{i th x} - 1) dx| <= int_0^1 th x dx
    = th / 2 (th = omega t)."""
    return 0.5 * speed * omega_max * t * t


def sampling_curvature(rel_speed: float, dt: float, d_min: float) -> float:
    """Largest rise [m] of an edge's distance above its first-order prediction over one
    period dt [s] at constant relative velocity w (|w| <= rel_speed [m/s]), for distances
    >= d_min [m]: d(t) = |r + w t| is convex in t, d(t) - d(0) - d'(0) t <= |w|^2 t^2 /
    (2 d_min) (the rows hold d' at the sample; the curvature is what they do not see)."""
    return rel_speed * rel_speed * dt * dt / (2.0 * d_min)


def class_k_overshoot(gamma: float, power: float, dt: float, h_max: float,
                      rate_max: float) -> float:
    """Largest amount [row units of h] by which one period of the row's own allowed decrease
    takes h below 0: max over h0 in [0, h_max] of min(gamma h0^power, rate_max) dt - h0
    (the row lets h fall at beta(h0) at the sample, the motion lets it fall at most at
    rate_max = |grad h| x relative speed); 0 when no h0 overshoots. Evaluated on a fine grid
    plus the switch point h = (rate_max / gamma)^(1 / power)."""
    if h_max <= 0.0:
        return 0.0
    grid = np.linspace(0.0, h_max, 4001)
    switch = (rate_max / gamma) ** (1.0 / power)
    if switch < h_max:
        grid = np.append(grid, switch)
    drop = np.minimum(gamma * grid ** power, rate_max) * dt - grid
    return max(0.0, float(drop.max()))


@dataclass(frozen=True)
class BandBound:
    """The terms [m] of the band's tightening for one group (edge distance, both ends):

    noise: 2 k (sigma_p + l sigma_phi), each end's camera error at k standard deviations;
    latency: 2 tau s, each end's pose is tau old; period: s dt (static rows: the neighbour is
    taken as still and moves up to s dt) or 2 s dt (shared rows: the neighbour's velocity is
    one tick old, and it may change by up to 2 s within the period); unicycle: 2 x s
    omega_max dt^2 / 2, each end's look-ahead point leaves the straight line of its velocity
    (exact arcs in the plant: plant substeps add nothing); sampling: the edge distance's
    curvature over one period at relative speed 2 s plus the class-K overshoot of one
    period (`class_k_overshoot`, converted to distance by 1 / (2 (a_min - epsilon)))."""

    noise: float
    latency: float
    period: float
    unicycle: float
    sampling: float

    @property
    def total(self) -> float:
        return self.noise + self.latency + self.period + self.unicycle + self.sampling

    def terms(self) -> str:
        """`noise 13.8 + latency 0 + ... = total 37.0 mm` for messages."""
        parts = " + ".join(f"{k} {1e3 * getattr(self, k):.3g}" for k in
                           ("noise", "latency", "period", "unicycle", "sampling"))
        return f"{parts} = {1e3 * self.total:.3g} mm"


def group_band_bound(sc: Scenario, group: Group) -> BandBound:
    """The band bound of `group` (resolved: distances filled in) in scenario `sc`."""
    ctl, rm, n = sc.controller, sc.robot, sc.noise
    ell, dt = rm.lookahead_m, 1.0 / sc.rates.control_hz
    s = point_speed_bound(rm.v_max, rm.omega_max, ell, ctl.u_box)
    eps = group.epsilon
    dists = group.distances or []
    a_min = min(dists) if dists else eps
    a_max = max(dists) if dists else eps
    d_min = max(a_min - eps, 1e-9)
    # h of the upper (and lower) row spans [0, (a + eps)^2 - (a - eps)^2] = [0, 4 a eps]
    # inside the band; |grad h| = 2 d <= 2 (a + eps); relative speed <= 2 s
    g = ctl.formation_rows == "shared"
    over_h = class_k_overshoot(sc.gains.formation.gamma, sc.gains.formation.power, dt,
                               4.0 * a_max * eps, 2.0 * (a_max + eps) * 2.0 * s)
    return BandBound(
        noise=2.0 * ctl.estimate_sigmas * (n.position_std_m + ell * n.heading_std_rad),
        latency=2.0 * n.latency_s * s,
        period=(2.0 if g else 1.0) * s * dt,
        unicycle=2.0 * unicycle_deviation_bound(s, rm.omega_max, dt),
        sampling=sampling_curvature(2.0 * s, dt, d_min) + over_h / (2.0 * d_min),
    )
