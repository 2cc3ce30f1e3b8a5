"""The CBF safety filter of one robot: paper eqs. (4)-(12), solved with piqp.

Pure mathematics: numpy in, a frozen `SafeInput` out; no I/O and no module-level mutable
state. All positions are look-ahead points (the paper's p_i) in the world frame [m]; inputs
are point velocities [m/s] in the world frame (single integrator p_dot = u, eq. (3)).

Constraint functions h (safe set: h >= 0) and their gradients w.r.t. p_i:
- (4) formation upper  h_fmu = (d + eps)^2 - ||p - p_j||^2,      grad = -2 (p - p_j)
- (5) formation lower  h_fml = ||p - p_j||^2 - (d - eps)^2,      grad =  2 (p - p_j)
- (6) circle obstacle  h_avo = ||p - c||^2 - R^2,                grad =  2 (p - c)
- (7) ellipse          h_avf = ||diag(1/a, 1/b) R(-theta) (p - c)||^2 - 1
      with q = R(-theta)(p - c): grad_p = R(theta) [2 q1 / a^2, 2 q2 / b^2],
      dh/dc = -grad_p, dh/dtheta = 2 q1 q2 (1/a^2 - 1/b^2)
      (other groups' ellipses, family "group", and static elliptic obstacles, "obstacle")
- field box            x - xmin', xmax' - x, y - ymin', ymax' - y  (primes: shrunk by margin)

Each h gives one QP row grad_p h . u >= -beta(h) (rows (8)-(11)); with the `moving` rule an
ellipse row's right side also subtracts dh/dc . c_dot + dh/dtheta . theta_dot, so that the
total derivative dh/dt >= -beta(h) while the other group moves.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field
from functools import cached_property
from typing import Any

import numpy as np
import piqp
from numpy.typing import ArrayLike, NDArray

from fleet.errors import SolverError
from fleet.geometry import ellipse_terms

FloatArray = NDArray[np.float64]
Label = tuple[str, int]

__all__ = [
    "FAMILIES",
    "H_KEYS",
    "QPWorkspace",
    "SafeInput",
    "build_constraints",
    "class_k",
    "h_box",
    "h_circle",
    "h_ellipse",
    "h_ellipse_grad_centre",
    "h_ellipse_grad_theta",
    "h_formation_lower",
    "h_formation_upper",
    "safe_input",
]

# Families of class-K gains/powers, and keys of SafeInput.h (row families).
FAMILIES = ("formation", "obstacle", "group", "field")
H_KEYS = ("formation_upper", "formation_lower", "obstacle", "group", "field")

# Tolerances. FEAS_TOL: u_hat within this of every row is returned unchanged (fast path) and
# a polished/solved u must meet every row to ACCEPT_TOL. ACTIVE_TOL labels active rows.
FEAS_TOL = 1e-12
ACCEPT_TOL = 1e-7
ACTIVE_TOL = 1e-7
# Rows whose line passes within this distance [m/s] of piqp's answer enter the exact polish.
POLISH_WINDOW = 1e-4
# Relaxed QP: penalty rho * sum(s^2) + lin * sum(s) on slacks s >= 0 of the CBF rows.
RELAX_RHO = 1e6
RELAX_LIN = 1e3
_INF = math.inf


# --- h functions and gradients ----------------------------------------------------------


def _xy(v: Any, name: str) -> tuple[float, float]:
    """(x, y) floats from a 2-vector, ValueError with the argument's name otherwise."""
    try:
        if len(v) != 2:
            raise ValueError
        x, y = float(v[0]), float(v[1])
    except (TypeError, ValueError, IndexError):
        shape = np.shape(v) if not isinstance(v, str) else "str"
        raise ValueError(f"{name} must be a 2-vector [x, y], got shape {shape}") from None
    return x, y


def h_formation_upper(
    p: ArrayLike, p_j: ArrayLike, distance: float, epsilon: float
) -> tuple[float, FloatArray]:
    """(4) h_fmu = (d + eps)^2 - ||p - p_j||^2 and its gradient w.r.t. p.

    p, p_j: (2,) [m] world frame; distance d, epsilon [m]. Returns (h [m^2], grad (2,) [m])."""
    px, py = _xy(p, "p")
    qx, qy = _xy(p_j, "p_j")
    dx, dy = px - qx, py - qy
    h = (distance + epsilon) ** 2 - (dx * dx + dy * dy)
    return h, np.array([-2.0 * dx, -2.0 * dy])


