"""The rows of QP (12) for one robot and one tick: `CbfScene` (what the robot sees) and
`CbfParams` (how it reacts) -> `CbfRows` (rows (8)-(11), field and box rows, labels).

Every row reads gx u_x + gy u_y >= lower with lower = -beta(h) (class-K beta, families
FAMILIES); with the `moving` rule an ellipse row's lower bound also subtracts
dh/dc . c_dot + dh/dtheta . theta_dot. Positions: world frame [m]; u [m/s].

Rows are kept as plain-float lists: for 2-D rows the Python float arithmetic is several
times cheaper than building small numpy arrays per row (this is the per-tick hot path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.cbf.params import CbfParams
from fleet.geometry import ellipse_terms

FloatArray = NDArray[np.float64]
Label = tuple[str, int]
Lists = tuple[list[float], list[float], list[float], list[float]]  # gx, gy, lower, h

__all__ = ["ACTIVE_TOL", "H_KEYS", "CbfRows", "CbfScene", "Label", "build_rows", "class_k",
           "recover", "row_lower_bounds"]

# Keys of `CbfRows.h_by_family` / `SafeInput.h`, in row order.
H_KEYS = ("formation_upper", "formation_lower", "obstacle", "group", "field")
# A row is active at u when |lower - G u| <= ACTIVE_TOL.
ACTIVE_TOL = 1e-7
_INF = math.inf
# Gradients of the four field-boundary functions, in row order.
BOX_GRADIENTS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))


def xy(v: Any, name: str) -> tuple[float, float]:
    """(x, y) floats from a 2-vector, ValueError with the argument's name otherwise."""
    try:
        if len(v) != 2:
            raise ValueError
        x, y = float(v[0]), float(v[1])
    except (TypeError, ValueError, IndexError):
        shape = np.shape(v) if not isinstance(v, str) else "str"
        raise ValueError(f"{name} must be a 2-vector [x, y], got shape {shape}") from None
    return x, y


def row_lower_bounds(hs: Sequence[float], gamma: float, power: float) -> list[float]:
    """-beta(h) for each h: the lower bounds of the rows grad h . u >= -beta(h), with the
    extended class-K function beta(h) = gamma * sign(h) * |h|**power (see `class_k`).

    One call per family keeps the per-tick row builder cheap (no call per row)."""
    # plain loops: a comprehension costs a function object per call on Python 3.11, and
    # this runs for every family, every tick, every robot; -gamma * h... == -(gamma * h...)
    # bit for bit (negation is exact)
    g = -gamma
    out: list[float] = []
    if power == 3:  # exact and fast for the paper's choice
        for h in hs:
            out.append(g * h * h * h)
    elif power == 1:
        for h in hs:
            out.append(g * h)
    else:
        for h in hs:
            out.append(g * math.copysign(abs(h) ** power, h))
    return out


def recover(lower: list[float], hs: Sequence[float], start: int, slope: float | None) -> None:
    """Raise lower[start + i] to -slope * hs[i] where h < 0 (in place, on the row builder's
    own list): beta(h) = min(gamma h^p, slope h) for negative h, at least linear recovery."""
    if slope is None:
        return
    for i, h in enumerate(hs):
        if h < 0.0:
            v = -slope * h
            if v > lower[start + i]:
                lower[start + i] = v


def class_k(h: float, gamma: float, power: float = 3) -> float:
    """Extended class-K function beta(h) = gamma * sign(h) * |h|**power.

    gamma > 0, power > 0. For odd integer powers this equals gamma * h**power (the paper's
    1000 h^3); the sign form makes it strictly increasing with beta(0) = 0 for any power,
    so beta(h) >= 0 exactly when h >= 0. (Negation is exact, so this is bit for bit the
    gamma h^3 of the formula.)"""
    return -row_lower_bounds((h,), gamma, power)[0]


