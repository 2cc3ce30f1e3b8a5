"""QP (12) on the rows of `build_rows`: min ||u - u_nominal||^2 s.t. the rows, solved with
piqp and polished by an exact 2-D active-set step; the relaxed and stopped fallbacks.

u, u_nominal: (2,) [m/s] world frame. The result is a frozen `SafeInput`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from dataclasses import field as dc_field
from functools import cached_property
from operator import is_
from typing import Any

import numpy as np
import piqp
from numpy.typing import ArrayLike, NDArray

from agents.cbf.params import CbfParams
from agents.cbf.rows import CbfRows, Label, max_violation, xy

FloatArray = NDArray[np.float64]

__all__ = ["CbfError", "QPWorkspace", "SafeInput", "solve"]

# Tolerances. FEAS_TOL: u_hat within this of every row is returned unchanged (fast path) and
# a polished/solved u must meet every row to ACCEPT_TOL.
FEAS_TOL = 1e-12
ACCEPT_TOL = 1e-7
# Rows whose line passes within this distance [m/s] of piqp's answer enter the exact polish.
POLISH_WINDOW = 1e-4
# Relaxed QP: penalty rho * sum(s^2) + lin * sum(s) on slacks s >= 0 of the CBF rows.
RELAX_RHO = 1e6
RELAX_LIN = 1e3
# A slack fixed for the next stage of the prioritised fallback is widened by this much,
# relative to its row's bound (room for the polish's exact candidates). The
# collision rows' is wider: fixed at their least slack, two opposing rows leave a sliver of
# that width, on which piqp's slacked solve of the next stage needs >= 1e-6 to converge.
SLACK_TOL = 1e-8
COLLISION_SLACK_TOL = 1e-6
# Band relaxation as one weighted solve (False) or a lexicographic pair of solves (True).
LEXICOGRAPHIC = False
_INF = math.inf


class CbfError(RuntimeError):
    """The QP solver returned something that cannot be used (never raised for mere
    infeasibility: that is status `relaxed` or `stopped`; never for bad input: ValueError).
    The safety filter's own error: a command line maps it to an exit code."""


@dataclass(frozen=True)
class SafeInput:
    """Result of `safe_input` / `solve`.

    u: (2,) [m/s] world frame, the input to apply (read-only array).
    status: "optimal" (QP (12) solved, or u_nominal already feasible), "relaxed" (QP
        infeasible; slacked QP solved, CBF rows may be violated by up to `slack`) or
        "stopped" (no usable solution; u = 0).
    slack: max violation of the CBF rows by u (0.0 unless relaxed) [units of the row].
        "relaxed" lets the band rows (formation_upper/lower) give way first, with every
        collision row (obstacle, group, field) kept hard; collision rows give way (as
        little as they can) only when they cannot all hold together: see slack_by_family.
    solve_time_s: wall time of the whole call [s] (row building + solve for `safe_input`).
    u_nominal: (2,) [m/s] copy of the nominal input (read-only array).
    iterations: piqp iterations (0 on the fast path).
    h: family -> (m,) values of the constraint functions at p (keys H_KEYS, read-only).
    active: labels (family, index) of rows active at u (|row residual| <= 1e-7), see
        `CbfRows.labels`, including ("box", k).
    rows: (G (m, 2), lower (m,), labels) of every row, box included, as `build_constraints`.
    cbf_rows: the `CbfRows` the input was computed from.

    slack_by_family: family (H_KEYS) -> the largest violation of its rows by u, for the
        families violated by more than 1e-7 ({} unless relaxed): the families that gave way.

    slack_by_family, h, active and rows are computed on first access from `cbf_rows` (they
    are off the per-tick hot path; most ticks never read them).
    """

    u: FloatArray
    status: str
    slack: float
    solve_time_s: float
    u_nominal: FloatArray
    iterations: int
    cbf_rows: CbfRows = dc_field(repr=False, compare=False)

    @classmethod
    def of(
        cls,
        u: FloatArray,
        status: str,
        slack: float,
        solve_time_s: float,
        u_nominal: FloatArray,
        iterations: int,
        cbf_rows: CbfRows,
    ) -> SafeInput:
        """The same as the constructor, at less than half the cost of a frozen dataclass's
        __init__ (seven object.__setattr__ calls): it runs once per tick per robot."""
        obj = object.__new__(cls)
        d = obj.__dict__
        d["u"] = u
        d["status"] = status
        d["slack"] = slack
        d["solve_time_s"] = solve_time_s
        d["u_nominal"] = u_nominal
        d["iterations"] = iterations
        d["cbf_rows"] = cbf_rows
        return obj

    @cached_property
    def slack_by_family(self) -> dict[str, float]:
        return (
            self.cbf_rows.violation_by_family(self.u, ACCEPT_TOL)
            if self.status == "relaxed" else {}
        )

    @cached_property
    def h(self) -> dict[str, FloatArray]:
        return self.cbf_rows.h_by_family()

    @cached_property
    def active(self) -> tuple[Label, ...]:
        return self.cbf_rows.active(self.u)

    @cached_property
    def rows(self) -> tuple[FloatArray, FloatArray, list[Label]]:
        return self.cbf_rows.matrices()