def h_formation_lower(
    p: ArrayLike, p_j: ArrayLike, distance: float, epsilon: float
) -> tuple[float, FloatArray]:
    """(5) h_fml = ||p - p_j||^2 - (d - eps)^2 and its gradient w.r.t. p.

    p, p_j: (2,) [m] world frame; distance d, epsilon [m]. Returns (h [m^2], grad (2,) [m])."""
    px, py = _xy(p, "p")
    qx, qy = _xy(p_j, "p_j")
    dx, dy = px - qx, py - qy
    h = (dx * dx + dy * dy) - (distance - epsilon) ** 2
    return h, np.array([2.0 * dx, 2.0 * dy])


def h_circle(p: ArrayLike, centre: ArrayLike, radius: float) -> tuple[float, FloatArray]:
    """(6) h_avo = ||p - c||^2 - R^2 and its gradient w.r.t. p.

    p, centre: (2,) [m] world frame; radius R [m]. Returns (h [m^2], grad (2,) [m])."""
    px, py = _xy(p, "p")
    cx, cy = _xy(centre, "centre")
    dx, dy = px - cx, py - cy
    return dx * dx + dy * dy - radius * radius, np.array([2.0 * dx, 2.0 * dy])



def h_ellipse(
    p: ArrayLike, centre: ArrayLike, a: float, b: float, theta: float
) -> tuple[float, FloatArray]:
    """(7) h_avf = ||diag(1/a, 1/b) R(-theta)(p - c)||^2 - 1 and its gradient w.r.t. p.

    p, centre: (2,) [m] world frame; a, b semi-axes [m] (a along the axis at angle theta
    [rad]). Returns (h [dimensionless], grad (2,) [1/m])."""
    px, py = _xy(p, "p")
    cx, cy = _xy(centre, "centre")
    h, gx, gy, _ = ellipse_terms(px, py, cx, cy, a, b, theta)
    return h, np.array([gx, gy])


def h_ellipse_grad_centre(
    p: ArrayLike, centre: ArrayLike, a: float, b: float, theta: float
) -> FloatArray:
    """dh_avf/dc, (2,) [1/m]: equals -grad_p h_avf (h depends on p - c only)."""
    return -h_ellipse(p, centre, a, b, theta)[1]


def h_ellipse_grad_theta(
    p: ArrayLike, centre: ArrayLike, a: float, b: float, theta: float
) -> float:
    """dh_avf/dtheta [1/rad] = 2 q1 q2 (1/a^2 - 1/b^2) with q = R(-theta)(p - c)."""
    px, py = _xy(p, "p")
    cx, cy = _xy(centre, "centre")
    return ellipse_terms(px, py, cx, cy, a, b, theta)[3]