class CbfScene(NamedTuple):
    """What one robot sees at one tick (checked when the rows are built, with errors naming
    the entry, e.g. ValueError "neighbours[1] point must be a 2-vector").

    point: (2,) [m] this robot's look-ahead point p_i.
    neighbours: (neighbour_point (2,) [m], desired_distance [m] > epsilon) per formation edge.
    obstacles: (centre (2,) [m], radius [m] > 0) circles, eq. (6).
    ellipses: (centre (2,) [m], a [m], b [m], theta [rad]) of other groups, eq. (7).
    ellipse_rates: None (paper's rule: ellipses static) or, aligned with ellipses,
        (centre_velocity (2,) [m/s], theta_rate [rad/s]): the `moving` rule.
    obstacle_ellipses: static elliptic obstacles (centre, a, b, theta), family obstacle.
    neighbour_velocities: None (paper: neighbours stand still) or, aligned with
        neighbours, each neighbour's reported point velocity (2,) [m/s]: the "shared"
        formation rows, dh/dt = grad_i h . u_i + grad_j h . v_j >= -beta(h).
    """

    point: ArrayLike
    neighbours: Sequence[tuple[ArrayLike, float]] = ()
    obstacles: Sequence[tuple[ArrayLike, float]] = ()
    ellipses: Sequence[tuple[ArrayLike, float, float, float]] = ()
    ellipse_rates: Sequence[tuple[ArrayLike, float]] | None = None
    obstacle_ellipses: Sequence[tuple[ArrayLike, float, float, float]] = ()
    neighbour_velocities: Sequence[ArrayLike] | None = None


def max_violation(
    gx: list[float], gy: list[float], lo: list[float], ux: float, uy: float
) -> float:
    """max_i (lower_i - G_i u): > 0 when some row is violated (-inf with no rows)."""
    worst = -_INF
    for ax, ay, b in zip(gx, gy, lo, strict=True):
        v = b - (ax * ux + ay * uy)
        if v > worst:
            worst = v
    return worst


class CbfRows(NamedTuple):
    """The rows of QP (12), built by `build_rows` (immutable by convention: the lists are
    owned by this object and never changed after it is built).

    gx, gy, lower: the CBF rows gx u_x + gy u_y >= lower (box excluded), in label order.
    h: the value of h for each CBF row (same order) [units of the family].
    counts: (neighbours, obstacles incl. obstacle ellipses, group ellipses, field rows);
        there are 2 formation rows per neighbour.
    box: the input bound |u_x|, |u_y| <= box [m/s], or None.
    all_gx, all_gy, all_lower: every row, the 4 box rows last (u_x >= -box, -u_x >= -box,
        u_y >= -box, -u_y >= -box) when there is a box.
    caps: None, or (2 per neighbour,) the largest slack [units of h / s] a relaxation may
        give each band row: inf for the upper rows; for the lower rows, the slack at which
        the row becomes that of CbfParams.band_floor (the bodies touch).
    """

    gx: list[float]
    gy: list[float]
    lower: list[float]
    h: list[float]
    counts: tuple[int, int, int, int]
    box: float | None
    all_gx: list[float]
    all_gy: list[float]
    all_lower: list[float]
    # the most slack a relaxation may give each band row (upper rows inf, lower rows the
    # slack that reaches CbfParams.band_floor), or None (no floor: the paper)
    caps: list[float] | None = None

    @property
    def labels(self) -> list[Label]:
        """(family, index) of every row, box included, in row order: formation_upper (one
        per neighbour), formation_lower (one per neighbour), obstacle (circles, then
        obstacle ellipses), group (one per ellipse), field (4), box (4 if there is a box)."""
        n_nb, n_ob, n_el, n_fd = self.counts
        out: list[Label] = [("formation_upper", j) for j in range(n_nb)]
        out += [("formation_lower", j) for j in range(n_nb)]
        out += [("obstacle", j) for j in range(n_ob)]
        out += [("group", j) for j in range(n_el)]
        out += [("field", j) for j in range(n_fd)]
        if self.box is not None:
            out += [("box", k) for k in range(4)]
        return out

    def matrices(self) -> tuple[FloatArray, FloatArray, list[Label]]:
        """(G (m, 2) [units of h / m], lower (m,) [units of h / s], labels) of every row."""
        n = len(self.all_lower)
        G = np.array([self.all_gx, self.all_gy], dtype=np.float64).T.reshape(n, 2)
        return np.ascontiguousarray(G), np.array(self.all_lower, dtype=np.float64), self.labels

    def h_by_family(self) -> dict[str, FloatArray]:
        """Family (H_KEYS) -> (k,) values of h at the point (read-only views of one array)."""
        harr = np.array(self.h, dtype=np.float64)
        harr.setflags(write=False)
        n_nb, n_ob, n_el, n_fd = self.counts
        e1, e2 = n_nb, 2 * n_nb
        e3, e4 = e2 + n_ob, e2 + n_ob + n_el
        return {
            "formation_upper": harr[:e1],
            "formation_lower": harr[e1:e2],
            "obstacle": harr[e2:e3],
            "group": harr[e3:e4],
            "field": harr[e4 : e4 + n_fd],
        }

    def violation_by_family(self, u: ArrayLike, tol: float = 0.0) -> dict[str, float]:
        """Family (H_KEYS order) -> largest violation max_i (lower_i - G_i u) of its rows at
        u (2,) [m/s] [units of the family's rows], for the families violated by more than
        tol (box excluded: it is always hard)."""
        ux, uy = xy(u, "u")
        n_nb, n_ob, n_el, n_fd = self.counts
        e4 = 2 * n_nb + n_ob + n_el
        ends = (n_nb, 2 * n_nb, 2 * n_nb + n_ob, e4, e4 + n_fd)
        out: dict[str, float] = {}
        start = 0
        for fam, end in zip(H_KEYS, ends, strict=True):
            v = max_violation(self.gx[start:end], self.gy[start:end], self.lower[start:end], ux, uy)
            if v > tol:
                out[fam] = v
            start = end
        return out

    def residual(self, u: ArrayLike) -> float:
        """max_i (lower_i - G_i u) over every row, box included, for u (2,) [m/s]: > 0 when
        u violates a row; -inf when there are no rows."""
        ux, uy = xy(u, "u")
        return max_violation(self.all_gx, self.all_gy, self.all_lower, ux, uy)

    def active(self, u: ArrayLike, tol: float = ACTIVE_TOL) -> tuple[Label, ...]:
        """Labels of the rows with |lower_i - G_i u| <= tol at u (2,) [m/s]."""
        ux, uy = xy(u, "u")
        rows = zip(self.all_gx, self.all_gy, self.all_lower, strict=True)
        idx = [i for i, (a1, a2, b) in enumerate(rows) if abs(a1 * ux + a2 * uy - b) <= tol]
        if not idx:
            return ()
        labels = self.labels
        return tuple(labels[i] for i in idx)