# --- piqp ---------------------------------------------------------------------------------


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
    rows: CbfRows, hx: float, hy: float
) -> tuple[FloatArray, FloatArray | None, FloatArray | None, FloatArray | None, FloatArray | None]:
    """(c, G, lower, x_lower, x_upper) of piqp's problem; the box as variable bounds."""
    c = np.array([-2.0 * hx, -2.0 * hy])
    xl = xu = None
    box = rows.box
    if box is not None:
        xl = np.array([-box, -box])
        xu = np.array([box, box])
    if not rows.lower:
        return c, None, None, xl, xu
    return c, np.array([rows.gx, rows.gy]).T, np.array(rows.lower), xl, xu  # G Fortran-ordered


def _solve_qp(rows: CbfRows, hx: float, hy: float) -> tuple[Any, Any]:
    """piqp on min ||u - u_hat||^2 s.t. the CBF rows, the box as bounds (a new solver)."""
    c, G, hl, xl, xu = _qp_data(rows, hx, hy)
    s = _new_solver()
    s.setup(_P2, c, None, None, G, hl, None, xl, xu)
    return s, s.solve()


class QPWorkspace:
    """Reusable piqp solver for one robot's safety filter (pass as `safe_input(solver=...)`
    or `solve(..., workspace)`).

    Keeps one `piqp.DenseSolver` and, when the next QP has the same number of CBF rows and
    the same box bound, refreshes its data with `update()` instead of allocating and
    setting up a new solver (piqp re-initialises its iterates on every solve, so answers do
    not depend on the previous problem). For `safe_input` it also keeps the last validated
    `CbfParams` with the arguments they came from (`params`), so a robot passing the same
    parameters every tick has them validated once. Holds no other state. Not thread-safe:
    one per robot (or per thread).
    """

    __slots__ = ("_key", "_params", "_power", "_raw", "_solver")

    def __init__(self) -> None:
        self._solver: Any = None
        self._key: tuple[int, float | None] | None = None
        self._raw: tuple[Any, ...] | None = None
        self._power: dict[str, Any] | None = None
        self._params: CbfParams | None = None

    def params(self, raw: tuple[Any, ...]) -> CbfParams:
        """CbfParams for safe_input's parameter arguments raw = (epsilon, gamma_formation,
        gamma_obstacle, gamma_group, gamma_field, power, u_box, field, field_margin).

        The kept ones when every argument is the very object of the last call (numbers and
        tuples cannot change; a dict power is also compared with a copy of its items), else
        new ones, validated (ValueError as CbfParams) and kept when they can be compared
        so (power a number or a dict, field None or a tuple)."""
        kept, params = self._raw, self._params
        if kept is not None and params is not None and all(map(is_, kept, raw)) and (
            self._power is None or raw[5] == self._power
        ):
            return params
        epsilon, gf, go, gg, gfd, power, u_box, field, margin = raw
        params = CbfParams(epsilon, (gf, go, gg, gfd), power, u_box, field, margin)
        cacheable = (type(power) in (int, float) or type(power) is dict) and (
            field is None or type(field) is tuple
        )
        self._raw = raw if cacheable else None
        self._power = dict(power) if cacheable and type(power) is dict else None
        self._params = params
        return params

    def solve(self, rows: CbfRows, hx: float, hy: float) -> tuple[Any, Any]:
        """piqp on the rows of `rows` and u_hat = (hx, hy) [m/s]: (solver, status)."""
        key = (len(rows.lower), rows.box)
        s = self._solver
        if s is not None and key == self._key and rows.lower:
            # same shape and same box: only the cost and the rows change
            s.update(
                c=np.array([-2.0 * hx, -2.0 * hy]),
                G=np.array([rows.gx, rows.gy]).T,
                h_l=np.array(rows.lower),
            )
        else:
            c, G, hl, xl, xu = _qp_data(rows, hx, hy)
            s = _new_solver()
            s.setup(_P2, c, None, None, G, hl, None, xl, xu)
            self._solver, self._key = s, key
        return s, s.solve()


