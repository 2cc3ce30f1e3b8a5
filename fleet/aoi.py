"""Area of interest for the leaders' ellipses (issue 24): the plane cut into square cells,
each leader publishing its ellipse into the cell of its centre and subscribing to the 3 x 3
cells around its own, so that a leader hears the groups near it and not the far ones.

Pure: plain floats and tuples in, result objects out; numpy only for the vectorised
`cells_of`. The derivation of the numbers from a scenario lives in
`fleet.scenario.aoi`; the proof that no group within reach of a CBF row is missed is in
docs/DESIGN.md, "Ellipses by area of interest".

Frames: world frame [m]. A cell (ix, iy) is the half-open square
[x0 + ix L, x0 + (ix + 1) L) x [y0 + iy L, y0 + (iy + 1) L) of the grid with origin
(x0, y0) and side L = `cell_m`. Its *extended* square is the closed square grown by the
hysteresis width w on every side: a leader keeps its cell while its centre stays in the
extended square (`sticky_cell`), so a centre jittering about an edge re-declares nothing.

Why 3 x 3 is enough (DESIGN has the full argument): if the sticky cells of two centres
differ by 2 or more on an axis, the centres are more than L - 2 w apart on that axis. With
L >= R + 2 w (`cell_size_m`), every pair of centres within R of each other (R: the reach
of a row plus the distance a receiver moves while its subscription is stale) has sticky
cells at most 1 apart on each axis, whatever each one's hysteresis history.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Cell = tuple[int, int]

__all__ = [
    "AreaGrid",
    "AreaTracker",
    "AreaUpdate",
    "Cell",
    "cell_of",
    "cell_size_m",
    "cells_of",
    "closing_m",
    "hold_ticks",
    "neighbourhood",
    "row_reach_m",
    "sticky_cell",
]

# q beyond which `row_reach_m` gives up: a row that is not slack by then never is
_Q_CAP = 1e12
_BISECTIONS = 200


def _finite(name: str, value: float, low: float = 0.0, strict: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v > low if strict else v >= low)
    if not ok:
        rel = ">" if strict else ">="
        raise ValueError(f"{name} must be a finite number {rel} {low}, got {value!r}")
    return v


@dataclass(frozen=True)
class AreaGrid:
    """The cells: origin (x0, y0) [m], side cell_m [m] (> 0), hysteresis width
    hysteresis_m [m] (>= 0, < cell_m / 2: the extended squares of cells two apart must
    not touch). ValueError naming the field otherwise."""

    origin: tuple[float, float]
    cell_m: float
    hysteresis_m: float

    def __post_init__(self) -> None:
        x0, y0 = self.origin
        _finite("origin x", x0, -math.inf)
        _finite("origin y", y0, -math.inf)
        side = _finite("cell_m", self.cell_m, strict=True)
        w = _finite("hysteresis_m", self.hysteresis_m)
        if not w < 0.5 * side:
            raise ValueError(f"hysteresis_m = {w} must be < cell_m / 2 = {0.5 * side}")

    def extended(self, cell: Cell) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) [m] of `cell`'s extended square (closed)."""
        x0, y0 = self.origin
        side, w = self.cell_m, self.hysteresis_m
        ix, iy = cell
        return (x0 + ix * side - w, x0 + (ix + 1) * side + w,
                y0 + iy * side - w, y0 + (iy + 1) * side + w)


def cell_of(grid: AreaGrid, point: tuple[float, float]) -> Cell:
    """The cell (ix, iy) holding point (2,) [m] (half-open squares: a point on an edge
    belongs to the cell above / to the right). ValueError for a non-finite point."""
    x = _finite("point x", point[0], -math.inf)
    y = _finite("point y", point[1], -math.inf)
    x0, y0 = grid.origin
    return (math.floor((x - x0) / grid.cell_m), math.floor((y - y0) / grid.cell_m))