# --- building -----------------------------------------------------------------------------


def _ellipse_args(el: Any, name: str, index: int) -> tuple[float, float, float, float, float]:
    """(cx, cy, a, b, theta) of entry `index` of the ellipse list `name`, checked."""
    try:
        c, a, b, th = el
    except (TypeError, ValueError):
        raise ValueError(f"{name}[{index}] must be (centre (2,), a, b, theta)") from None
    try:  # inline `xy`, as for neighbours
        if len(c) != 2:
            raise ValueError
        cx, cy = float(c[0]), float(c[1])
    except (TypeError, ValueError, IndexError):
        cx, cy = xy(c, f"{name}[{index}] centre")
    a, b, th = float(a), float(b), float(th)
    if not (a > 0.0 and b > 0.0 and math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}[{index}] semi-axes must be finite and > 0, got a={a!r}, b={b!r}")
    return cx, cy, a, b, th


def _obstacle_rows(
    px: float, py: float, scene: CbfScene, params: CbfParams, out: Lists
) -> int:
    """(10): circles, then static ellipses, both family "obstacle". Returns the count."""
    gx, gy, lo, hv = out
    n0 = len(hv)
    circles: Sequence[Any] = scene.obstacles
    for s, ob in enumerate(circles):
        try:
            c, rad = ob
        except (TypeError, ValueError):
            raise ValueError(f"obstacles[{s}] must be (centre (2,), radius)") from None
        try:  # inline `xy`, as for neighbours
            if len(c) != 2:
                raise ValueError
            cx, cy = float(c[0]), float(c[1])
        except (TypeError, ValueError, IndexError):
            cx, cy = xy(c, f"obstacles[{s}] centre")
        R = float(rad)
        if not (R > 0.0 and math.isfinite(R)):
            raise ValueError(f"obstacles[{s}] radius must be finite and > 0, got {rad!r}")
        # (6) h = ||p - c||^2 - R^2, gradient 2 (p - c)
        dx, dy = px - cx, py - cy
        hv.append(dx * dx + dy * dy - R * R)
        gx.append(2.0 * dx)
        gy.append(2.0 * dy)
    for s, el in enumerate(scene.obstacle_ellipses):
        cx, cy, a, b, th = _ellipse_args(el, "obstacle_ellipses", s)
        h, ex, ey, _ = ellipse_terms(px, py, cx, cy, a, b, th)
        hv.append(h)
        gx.append(ex)
        gy.append(ey)
    n = len(hv) - n0
    if n:
        lo += row_lower_bounds(hv[n0:], params.gamma[1], params.power[1])
        recover(lo, hv[n0:], n0, params.neg_slope)
    return n