def _solve_relaxed(
    g: tuple[list[float], list[float], list[float]], box: float | None, u_hat: tuple[float, float],
    soft: range, u_weight: float = 1.0, caps: list[float] | None = None,
) -> tuple[Any, Any]:
    """min u_weight ||u - u_hat||^2 + rho ||s||^2 + lin sum(s) over u (2,) [m/s] and s (k,)
    >= 0 s.t. G_i u + s_{i - soft.start} >= lower_i for the rows i in `soft`, G_j u >= lower_j
    (hard) for the other rows, the box hard. g = (gx, gy, lower) (m,) of the CBF rows.

    Always feasible when every row is soft (any u in the box, with large enough s); with
    hard rows piqp reports infeasibility as a status (not PIQP_SOLVED). caps: None or, per
    soft row, the largest slack it may take (CbfRows.caps): a capped row is hard beyond it,
    so the relaxation can then be infeasible too."""
    gx, gy, lower = g
    m, k = len(lower), len(soft)
    n = 2 + k
    idx = np.arange(2, n)
    P = np.zeros((n, n), order="F")
    P[0, 0] = P[1, 1] = 2.0 * u_weight
    P[idx, idx] = 2.0 * RELAX_RHO
    c = np.full(n, RELAX_LIN)
    c[0], c[1] = -2.0 * u_weight * u_hat[0], -2.0 * u_weight * u_hat[1]
    G = np.zeros((m, n), order="F")
    G[:, 0] = gx
    G[:, 1] = gy
    G[np.asarray(soft, dtype=np.intp), idx] = 1.0
    b = _INF if box is None else box
    xl = np.zeros(n)
    xl[0] = xl[1] = -b
    xu = np.full(n, _INF)
    xu[0] = xu[1] = b
    if caps is not None:
        xu[2:] = caps
    s = _new_solver()
    s.setup(P, c, None, None, G, np.array(lower, dtype=np.float64), None, xl, xu)
    return s, s.solve()


# --- answers ------------------------------------------------------------------------------


def _polish(
    rows: CbfRows, ux: float, uy: float, hx: float, hy: float, window: float = POLISH_WINDOW
) -> tuple[float, float] | None:
    """Exact 2-D active-set step from an interior-point answer (ux, uy).

    The optimum of min ||u - u_hat||^2 over the polygon is u_hat projected onto the boundary
    line of one active row, or the intersection of two. Rows near-active at the solver's
    answer contain the true active set, so the feasible candidate closest to u_hat among
    them is the exact optimum (no feasible point is closer to u_hat than the optimum).
    None if no candidate is feasible. window=inf: every row is a candidate, an exact
    enumeration independent of (ux, uy) (O(m^3), for the fallbacks only).
    """
    gx, gy, lo = rows.all_gx, rows.all_gy, rows.all_lower
    # near-active: the solver's answer is within POLISH_WINDOW [m/s] of the row's line
    # (geometric, so rows of any scale are treated alike; interior-point answers can be a
    # few 1e-6 off even with tight tolerances)
    w2 = window * window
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
        if max_violation(gx, gy, lo, cx, cy) > 1e-12 * (1.0 + abs(cx) + abs(cy)):
            continue
        best, best_d = (cx, cy), d
    return best


def _optimum(
    rows: CbfRows, hx: float, hy: float, workspace: QPWorkspace | None
) -> tuple[tuple[float, float] | None, int]:
    """QP (12) by piqp and the polish: (u or None if unusable, piqp iterations)."""
    if workspace is None:
        s, st = _solve_qp(rows, hx, hy)
    else:
        s, st = workspace.solve(rows, hx, hy)
    res = s.result  # one pybind11 copy of the result
    iters = int(res.info.iter)
    if st == piqp.PIQP_INVALID_SETTINGS:
        raise CbfError("piqp rejected its settings (PIQP_INVALID_SETTINGS)")
    u: tuple[float, float] | None = None
    if st == piqp.PIQP_SOLVED:
        x = res.x
        sx, sy = float(x[0]), float(x[1])
        u = _polish(rows, sx, sy, hx, hy)
        if u is None and rows.residual((sx, sy)) <= ACCEPT_TOL:
            u = (sx, sy)
    return u, iters


