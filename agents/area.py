"""A leader's decisions under `controller.ellipse_sharing = "area"` (issue 24), pure: which
other groups' ellipses of the previous tick it waits for, and which ellipses it keeps
(its rows, its circulation, its members' Dissemination and the trust sources).

fleet/aoi.py has the grid and the proof (docs/DESIGN.md, "Ellipses by area of
interest"); agents/area_link.py moves the messages. Frames: world frame [m]; ticks are
control ticks of period dt [s].

*Whereabouts.* What a leader knows of where another group's ellipse is keyed: the cell
its newest ellipse came on (None before any) and a box the published centre of that tick
lies in. At any later tick the ellipse is keyed on that cell (kept while the centre stays
in its extended square: `fleet.aoi.sticky_cell`) or on the own cell of a point the centre
reached meanwhile, at most step_m per tick away (A2: the centre moves at most s dt per
tick). `possible_cells` lists them.

*Waits.* A leader waits (lockstep and realtime alike) only for the groups whose ellipse of
tick k - 1 surely reaches it: every cell it may be keyed on is subscribed *in force*
(declared at tick k - 2 or before, and not undeclared at k - 1: its declaration left on
the leader's link before its command of tick k - 2, which the pose of tick k - 1 that
triggers that ellipse depends on). The others' ellipses are used when they arrive, never
waited for, so that no wait can run into a timeout for a group that left.

*Keeping.* An ellipse is kept while `fleet.aoi.ellipse_needed` says it may matter: its
last centre, grown by s times its age (one control period more: it is judged against the
leader's previous centre), is within R_use of the leader's centre. A kept ellipse that
stops arriving ages and is a loss (enlarged, then hold: agents/trust.py); one not kept is
forgotten (no row, no trust source): by the theorem of docs/DESIGN.md it is delivered
again before any of its rows can bind. Groups the right of way yields to are always
kept (agents/right_of_way.py reads where they are, wherever that is).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from fleet.aoi import AreaGrid, Cell, cell_of, ellipse_needed

__all__ = ["Box", "Whereabouts", "expected_groups", "heard", "kept_groups",
           "possible_cells", "start_whereabouts"]

Box = tuple[float, float, float, float]  # (xmin, xmax, ymin, ymax) [m]

# a box spanning more cells than this per axis is "anywhere": nothing is waited for
MAX_SPAN_CELLS = 4


def _finite(name: str, v: float, low: float = 0.0) -> float:
    x = float(v)
    if not (math.isfinite(x) and x >= low):
        raise ValueError(f"{name} must be a finite number >= {low}, got {v!r}")
    return x


@dataclass(frozen=True)
class Whereabouts:
    """tick: the control tick of the knowledge; cell: the cell the group's ellipse of that
    tick came on (None: not heard yet); box: where its published centre of that tick lies
    (xmin, xmax, ymin, ymax) [m]."""

    tick: int
    cell: Cell | None
    box: Box

    def __post_init__(self) -> None:
        xmin, xmax, ymin, ymax = (_finite(n, v, -math.inf) for n, v in
                                  zip(("box xmin", "box xmax", "box ymin", "box ymax"),
                                      self.box, strict=True))
        if xmin > xmax or ymin > ymax:
            raise ValueError(f"Whereabouts.box = {self.box}: min must be <= max on each axis")


def start_whereabouts(points: Iterable[tuple[float, float]], slack_m: float) -> Whereabouts:
    """Before any ellipse of a group: its ellipse of tick 0 has its centre among its start
    look-ahead points (a consensus estimate: a convex combination of them), each point
    known to within slack_m [m] (the estimate error). ValueError for no point."""
    pts = [(float(x), float(y)) for x, y in points]
    if not pts:
        raise ValueError("start_whereabouts: a group needs at least one start point")
    s = _finite("slack_m", slack_m)
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    return Whereabouts(0, None, (min(xs) - s, max(xs) + s, min(ys) - s, max(ys) + s))


def heard(cell: Cell, centre: tuple[float, float], tick: int) -> Whereabouts:
    """The group's ellipse of `tick` came on `cell` with centre (2,) [m]."""
    x, y = float(centre[0]), float(centre[1])
    return Whereabouts(int(tick), (int(cell[0]), int(cell[1])), (x, x, y, y))


def possible_cells(grid: AreaGrid, where: Whereabouts, tick: int, step_m: float
                   ) -> frozenset[Cell] | None:
    """Every cell the group's ellipse of `tick` (>= where.tick) may be keyed on, its centre
    moving at most step_m [m] per tick (module docstring); None when they span more than
    MAX_SPAN_CELLS per axis (anywhere, as far as a wait is concerned)."""
    if tick < where.tick:
        raise ValueError(f"tick = {tick} is before the whereabouts' tick {where.tick}")
    grow = _finite("step_m", step_m) * (tick - where.tick)
    xmin, xmax, ymin, ymax = where.box
    lo = cell_of(grid, (xmin - grow, ymin - grow))
    hi = cell_of(grid, (xmax + grow, ymax + grow))
    if hi[0] - lo[0] >= MAX_SPAN_CELLS or hi[1] - lo[1] >= MAX_SPAN_CELLS:
        return None
    cells = {(ix, iy) for ix in range(lo[0], hi[0] + 1) for iy in range(lo[1], hi[1] + 1)}
    if where.cell is not None:
        cells.add(where.cell)
    return frozenset(cells)


def expected_groups(grid: AreaGrid, where: Mapping[str, Whereabouts], tick: int,
                    step_m: float, in_force: frozenset[Cell],
                    always: Iterable[str] = ()) -> tuple[str, ...]:
    """The groups (sorted) whose ellipse of `tick` surely reaches a leader whose
    subscriptions in force for it are the cells `in_force` (module docstring): every cell
    it may be keyed on is among them; `always`: groups subscribed wherever they are (the
    right of way's), expected whenever their whereabouts are known."""
    out = set(g for g in always if g in where)
    for g, w in where.items():
        if g in out or tick < w.tick:
            continue
        cells = possible_cells(grid, w, tick, step_m)
        if cells is not None and cells <= in_force:
            out.add(g)
    return tuple(sorted(out))


def kept_groups(own_centre: tuple[float, float] | None,
                known: Mapping[str, tuple[tuple[float, float], float]], now_s: float,
                dt_s: float, use_reach_m: float, speed_m_s: float,
                always: Iterable[str] = ()) -> frozenset[str]:
    """The known groups whose ellipse a leader keeps at simulated time now_s [s]: known maps
    group -> (its last centre (2,) [m], that ellipse's stamp [s]); own_centre: the
    leader's newest published centre (2,) [m], at most dt_s [s] old (None: none yet, keep
    all); `always`: kept whatever their distance (module docstring)."""
    dt = _finite("dt_s", dt_s)
    if own_centre is None:
        return frozenset(known)
    keep = set(g for g in always if g in known)
    for g, (centre, stamp) in known.items():
        if g in keep:
            continue
        age = max(0.0, float(now_s) - float(stamp)) + dt
        if ellipse_needed(own_centre, centre, age, use_reach_m, speed_m_s):
            keep.add(g)
    return frozenset(keep)