def _group_rows(px: float, py: float, scene: CbfScene, params: CbfParams, out: Lists) -> int:
    """(11): other groups' ellipses; the `moving` rule adds the ellipse's own motion."""
    gx, gy, lo, hv = out
    ellipses, rates = scene.ellipses, scene.ellipse_rates
    if rates is not None and len(rates) != len(ellipses):
        raise ValueError(
            f"ellipse_rates has {len(rates)} entries but ellipses has {len(ellipses)}"
        )
    n0 = len(hv)
    dth: list[float] = []
    for m, el in enumerate(ellipses):
        cx, cy, a, b, th = _ellipse_args(el, "ellipses", m)
        h, ex, ey, eth = ellipse_terms(px, py, cx, cy, a, b, th)
        hv.append(h)
        gx.append(ex)
        gy.append(ey)
        dth.append(eth)
    low = row_lower_bounds(hv[n0:], params.gamma[2], params.power[2])
    if rates is not None:
        for m, (ex, ey, eth) in enumerate(zip(gx[n0:], gy[n0:], dth, strict=True)):
            try:
                cv, thr = rates[m]
            except (TypeError, ValueError):
                raise ValueError(
                    f"ellipse_rates[{m}] must be (centre_velocity (2,), theta_rate)"
                ) from None
            vx, vy = xy(cv, f"ellipse_rates[{m}] centre_velocity")
            # dh/dt = grad_p h . u + dh/dc . c_dot + dh/dtheta theta_dot, dh/dc = -grad_p h
            low[m] -= -(ex * vx + ey * vy) + eth * float(thr)
    lo += low
    recover(lo, hv[n0:], n0, params.neg_slope)
    return len(dth)


def _field_rows(px: float, py: float, params: CbfParams, out: Lists) -> int:
    """The four field-boundary rows (family "field"), none without a field."""
    if params.field is None:
        return 0
    gx, gy, lo, hv = out
    xmin, xmax, ymin, ymax = params.field
    mg = params.field_margin
    # x - xmin', xmax' - x, y - ymin', ymax' - y with the bounds shrunk by the margin
    hs = (px - xmin - mg, xmax - mg - px, py - ymin - mg, ymax - mg - py)
    for h, (ax, ay) in zip(hs, BOX_GRADIENTS, strict=True):
        hv.append(h)
        gx.append(ax)
        gy.append(ay)
    n0 = len(lo)
    lo += row_lower_bounds(hs, params.gamma[3], params.power[3])
    recover(lo, hs, n0, params.neg_slope)
    return 4


def _neighbour_motion(vels: Sequence[Any], gx: list[float], gy: list[float],
                     lo: list[float]) -> None:
    """Shared formation rows: dh/dp_j = -grad_i h, so the neighbour's velocity v_j moves
    each band row's bound by grad_i h . v_j (upper row j, then lower row j)."""
    n = len(gx) // 2
    if len(vels) != n:
        raise ValueError(f"neighbour_velocities has {len(vels)} entries but neighbours has {n}")
    for j, v in enumerate(vels):
        vx, vy = xy(v, f"neighbour_velocities[{j}]")
        for r in (j, j + n):
            lo[r] += gx[r] * vx + gy[r] * vy


def _band_caps(hl: list[float], lo: list[float], neighbours: Sequence[Any],
               params: CbfParams) -> list[float]:
    """CbfRows.caps: per band row (upper rows, then lower rows) the largest slack a
    relaxation may give it. The floor's row, h_b = ||p - p_j||^2 - band_floor^2, has the
    lower row's gradient, so the lower row relaxed by s is the floor's row exactly when s
    = beta(h_b) - beta(h_l) (>= 0 while band_floor <= d - epsilon; 0 when the floor is the
    tighter one: the lower row stays hard). hl: the lower rows' h [m^2]; lo: the band rows'
    bounds before the neighbours' motion (it shifts both rows alike)."""
    n = len(hl)
    f2 = float(params.band_floor or 0.0) ** 2
    eps = params.epsilon
    hb: list[float] = []
    for j, h in enumerate(hl):
        d = float(neighbours[j][1])
        hb.append(h + (d - eps) ** 2 - f2)  # ||p - p_j||^2 - floor^2
    lb = row_lower_bounds(hb, params.gamma[0], params.power[0])
    recover(lb, hb, 0, params.neg_slope)
    return [_INF] * n + [max(0.0, lo[n + j] - lb[j]) for j in range(n)]