def _shifted(rows: CbfRows, lower: list[float]) -> CbfRows:
    """`rows` with the CBF rows' lower bounds replaced by `lower` (same length); box kept."""
    box = rows.box
    all_lower = lower if box is None else [*lower, -box, -box, -box, -box]
    return rows._replace(lower=lower, all_lower=all_lower)


def _fix_slack(rows: CbfRows, rng: range, x: Any, tol: float) -> CbfRows:
    """`rows` with the rows in rng lowered to what a solver's answer u = x[:2] (clipped to
    the box) meets, minus tol relative to the bound: the slack is taken from u itself, not
    from the solver's slack variables (accurate only to its tolerance), so that u meets the
    fixed rows by construction and the next stage, which keeps them hard, is feasible."""
    ux, uy = float(x[0]), float(x[1])
    box = rows.box
    if box is not None:
        ux = min(max(ux, -box), box)
        uy = min(max(uy, -box), box)
    lo = list(rows.lower)
    gx, gy = rows.gx, rows.gy
    for i in rng:
        lo[i] = min(lo[i], gx[i] * ux + gy[i] * uy) - tol * (1.0 + abs(lo[i]))
    return _shifted(rows, lo)


def _band_first(
    rows: CbfRows, hx: float, hy: float, lexicographic: bool = LEXICOGRAPHIC
) -> tuple[tuple[float, float] | None, int]:
    """Band rows (formation upper/lower) soft, each within its cap (CbfRows.caps: never
    closer than the bodies allow), collision rows and box hard: (u or None when
    the collision rows cannot hold or a solve failed, piqp iterations).

    One slacked piqp solve, weighted (default): min ||u - u_hat||^2 + rho ||s||^2 + lin
    sum s, or lexicographic: the least band slack rho ||s||^2 + lin sum s alone; then the
    band rows are fixed at what its u meets and u_hat is projected exactly (enumeration;
    piqp on the fixed rows if that finds nothing)."""
    nb = 2 * rows.counts[0]
    if nb == 0:
        return None, 0  # no band row to give way: QP (12) itself has already failed
    s, st = _solve_relaxed(
        (rows.gx, rows.gy, rows.lower), rows.box, (hx, hy), range(nb),
        0.0 if lexicographic else 1.0, rows.caps,
    )
    res = s.result
    iters = int(res.info.iter)
    if st != piqp.PIQP_SOLVED:
        return None, iters
    x = res.x
    fixed = _fix_slack(rows, range(nb), x, SLACK_TOL)
    # exact enumeration: piqp's u can be 1e-3 off when the slacks dominate the objective
    u = _polish(fixed, 0.0, 0.0, hx, hy, _INF)
    if u is None:
        u, more = _optimum(fixed, hx, hy, None)
        iters += more
    return u, iters