def cells_of(grid: AreaGrid, points: ArrayLike) -> NDArray[np.int64]:
    """`cell_of` for many points at once: points (N, 2) [m] -> (N, 2) int64 cells
    (no hysteresis). ValueError for a non-finite or badly shaped input."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must be finite")
    origin = np.asarray(grid.origin, dtype=np.float64)
    return np.floor((p - origin) / grid.cell_m).astype(np.int64)


def sticky_cell(grid: AreaGrid, previous: Cell | None, point: tuple[float, float]) -> Cell:
    """The cell a leader whose centre is `point` (2,) [m] keys on, given the cell it keyed
    on before (None: none yet): `previous` while the point is inside its extended square,
    else the point's own cell. The result's extended square always contains the point."""
    if previous is not None:
        xmin, xmax, ymin, ymax = grid.extended(previous)
        x, y = float(point[0]), float(point[1])
        if xmin <= x <= xmax and ymin <= y <= ymax:
            return previous
    return cell_of(grid, point)


def neighbourhood(cell: Cell) -> tuple[Cell, ...]:
    """The 9 cells a leader in `cell` subscribes to: the cell and its 8 neighbours, row by
    row from (ix - 1, iy - 1)."""
    ix, iy = cell
    return tuple((ix + dx, iy + dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1))


def hold_ticks(latency_s: float, period_s: float) -> int:
    """How many ticks [-] a cell stays subscribed after it stopped being wanted
    (make-before-break): ceil(2 latency / period). A subscription declared at tick j is in
    force at the router within latency_s [s]; the message it must catch is routed up to
    latency_s after its publication (docs/DESIGN.md, "Ellipses by area of interest")."""
    lat = _finite("latency_s", latency_s)
    dt = _finite("period_s", period_s, strict=True)
    return max(0, math.ceil(2.0 * lat / dt - 1e-9))


def closing_m(speed_m_s: float, latency_s: float, period_s: float) -> float:
    """How far [m] a receiver's centre moves, at speed_m_s [m/s], from the earliest tick
    whose neighbourhood a message may still depend on to the last tick that uses the
    message: s (2 latency + period). A message of tick k is routed within latency_s of
    t_k, against subscriptions declared up to latency_s before that and one period of
    tick rounding; it is used until it is latency_s old (docs/DESIGN.md, "Ellipses by area
    of interest")."""
    return _finite("speed_m_s", speed_m_s) * (2.0 * _finite("latency_s", latency_s)
                                              + _finite("period_s", period_s, strict=True))


def ellipse_needed(own_centre: tuple[float, float], last_centre: tuple[float, float],
                   age_s: float, use_reach_m: float, speed_m_s: float) -> bool:
    """Whether another group's ellipse, last received with centre `last_centre` (2,) [m]
    `age_s` [s] ago, may still be needed by a group whose centre is `own_centre` (2,) [m]:
    its centre may have moved speed_m_s x age_s since, so it may be within use_reach_m [m]
    (the budget's `use_reach_m`) iff |own - last| < use_reach_m + speed_m_s age_s. While
    needed, its absence is a loss (the trust policy ages it and holds past the data-age
    bound); once not needed, the receiver forgets it: a group that comes back within
    reach is delivered again (docs/DESIGN.md, "Ellipses by area of interest")."""
    d = math.hypot(float(own_centre[0]) - float(last_centre[0]),
                   float(own_centre[1]) - float(last_centre[1]))
    return d < _finite("use_reach_m", use_reach_m) + _finite("speed_m_s", speed_m_s) * \
        _finite("age_s", age_s)


def cell_size_m(reach_m: float, hysteresis_m: float) -> float:
    """The smallest cell side [m] for which the 3 x 3 neighbourhood catches every pair of
    centres within reach_m [m] of each other: reach_m + 2 hysteresis_m."""
    return _finite("reach_m", reach_m, strict=True) + 2.0 * _finite("hysteresis_m",
                                                                    hysteresis_m)


def row_reach_m(a: float, b: float, gamma: float, power: float, speed_m_s: float,
                centre_speed_m_s: float = 0.0, theta_rate_rad_s: float = 0.0) -> float:
    """The distance [m] from an ellipse's centre beyond which its CBF row (eq. 11) is slack
    for every input the QP may choose, so leaving the row out changes no solution.

    a, b: the semi-axes [m] as the rows see them (enlarged); gamma, power: the family's
    class-K function beta(h) = gamma h^power (power >= 1); speed_m_s: the largest |u|
    [m/s] of the QP (its box: sqrt(2) u_box); centre_speed_m_s, theta_rate_rad_s: bounds
    on the `moving` rule's rate estimates (0 for the paper's static rule).
    The row is grad h . u >= -beta(h) + grad h . v - dh/dtheta omega, slack for all
    |u| <= U when beta(h) >= |grad h| (U + V) + |dh/dtheta| Omega. With q = h + 1,
    A = max(a, b), B = min(a, b): |grad h| <= 2 sqrt(q) / B and |dh/dtheta| <= q (A^2 -
    B^2) / (A B); beta is convex for power >= 1 and the bound concave-plus-linear in q, so
    their difference has one root q* beyond 1 and is positive past it; a point at distance
    D from the centre has q >= (D / A)^2, hence the reach A sqrt(q*).
    ValueError when an argument is out of range or the row is never slack."""
    aa = _finite("a", a, strict=True)
    bb = _finite("b", b, strict=True)
    big, small = max(aa, bb), min(aa, bb)
    g = _finite("gamma", gamma, strict=True)
    p = _finite("power", power, 1.0)
    grad = 2.0 * (_finite("speed_m_s", speed_m_s) + _finite("centre_speed_m_s",
                                                           centre_speed_m_s)) / small
    turn = _finite("theta_rate_rad_s", theta_rate_rad_s) * (big * big - small * small) / (
        big * small)

    def slack(q: float) -> float:  # beta(h) - the largest |rhs| at q = h + 1
        return g * (q - 1.0) ** p - grad * math.sqrt(q) - turn * q

    if slack(1.0) >= 0.0:  # nothing to beat (no speed at all)
        return big
    hi = 2.0
    while slack(hi) < 0.0:
        hi *= 2.0
        if hi > _Q_CAP:
            raise ValueError(f"the row of an ellipse (a = {aa}, b = {bb}) is never slack "
                             f"for gamma = {g}, power = {p}: no finite reach")
    lo = 1.0
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if slack(mid) >= 0.0:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-12 * hi:
            break
    return big * math.sqrt(hi)


@dataclass(frozen=True)
class AreaUpdate:
    """What one tick of `AreaTracker.update` asks for: the cell to publish into, the cells
    to subscribe to now (new) and to drop now, and every cell subscribed after the tick."""

    cell: Cell
    subscribe: tuple[Cell, ...]
    unsubscribe: tuple[Cell, ...]
    cells: frozenset[Cell]


class AreaTracker:
    """One leader's area of interest over time: its sticky cell and the cells it must be
    subscribed to, holding every cell it stopped wanting for `hold` more ticks
    (make-before-break: a new neighbourhood is declared before the old one goes, and the
    old one stays until a subscription declared now is surely in force). Call `update`
    once per control tick with the leader's ellipse centre."""

    def __init__(self, grid: AreaGrid, hold: int) -> None:
        if int(hold) != hold or hold < 0:
            raise ValueError(f"hold must be an integer >= 0, got {hold!r}")
        self.grid = grid
        self._cell: Cell | None = None
        self._wanted: deque[frozenset[Cell]] = deque(maxlen=int(hold) + 1)
        self._cells: frozenset[Cell] = frozenset()

    @property
    def cell(self) -> Cell | None:
        return self._cell

    @property
    def cells(self) -> frozenset[Cell]:
        return self._cells

    def update(self, centre: tuple[float, float]) -> AreaUpdate:
        """The tick's cell and subscription changes for ellipse centre (2,) [m]."""
        self._cell = sticky_cell(self.grid, self._cell, centre)
        self._wanted.append(frozenset(neighbourhood(self._cell)))
        now = frozenset().union(*self._wanted)
        new, gone = sorted(now - self._cells), sorted(self._cells - now)
        self._cells = now
        return AreaUpdate(self._cell, tuple(new), tuple(gone), now)