def _floor_inactive(gx: list[float], gy: list[float], lo: list[float], box: float) -> None:
    """Raise, in place, every lower bound that lies far below the least value its row's
    G u takes anywhere in the box |u_x|, |u_y| <= box [m/s] to a floor still below that
    least value: such a row is inactive in the whole box either way, so the feasible set
    and every answer are unchanged, but piqp gets well-scaled data. A far obstacle's row
    has a bound of -gamma h^3 (about -6e10 at h = 387 m^2 with gamma 1000): piqp then
    failed on feasible QPs, every fallback too, and a group stood still ("stopped", u = 0)
    for a whole run (random scenario 0 of seed 1, measured)."""
    for i, b in enumerate(lo):
        floor = -2.0 * (abs(gx[i]) + abs(gy[i])) * box - 1.0
        if b < floor:
            lo[i] = floor


def build_rows(params: CbfParams, scene: CbfScene) -> CbfRows:
    """The rows of QP (12) for `scene` under `params`, in label order (`CbfRows.labels`).

    Raises ValueError for a malformed or non-finite scene, naming the entry."""
    px, py = xy(scene.point, "point")
    gx: list[float] = []
    gy: list[float] = []
    lo: list[float] = []
    hv: list[float] = []
    # (8) then (9): every neighbour gives an upper and a lower row (inline, the common
    # family: a call per family is measurable on this per-tick path)
    eps = params.epsilon
    neighbours: Sequence[Any] = scene.neighbours
    hl: list[float] = []
    lgx: list[float] = []
    lgy: list[float] = []
    for j, nb in enumerate(neighbours):
        try:
            q, dist = nb
        except (TypeError, ValueError):
            raise ValueError(
                f"neighbours[{j}] must be (neighbour_point (2,), desired_distance)"
            ) from None
        try:  # inline `xy` (one call less per entry): the message is built on error only
            if len(q) != 2:
                raise ValueError
            qx, qy = float(q[0]), float(q[1])
        except (TypeError, ValueError, IndexError):
            qx, qy = xy(q, f"neighbours[{j}] point")
        d = float(dist)
        if not (d > eps and math.isfinite(d)):
            raise ValueError(
                f"neighbours[{j}] desired distance must be finite and > epsilon={eps}, got {dist!r}"
            )
        # (4) h = (d + eps)^2 - ||p - p_j||^2, (5) h = ||p - p_j||^2 - (d - eps)^2;
        # gradients -2 (p - p_j) and 2 (p - p_j)
        dx, dy = px - qx, py - qy
        d2 = dx * dx + dy * dy
        hv.append((d + eps) ** 2 - d2)
        gx.append(-2.0 * dx)
        gy.append(-2.0 * dy)
        hl.append(d2 - (d - eps) ** 2)
        lgx.append(2.0 * dx)
        lgy.append(2.0 * dy)
    caps = None
    if hl:
        gx += lgx
        gy += lgy
        hv += hl
        lo += row_lower_bounds(hv, params.gamma[0], params.power[0])
        recover(lo, hv, 0, params.neg_slope)
        if params.band_floor is not None:
            caps = _band_caps(hl, lo, neighbours, params)
        if scene.neighbour_velocities is not None:
            _neighbour_motion(scene.neighbour_velocities, gx, gy, lo)
    out: Lists = (gx, gy, lo, hv)
    # (a family with no entry costs no call)
    counts = (
        len(hl),
        _obstacle_rows(px, py, scene, params, out)
        if len(scene.obstacles) or len(scene.obstacle_ellipses) else 0,
        _group_rows(px, py, scene, params, out)
        if len(scene.ellipses) or scene.ellipse_rates is not None else 0,
        _field_rows(px, py, params, out) if params.field is not None else 0,
    )
    # one cheap finiteness check: a non-finite input poisons h (gradients are built from the
    # same differences) or the right-hand sides
    if not math.isfinite(sum(lo) + sum(hv)):
        raise ValueError("non-finite constraint row (check point, neighbours and obstacles)")
    box = params.u_box
    if box is not None:
        _floor_inactive(gx, gy, lo, box)
    # tuple.__new__ directly: NamedTuple's generated __new__ is one more Python call per tick
    if box is None:
        return tuple.__new__(CbfRows, (gx, gy, lo, hv, counts, None, gx, gy, lo, caps))
    return tuple.__new__(CbfRows, (
        gx, gy, lo, hv, counts, box,
        [*gx, 1.0, -1.0, 0.0, 0.0], [*gy, 0.0, 0.0, 1.0, -1.0], [*lo, -box, -box, -box, -box],
        caps,
    ))  # fmt: skip