def _collision_first(rows: CbfRows, hx: float, hy: float) -> tuple[tuple[float, float] | None, int]:
    """The collision rows cannot all hold: their least slack (band rows left out, weight
    rho against ||u - u_hat||^2), then those rows fixed at it and QP (12) on the result,
    or `_band_first` if the band cannot hold then either, so a collision row never gives
    way for a band row. With a band floor (CbfRows.caps) the floor's rows stay hard here:
    two neighbours' bodies weigh as much as any collision. (u or None, iterations)."""
    nb, m = 2 * rows.counts[0], len(rows.lower)
    if m == nb:
        return None, 0
    gx, gy, lo = rows.gx[nb:], rows.gy[nb:], rows.lower[nb:]
    hard = 0
    if rows.caps is not None:  # the lower rows relaxed to their floor, first and hard
        low = range(nb // 2, nb)
        gx = [rows.gx[i] for i in low] + gx
        gy = [rows.gy[i] for i in low] + gy
        lo = [rows.lower[i] - rows.caps[i] for i in low] + lo
        hard = len(low)
    s, st = _solve_relaxed((gx, gy, lo), rows.box, (hx, hy), range(hard, hard + m - nb))
    res = s.result
    iters = int(res.info.iter)
    if st != piqp.PIQP_SOLVED:
        return None, iters
    fixed = _fix_slack(rows, range(nb, m), res.x, COLLISION_SLACK_TOL)
    u = _polish(fixed, 0.0, 0.0, hx, hy, _INF)  # the band may hold once collision gives
    if u is None and nb:
        u, more = _band_first(fixed, hx, hy)
        iters += more
    if u is None:
        # the fixed collision rows can leave a sliver (a corner of the box) in which piqp
        # stalls on the band's slacks: this solve's own u meets them by construction
        # (_fix_slack), with the band rows relaxed as far as they are; better than u = 0
        box = _INF if rows.box is None else rows.box
        u = (min(max(float(res.x[0]), -box), box), min(max(float(res.x[1]), -box), box))
    return u, iters


def _fallback(rows: CbfRows, hx: float, hy: float) -> tuple[tuple[float, float], str, float, int]:
    """Infeasible (or the solver failed): relax in priority order, never use u_hat.

    First the band rows take the slack with every collision row hard; only if the
    collision rows cannot hold together (with the box) do they take the least slack they
    need, the band rows the rest; if that fails too, u = 0. Returns (u, status "relaxed" or
    "stopped", slack = the largest CBF-row violation of u, piqp iterations)."""
    u, iters = _band_first(rows, hx, hy)
    if u is None and rows.counts[0]:
        # piqp can stall on the weighted form when band slacks are large (hundreds of h/s):
        # the lexicographic pair is scaled differently (measured: it solves those cases)
        u, more = _band_first(rows, hx, hy, not LEXICOGRAPHIC)
        iters += more
    if u is None:
        u, more = _collision_first(rows, hx, hy)
        iters += more
    if u is None:
        return (0.0, 0.0), "stopped", 0.0, iters  # slack 0.0: nothing was relaxed
    ux, uy = u
    box = rows.box
    if box is not None:  # the box is hard: clip solver round-off
        ux = min(max(ux, -box), box)
        uy = min(max(uy, -box), box)
    slack = max(0.0, max_violation(rows.gx, rows.gy, rows.lower, ux, uy))
    return (ux, uy), "relaxed", slack, iters


def solve_from(
    rows: CbfRows, hx: float, hy: float, workspace: QPWorkspace | None, t0: float
) -> SafeInput:
    """`solve` for a checked u_hat = (hx, hy) [m/s]; solve_time_s counts from t0
    (time.perf_counter) so that `safe_input` can include building the rows."""
    status = "optimal"
    slack = 0.0
    iters = 0
    u: tuple[float, float] | None
    if max_violation(rows.all_gx, rows.all_gy, rows.all_lower, hx, hy) <= FEAS_TOL:
        u = (hx, hy)  # u_hat feasible: it is the optimum, exactly
    else:
        u, iters = _optimum(rows, hx, hy, workspace)
        if u is None:
            u, status, slack, more = _fallback(rows, hx, hy)
            iters += more
    unom = np.array([hx, hy])
    unom.setflags(write=False)
    if u == (hx, hy):
        uarr = unom  # read-only, so u and u_nominal can share one array (the fast path)
    else:
        uarr = np.array(u)
        uarr.setflags(write=False)
    return SafeInput.of(uarr, status, slack, time.perf_counter() - t0, unom, iters, rows)


def nominal(u_nominal: ArrayLike) -> tuple[float, float]:
    """(hx, hy) from a finite (2,) nominal input [m/s], ValueError otherwise."""
    hx, hy = xy(u_nominal, "u_nominal")
    if not (math.isfinite(hx) and math.isfinite(hy)):
        raise ValueError(f"u_nominal must be finite, got {[hx, hy]}")
    return hx, hy


def solve(rows: CbfRows, u_nominal: ArrayLike, workspace: QPWorkspace | None = None) -> SafeInput:
    """QP (12) on `rows`: u = argmin ||u - u_nominal||^2 s.t. every row (see `safe_input`
    for the fast path, the polish and the relaxed / stopped fallbacks).

    rows: from `build_rows`. u_nominal: (2,) [m/s] world frame. workspace: an optional
    `QPWorkspace` reused across calls (same answers, less set-up). solve_time_s is the time
    of this call. Raises ValueError for a malformed u_nominal, CbfError if piqp rejects its
    settings."""
    t0 = time.perf_counter()
    hx, hy = nominal(u_nominal)
    return solve_from(rows, hx, hy, workspace, t0)