def h_box(
    p: ArrayLike, field: Sequence[float], margin: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Field-boundary CBFs [x - xmin', xmax' - x, y - ymin', ymax' - y] with the bounds
    shrunk by `margin` [m], and their gradients.

    p: (2,) [m] world frame; field (xmin, xmax, ymin, ymax) [m].
    Returns (h (4,) [m], grads (4, 2) [dimensionless])."""
    px, py = _xy(p, "p")
    xmin, xmax, ymin, ymax = (float(v) for v in field)
    h = np.array([px - xmin - margin, xmax - margin - px, py - ymin - margin, ymax - margin - py])
    return h, np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def class_k(h: float, gamma: float, power: float = 3) -> float:
    """Extended class-K function beta(h) = gamma * sign(h) * |h|**power.

    gamma > 0, power > 0. For odd integer powers this equals gamma * h**power (the paper's
    1000 h^3); the sign form makes it strictly increasing with beta(0) = 0 for any power,
    so beta(h) >= 0 exactly when h >= 0."""
    if power == 3:
        return gamma * h * h * h  # exact and fast for the paper's choice
    if power == 1:
        return gamma * h
    return gamma * math.copysign(abs(h) ** power, h)


# --- result -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SafeInput:
    """Result of `safe_input`.

    u: (2,) [m/s] world frame, the input to apply (read-only array).
    status: "optimal" (QP (12) solved, or u_nominal already feasible), "relaxed" (QP
        infeasible; slacked QP solved, CBF rows may be violated by up to `slack`) or
        "stopped" (no usable solution; u = 0).
    slack: max violation of the CBF rows by u (0.0 unless relaxed) [units of the row].
    solve_time_s: wall time of the whole call [s] (row building + solve).
    u_nominal: (2,) [m/s] copy of the nominal input (read-only array).
    iterations: piqp iterations (0 on the fast path).
    h: family -> (m,) values of the constraint functions at p (keys H_KEYS, read-only).
    active: labels (family, index) of rows active at u (|row residual| <= 1e-7), see
        `build_constraints` for the labels, including ("box", k).
    rows: (G (m, 2), lower (m,), labels) of every row, box included, as `build_constraints`.

    h, active and rows are computed on first access from the rows kept by the call (they are
    off the per-tick hot path; most ticks never read them).
    """

    u: FloatArray
    status: str
    slack: float
    solve_time_s: float
    u_nominal: FloatArray
    iterations: int
    _data: tuple[Any, ...] = dc_field(repr=False, compare=False)

    @cached_property
    def h(self) -> dict[str, FloatArray]:
        hv, counts = self._data[3], self._data[4]
        harr = np.array(hv, dtype=np.float64)
        harr.setflags(write=False)  # the views below share it: results are read-only
        n_nb, n_ob, n_el, n_fd = counts
        e1, e2 = n_nb, 2 * n_nb
        e3, e4 = e2 + n_ob, e2 + n_ob + n_el
        return {
            "formation_upper": harr[:e1],
            "formation_lower": harr[e1:e2],
            "obstacle": harr[e2:e3],
            "group": harr[e3:e4],
            "field": harr[e4 : e4 + n_fd],
        }

    @cached_property
    def active(self) -> tuple[Label, ...]:
        ax, ay, al, _, counts, box = self._data
        ux, uy = float(self.u[0]), float(self.u[1])
        idx = [
            i for i, (a1, a2, b) in enumerate(zip(ax, ay, al, strict=True))
            if abs(a1 * ux + a2 * uy - b) <= ACTIVE_TOL
        ]  # fmt: skip
        if not idx:
            return ()
        labels = _labels(counts, box)
        return tuple(labels[i] for i in idx)

    @cached_property
    def rows(self) -> tuple[FloatArray, FloatArray, list[Label]]:
        ax, ay, al, _, counts, box = self._data
        G = np.array([ax, ay], dtype=np.float64).T.reshape(len(al), 2)
        return np.ascontiguousarray(G), np.array(al, dtype=np.float64), _labels(counts, box)


# --- rows -------------------------------------------------------------------------------


def _resolve_power(power: float | Mapping[str, float]) -> tuple[float, float, float, float]:
    """(formation, obstacle, group, field) powers from a number or a family mapping."""
    if isinstance(power, Mapping):
        unknown = set(power) - set(FAMILIES)
        if unknown:
            raise ValueError(f"unknown power families {sorted(unknown)}; use {FAMILIES}")
        vals = tuple(float(power.get(f, 3.0)) for f in FAMILIES)
    else:
        v = float(power)
        vals = (v, v, v, v)
    for f, v in zip(FAMILIES, vals, strict=True):
        if not (v > 0.0 and math.isfinite(v)):
            raise ValueError(f"power for family {f!r} must be a finite number > 0, got {v!r}")
    return vals  # type: ignore[return-value]


def _gain(g: float, name: str) -> float:
    v = float(g)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite number > 0, got {g!r}")
    return v


def _ellipse_args(el: Any, name: str) -> tuple[float, float, float, float, float]:
    try:
        c, a, b, th = el
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (centre (2,), a, b, theta)") from None
    cx, cy = _xy(c, f"{name} centre")
    a, b, th = float(a), float(b), float(th)
    if not (a > 0.0 and b > 0.0 and math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name} semi-axes must be finite and > 0, got a={a!r}, b={b!r}")
    return cx, cy, a, b, th


# Rows are kept as plain-float lists: for 2-D rows the Python float arithmetic is several
# times cheaper than building small numpy arrays per row (this is the per-tick hot path).
_Built = tuple[
    list[float], list[float], list[float], list[float], tuple[int, int, int, int], float | None
]


def _build_rows(
    point: Any,
    neighbours: Sequence[tuple[Any, float]],
    epsilon: float,
    obstacles: Sequence[tuple[Any, float]],
    ellipses: Sequence[tuple[Any, float, float, float]],
    gamma_formation: float,
    gamma_obstacle: float,
    gamma_group: float,
    power: float | Mapping[str, float],
    u_box: float | None,
    ellipse_rates: Sequence[tuple[Any, float]] | None,
    obstacle_ellipses: Sequence[tuple[Any, float, float, float]],
    field: Sequence[float] | None,
    gamma_field: float | None,
    field_margin: float,
) -> _Built:
    """CBF rows gx u_x + gy u_y >= lo, the h values (same order) and the family counts
    (neighbours, obstacles incl. ellipses, group ellipses, field rows) and the box bound."""
    px, py = _xy(point, "point")
    if type(power) is int or type(power) is float:  # common case: skip the mapping logic
        if not 0.0 < power < _INF:
            raise ValueError(f"power must be a finite number > 0, got {power!r}")
        p_f = p_o = p_g = p_fd = float(power)
    else:
        p_f, p_o, p_g, p_fd = _resolve_power(power)
    gf = float(gamma_formation)
    go = float(gamma_obstacle)
    gg = float(gamma_group)
    eps = float(epsilon)
    # NaN fails every comparison, so `0 < v < inf` also rejects NaN
    if not (0.0 < gf < _INF and 0.0 < go < _INF and 0.0 < gg < _INF):
        raise ValueError(
            "gamma_formation, gamma_obstacle and gamma_group must be finite numbers > 0, got "
            f"{gamma_formation!r}, {gamma_obstacle!r}, {gamma_group!r}"
        )
    if not 0.0 < eps < _INF:
        raise ValueError(f"epsilon must be a finite number > 0, got {epsilon!r}")
    gx: list[float] = []
    gy: list[float] = []
    lo: list[float] = []
    hv: list[float] = []

    # (8) then (9): every neighbour gives an upper and a lower formation row.
    lgx: list[float] = []
    lgy: list[float] = []
    llo: list[float] = []
    lhv: list[float] = []
    for j, nb in enumerate(neighbours):
        try:
            q, dist = nb
        except (TypeError, ValueError):
            raise ValueError(
                f"neighbours[{j}] must be (neighbour_point (2,), desired_distance)"
            ) from None
        qx, qy = _xy(q, f"neighbours[{j}] point")
        d = float(dist)
        if not (d > eps and math.isfinite(d)):
            raise ValueError(
                f"neighbours[{j}] desired distance must be finite and > epsilon={eps}, got {dist!r}"
            )
        dx, dy = px - qx, py - qy
        d2 = dx * dx + dy * dy
        hu = (d + eps) ** 2 - d2
        hl = d2 - (d - eps) ** 2
        hv.append(hu)
        gx.append(-2.0 * dx)
        gy.append(-2.0 * dy)
        lhv.append(hl)
        lgx.append(2.0 * dx)
        lgy.append(2.0 * dy)
        if p_f == 3.0:
            lo.append(-gf * hu * hu * hu)
            llo.append(-gf * hl * hl * hl)
        else:
            lo.append(-class_k(hu, gf, p_f))
            llo.append(-class_k(hl, gf, p_f))
    gx += lgx
    gy += lgy
    lo += llo
    hv += lhv
    n_nb = len(lhv)

    # (10): circles, then static ellipses, both family "obstacle".
    n0 = len(hv)
    for s, ob in enumerate(obstacles):
        try:
            c, rad = ob
        except (TypeError, ValueError):
            raise ValueError(f"obstacles[{s}] must be (centre (2,), radius)") from None
        cx, cy = _xy(c, f"obstacles[{s}] centre")
        R = float(rad)
        if not (R > 0.0 and math.isfinite(R)):
            raise ValueError(f"obstacles[{s}] radius must be finite and > 0, got {rad!r}")
        dx, dy = px - cx, py - cy
        h = dx * dx + dy * dy - R * R
        hv.append(h)
        gx.append(2.0 * dx)
        gy.append(2.0 * dy)
        lo.append(-go * h * h * h if p_o == 3.0 else -class_k(h, go, p_o))
    for s, el in enumerate(obstacle_ellipses):
        cx, cy, a, b, th = _ellipse_args(el, f"obstacle_ellipses[{s}]")
        h, ex, ey, _ = ellipse_terms(px, py, cx, cy, a, b, th)
        hv.append(h)
        gx.append(ex)
        gy.append(ey)
        lo.append(-class_k(h, go, p_o))
    n_ob = len(hv) - n0

    # (11): other groups' ellipses; the `moving` rule adds the ellipse's own motion.
    if ellipse_rates is not None and len(ellipse_rates) != len(ellipses):
        raise ValueError(
            f"ellipse_rates has {len(ellipse_rates)} entries but ellipses has {len(ellipses)}"
        )
    for m, el in enumerate(ellipses):
        cx, cy, a, b, th = _ellipse_args(el, f"ellipses[{m}]")
        h, ex, ey, eth = ellipse_terms(px, py, cx, cy, a, b, th)
        rhs = -class_k(h, gg, p_g)
        if ellipse_rates is not None:
            try:
                cv, thr = ellipse_rates[m]
            except (TypeError, ValueError):
                raise ValueError(
                    f"ellipse_rates[{m}] must be (centre_velocity (2,), theta_rate)"
                ) from None
            vx, vy = _xy(cv, f"ellipse_rates[{m}] centre_velocity")
            # dh/dt = grad_p h . u + dh/dc . c_dot + dh/dtheta theta_dot, dh/dc = -grad_p h
            rhs -= -(ex * vx + ey * vy) + eth * float(thr)
        hv.append(h)
        gx.append(ex)
        gy.append(ey)
        lo.append(rhs)
    n_el = len(ellipses)

    n_fd = 0
    if field is not None:
        try:
            xmin, xmax, ymin, ymax = (float(v) for v in field)
        except (TypeError, ValueError):
            raise ValueError("field must be (xmin, xmax, ymin, ymax) [m]") from None
        mg = float(field_margin)
        if not (xmin + mg < xmax - mg and ymin + mg < ymax - mg):
            raise ValueError(f"field {tuple(field)} with margin {mg} is empty")
        gfd = go if gamma_field is None else _gain(gamma_field, "gamma_field")
        for h, ax, ay in (
            (px - xmin - mg, 1.0, 0.0),
            (xmax - mg - px, -1.0, 0.0),
            (py - ymin - mg, 0.0, 1.0),
            (ymax - mg - py, 0.0, -1.0),
        ):
            hv.append(h)
            gx.append(ax)
            gy.append(ay)
            lo.append(-class_k(h, gfd, p_fd))
        n_fd = 4

    box: float | None = None
    if u_box is not None:
        box = float(u_box)
        if not (box >= 0.0 and math.isfinite(box)):
            raise ValueError(f"u_box must be a finite number >= 0 or None, got {u_box!r}")
    # one cheap finiteness check: a non-finite input poisons h (gradients are built from the
    # same differences) or the right-hand sides
    if not math.isfinite(sum(lo) + sum(hv)):
        raise ValueError("non-finite constraint row (check point, neighbours and obstacles)")
    return gx, gy, lo, hv, (n_nb, n_ob, n_el, n_fd), box


def _labels(counts: tuple[int, int, int, int], box: float | None) -> list[Label]:
    n_nb, n_ob, n_el, n_fd = counts
    out: list[Label] = [("formation_upper", j) for j in range(n_nb)]
    out += [("formation_lower", j) for j in range(n_nb)]
    out += [("obstacle", j) for j in range(n_ob)]
    out += [("group", j) for j in range(n_el)]
    out += [("field", j) for j in range(n_fd)]
    if box is not None:
        out += [("box", k) for k in range(4)]
    return out


def _with_box(
    gx: list[float], gy: list[float], lo: list[float], box: float | None
) -> tuple[list[float], list[float], list[float]]:
    """All rows including the box ones (u_x >= -b, -u_x >= -b, u_y >= -b, -u_y >= -b)."""
    if box is None:
        return gx, gy, lo
    return (
        [*gx, 1.0, -1.0, 0.0, 0.0],
        [*gy, 0.0, 0.0, 1.0, -1.0],
        [*lo, -box, -box, -box, -box],
    )


def build_constraints(
    point: ArrayLike,
    *,
    neighbours: Sequence[tuple[ArrayLike, float]] = (),
    epsilon: float,
    obstacles: Sequence[tuple[ArrayLike, float]] = (),
    ellipses: Sequence[tuple[ArrayLike, float, float, float]] = (),
    gamma_formation: float,
    gamma_obstacle: float,
    gamma_group: float,
    power: float | Mapping[str, float] = 3,
    u_box: float | None = None,
    ellipse_rates: Sequence[tuple[ArrayLike, float]] | None = None,
    obstacle_ellipses: Sequence[tuple[ArrayLike, float, float, float]] = (),
    field: Sequence[float] | None = None,
    gamma_field: float | None = None,
    field_margin: float = 0.0,
) -> tuple[FloatArray, FloatArray, list[Label]]:
    """Rows of QP (12) as G u >= lower, same arguments as `safe_input` (minus u_nominal).

    Returns (G (m, 2), lower (m,), labels): labels[i] = (family, index) with families in
    this order: formation_upper (one per neighbour), formation_lower (one per neighbour),
    obstacle (circles, then obstacle_ellipses), group (one per ellipse), field (4 rows:
    x - xmin, xmax - x, y - ymin, ymax - y), box (4 rows if u_box is given: u_x >= -u_box,
    -u_x >= -u_box, u_y >= -u_box, -u_y >= -u_box). Row units: those of h per second.
    """
    gx, gy, lo, _, counts, box = _build_rows(
        point, neighbours, epsilon, obstacles, ellipses, gamma_formation, gamma_obstacle,
        gamma_group, power, u_box, ellipse_rates, obstacle_ellipses, field, gamma_field,
        field_margin,
    )  # fmt: skip
    ax, ay, al = _with_box(gx, gy, lo, box)
    G = np.array([ax, ay], dtype=np.float64).T.reshape(len(al), 2)
    return np.ascontiguousarray(G), np.array(al, dtype=np.float64), _labels(counts, box)


# --- the QP -------------------------------------------------------------------------------


def _max_violation(
    gx: list[float], gy: list[float], lo: list[float], ux: float, uy: float
) -> float:
    """max_i (lower_i - G_i u): > 0 when some row is violated (-inf with no rows)."""
    worst = -_INF
    for ax, ay, b in zip(gx, gy, lo, strict=True):
        v = b - (ax * ux + ay * uy)
        if v > worst:
            worst = v
    return worst


def _polish(
    gx: list[float],
    gy: list[float],
    lo: list[float],
    ux: float,
    uy: float,
    hx: float,
    hy: float,
) -> tuple[float, float] | None:
    """Exact 2-D active-set step from an interior-point answer (ux, uy).

    The optimum of min ||u - u_hat||^2 over the polygon is u_hat projected onto the boundary
    line of one active row, or the intersection of two. Rows near-active at the solver's
    answer contain the true active set, so the feasible candidate closest to u_hat among
    them is the exact optimum (no feasible point is closer to u_hat than the optimum).
    None if no candidate is feasible.
    """
    # near-active: the solver's answer is within POLISH_WINDOW [m/s] of the row's line
    # (geometric, so rows of any scale are treated alike; interior-point answers can be a
    # few 1e-6 off even with tight tolerances)
    w2 = POLISH_WINDOW * POLISH_WINDOW
    near = []
    for i, (ax, ay, b) in enumerate(zip(gx, gy, lo, strict=True)):
        res = b - (ax * ux + ay * uy)
        if res >= 0.0 or res * res < w2 * (ax * ax + ay * ay):
            near.append(i)
    cands: list[tuple[float, float]] = []
    for i in near:
        ax, ay, b = gx[i], gy[i], lo[i]
        nn = ax * ax + ay * ay
        if nn > 0.0:
            t = (b - (ax * hx + ay * hy)) / nn
            cands.append((hx + t * ax, hy + t * ay))
    for k, i in enumerate(near):
        for j in near[k + 1 :]:
            det = gx[i] * gy[j] - gy[i] * gx[j]
            if abs(det) > 1e-12:
                cands.append(
                    ((lo[i] * gy[j] - gy[i] * lo[j]) / det, (gx[i] * lo[j] - lo[i] * gx[j]) / det)
                )
    best: tuple[float, float] | None = None
    best_d = _INF
    for cx, cy in cands:
        d = (cx - hx) ** 2 + (cy - hy) ** 2
        if d >= best_d:
            continue
        if _max_violation(gx, gy, lo, cx, cy) > 1e-12 * (1.0 + abs(cx) + abs(cy)):
            continue
        best, best_d = (cx, cy), d
    return best


def _new_solver() -> Any:
    s = piqp.DenseSolver()
    st = s.settings
    # tight tolerances keep the interior-point answer well inside the polish's window
    st.eps_abs = 1e-9
    st.eps_rel = 1e-10
    st.max_iter = 100
    return s


_P2 = np.asfortranarray(2.0 * np.eye(2))
_P2.setflags(write=False)  # immutable constant (Hessian of ||u - u_hat||^2), not state


def _qp_data(
    gx: list[float], gy: list[float], lo: list[float], box: float | None, hx: float, hy: float
) -> tuple[FloatArray, FloatArray | None, FloatArray | None, FloatArray | None, FloatArray | None]:
    c = np.array([-2.0 * hx, -2.0 * hy])
    xl = xu = None
    if box is not None:
        xl = np.array([-box, -box])
        xu = np.array([box, box])
    if not lo:
        return c, None, None, xl, xu
    return c, np.array([gx, gy]).T, np.array(lo), xl, xu  # G (m, 2) is Fortran-ordered


def _solve_qp(
    gx: list[float], gy: list[float], lo: list[float], box: float | None, hx: float, hy: float
) -> tuple[Any, Any]:
    """piqp on min ||u - u_hat||^2 s.t. CBF rows (h_u = None means +inf), box as bounds."""
    c, G, hl, xl, xu = _qp_data(gx, gy, lo, box, hx, hy)
    s = _new_solver()
    s.setup(_P2, c, None, None, G, hl, None, xl, xu)
    return s, s.solve()


class QPWorkspace:
    """Reusable piqp solver for one robot's safety filter (pass as `safe_input(solver=...)`).

    Keeps one `piqp.DenseSolver` and, when the next QP has the same number of CBF rows and
    the same box bound, refreshes its data with `update()` instead of allocating and
    setting up a new solver (piqp re-initialises its iterates on every solve, so answers do
    not depend on the previous problem). Holds no other state. Not thread-safe: one per
    robot (or per thread).
    """

    __slots__ = ("_key", "_solver")

    def __init__(self) -> None:
        self._solver: Any = None
        self._key: tuple[int, float | None] | None = None

    def solve(
        self,
        gx: list[float],
        gy: list[float],
        lo: list[float],
        box: float | None,
        hx: float,
        hy: float,
    ) -> tuple[Any, Any]:
        key = (len(lo), box)
        s = self._solver
        if s is not None and key == self._key and lo:
            # same shape and same box: only the cost and the rows change
            s.update(c=np.array([-2.0 * hx, -2.0 * hy]), G=np.array([gx, gy]).T, h_l=np.array(lo))
        else:
            c, G, hl, xl, xu = _qp_data(gx, gy, lo, box, hx, hy)
            s = _new_solver()
            s.setup(_P2, c, None, None, G, hl, None, xl, xu)
            self._solver, self._key = s, key
        return s, s.solve()


def _solve_relaxed(
    gx: list[float], gy: list[float], lo: list[float], box: float | None, hx: float, hy: float
) -> tuple[Any, Any]:
    """min ||u - u_hat||^2 + rho ||s||^2 + lin sum(s), G u + s >= lower, s >= 0, box hard.

    Always feasible in exact arithmetic (any u in the box, with large enough s)."""
    m = len(lo)
    n = 2 + m
    idx = np.arange(2, n)
    P = np.zeros((n, n), order="F")
    P[0, 0] = P[1, 1] = 2.0
    P[idx, idx] = 2.0 * RELAX_RHO
    c = np.full(n, RELAX_LIN)
    c[0], c[1] = -2.0 * hx, -2.0 * hy
    G = np.zeros((m, n), order="F")
    G[:, 0] = gx
    G[:, 1] = gy
    G[np.arange(m), idx] = 1.0
    b = _INF if box is None else box
    xl = np.zeros(n)
    xl[0] = xl[1] = -b
    xu = np.full(n, _INF)
    xu[0] = xu[1] = b
    s = _new_solver()
    s.setup(P, c, None, None, G, np.array(lo, dtype=np.float64), None, xl, xu)
    return s, s.solve()


def safe_input(
    point: ArrayLike,
    u_nominal: ArrayLike,
    *,
    neighbours: Sequence[tuple[ArrayLike, float]],
    epsilon: float,
    obstacles: Sequence[tuple[ArrayLike, float]],
    ellipses: Sequence[tuple[ArrayLike, float, float, float]],
    gamma_formation: float,
    gamma_obstacle: float,
    gamma_group: float,
    power: float | Mapping[str, float] = 3,
    u_box: float | None = None,
    ellipse_rates: Sequence[tuple[ArrayLike, float]] | None = None,
    obstacle_ellipses: Sequence[tuple[ArrayLike, float, float, float]] = (),
    field: Sequence[float] | None = None,
    gamma_field: float | None = None,
    field_margin: float = 0.0,
    solver: QPWorkspace | None = None,
) -> SafeInput:
    """Safety filter, QP (12): u = argmin ||u - u_nominal||^2 s.t. rows (8)-(11), the
    optional box |u_x|, |u_y| <= u_box and the optional field-boundary rows.

    point: (2,) [x m, y m] this robot's look-ahead point, world frame.
    u_nominal: (2,) [m/s] nominal input (eq. (14)), world frame.
    neighbours: (neighbour_point (2,) [m], desired_distance [m]) per formation edge.
    epsilon: formation tolerance [m] (> 0, < every desired distance).
    obstacles: (centre (2,) [m], radius [m]) circles, eq. (6).
    ellipses: (centre (2,) [m], a [m], b [m], theta [rad]) of other groups, eq. (7).
    gamma_formation, gamma_obstacle, gamma_group: class-K gains (> 0) of the families
        formation, obstacle (circles and obstacle_ellipses), group.
    power: class-K power, a number or a mapping family -> power (families FAMILIES; missing
        families default to 3). beta(h) = gamma sign(h) |h|**power.
    u_box: bound on |u_x| and |u_y| [m/s] (kept hard, never relaxed), or None.
    ellipse_rates: None (paper's rule: ellipses static) or, aligned with ellipses,
        (centre_velocity (2,) [m/s], theta_rate [rad/s]): the `moving` rule.
    obstacle_ellipses: static elliptic obstacles (centre, a, b, theta), family obstacle.
    field: (xmin, xmax, ymin, ymax) [m] -> four boundary CBFs, shrunk by field_margin [m],
        gain gamma_field (defaults to gamma_obstacle).
    solver: optional `QPWorkspace` reused across calls (saves the solver set-up); the answer
        is the same with or without it.

    Feasibility: with the static rule, if every h >= 0 then u = 0 is feasible: each row reads
    grad h . 0 = 0 >= -beta(h), true because an extended class-K beta has beta(h) >= 0 for
    h >= 0, and the box contains 0. So inside the safe set the QP always has a (unique,
    strictly convex) solution. It can be infeasible only when some h < 0 (noise, delay) or
    with the moving rule (the other ellipse's motion may demand an evasion faster than the
    box allows). Then the nominal input is never used: a relaxed QP with slacks s >= 0 on the
    CBF rows (not on the box) and penalty 1e6 ||s||^2 + 1e3 sum(s) is solved (status
    "relaxed", `slack` = the largest row violation of the returned u); if that fails too,
    u = 0 (status "stopped").

    Fast path: if u_nominal meets every row (to 1e-12) it is returned exactly, without the
    solver. Otherwise piqp's interior-point answer is polished by an exact 2-D active-set
    step, so rows hold to 1e-7 (checked; a worse answer is treated as a solver failure).

    Raises ValueError for malformed or non-finite inputs, SolverError if piqp rejects its
    settings. Inputs are never mutated.
    """
    t0 = time.perf_counter()
    hx, hy = _xy(u_nominal, "u_nominal")
    if not (math.isfinite(hx) and math.isfinite(hy)):
        raise ValueError(f"u_nominal must be finite, got {[hx, hy]}")
    gx, gy, lo, hv, counts, box = _build_rows(
        point, neighbours, epsilon, obstacles, ellipses, gamma_formation, gamma_obstacle,
        gamma_group, power, u_box, ellipse_rates, obstacle_ellipses, field, gamma_field,
        field_margin,
    )  # fmt: skip
    ax, ay, al = _with_box(gx, gy, lo, box)
    status = "optimal"
    slack = 0.0
    iters = 0
    u: tuple[float, float] | None = None

    if _max_violation(ax, ay, al, hx, hy) <= FEAS_TOL:
        u = (hx, hy)  # u_hat feasible: it is the optimum, exactly
    else:
        if solver is None:
            s, st = _solve_qp(gx, gy, lo, box, hx, hy)
        else:
            s, st = solver.solve(gx, gy, lo, box, hx, hy)
        res = s.result  # one pybind11 copy of the result
        iters = int(res.info.iter)
        if st == piqp.PIQP_INVALID_SETTINGS:
            raise SolverError("piqp rejected its settings (PIQP_INVALID_SETTINGS)")
        if st == piqp.PIQP_SOLVED:
            x = res.x
            sx, sy = float(x[0]), float(x[1])
            u = _polish(ax, ay, al, sx, sy, hx, hy)
            if u is None and _max_violation(ax, ay, al, sx, sy) <= ACCEPT_TOL:
                u = (sx, sy)
        if u is None:
            # infeasible (or the solver failed): relax the CBF rows, never use u_hat
            s, st = _solve_relaxed(gx, gy, lo, box, hx, hy)
            iters += int(s.result.info.iter)
            if st == piqp.PIQP_SOLVED:
                x = s.result.x
                ux, uy = float(x[0]), float(x[1])
                if box is not None:  # the box is hard: clip solver round-off
                    ux = min(max(ux, -box), box)
                    uy = min(max(uy, -box), box)
                u = (ux, uy)
                status = "relaxed"
                slack = max(0.0, _max_violation(gx, gy, lo, ux, uy))
            else:
                u = (0.0, 0.0)
                status = "stopped"  # slack stays 0.0: nothing was relaxed

    ux, uy = u
    uarr = np.array([ux, uy])
    uarr.setflags(write=False)
    unom = np.array([hx, hy])
    unom.setflags(write=False)
    return SafeInput(
        uarr, status, slack, time.perf_counter() - t0, unom, iters, (ax, ay, al, hv, counts, box)
    )
