"""Right of way between groups (issue 20, part 2): where the routes of two groups meet in a
passage too narrow for both at once (a corridor, a gap), one goes first and the other
waits before the passage until the first has left it: prioritised planning with the
routes as reservations (Erdmann and Lozano-Perez 1987), the priority by planned arrival
at the shared passage. Also where two routes meet in the open at about the same time
(arc length to the meeting at the common speed limit), heading against each other, with
a static obstacle within the circulation's range of it (`open_conflict`): elsewhere in
the open the groups' clockwise circulation about each other resolves a crossing, but an
obstacle's own vortex there can cancel it and hold both groups still (random_1_025 of
`suite --random 50 --seed 1`).

Every robot computes the same answer from data it shares to the bit with every other
robot of the fleet (the scenario and the routes planned from it), so the agreement needs no
message; at run time a waiting group reads only where the other group is, from the
ellipse its leader already receives every tick. Pure: numpy in, frozen results out. World
frame, metres."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner import Footprint, footprint_points
from planner.track import arc_lengths

FloatArray = NDArray[np.float64]
# which of the states (K, 3) [x m, y m, theta rad] of a group's footprint are free of the
# static map (with the route's clearance): (K,) bool
FreeTest = Callable[[FloatArray], NDArray[np.bool_]]

# arc-length step [m] at which routes are compared
SAMPLE_M = 0.05


@dataclass(frozen=True)
class RouteGeometry:
    """A group's route, sampled: s (S,) [m] arc length (the tracker's), centre (S, 2) [m]
    the centroid, theta (S,) [rad] the rotation, points (S, n, 2) [m] the members'
    points, reach [m] the footprint's largest distance from its centroid."""

    s: FloatArray
    centre: FloatArray
    theta: FloatArray
    points: FloatArray
    reach: float

    @classmethod
    def sampled(cls, path: FloatArray, offsets: FloatArray, step: float = SAMPLE_M
                ) -> RouteGeometry:
        """From a path (K, 3) [x m, y m, theta rad] and the footprint's offsets (n, 2) [m];
        arc length in the tracker's metric (planner.track.arc_lengths), so that it compares
        with a route's progress."""
        cum = arc_lengths(path)
        n = max(2, math.ceil(float(cum[-1]) / step) + 1)
        s = np.linspace(0.0, float(cum[-1]), n)
        x, y, th = (np.interp(s, cum, path[:, i]) for i in range(3))
        pts = footprint_points(Footprint(offsets, 0.0), np.column_stack([x, y, th]))
        reach = float(np.max(np.hypot(offsets[:, 0], offsets[:, 1]))) if len(offsets) else 0.0
        return cls(s, np.stack([x, y], axis=1), th, pts, reach)

    def progress_of(self, centre: Sequence[float]) -> float:
        """Arc length [m] of the sample nearest to a centroid (2,) [m]."""
        d = np.hypot(self.centre[:, 0] - centre[0], self.centre[:, 1] - centre[1])
        return float(self.s[int(np.argmin(d))])


@dataclass(frozen=True)
class Conflict:
    """Where two routes come within `gap` of each other in a narrow passage: sample index
    ranges [a0, a1] of route a and [b0, b1] of route b (inclusive)."""

    a0: int
    a1: int
    b0: int
    b1: int


def narrow_samples(a: RouteGeometry, b: RouteGeometry, b_theta: float, gap: float,
                   free_b: FreeTest) -> NDArray[np.bool_]:
    """(S_a,) True where group b's footprint (at its rotation b_theta [rad]) could not
    stand beside group a's on either side of a's way (shifted across it by both reaches
    and the gap): there the passage takes one of them at a time."""
    n = len(a.s)
    idx = np.arange(n)
    fwd = a.centre[np.minimum(idx + 1, n - 1)] - a.centre[np.maximum(idx - 1, 0)]
    norm = np.hypot(fwd[:, 0], fwd[:, 1])
    out = np.zeros(n, dtype=bool)
    keep = norm > 1e-9
    if not keep.any():
        return out
    idx, fwd, norm = idx[keep], fwd[keep], norm[keep]
    perp = np.column_stack([-fwd[:, 1], fwd[:, 0]]) / norm[:, None]
    shift = a.reach + b.reach + gap
    states = np.concatenate([
        np.column_stack([a.centre[idx] + sgn * shift * perp, np.full(len(idx), b_theta)])
        for sgn in (1.0, -1.0)])
    ok = np.asarray(free_b(states), dtype=bool).reshape(2, len(idx))
    out[idx] = ~ok[0] & ~ok[1]
    return out


def _near_pairs(a: RouteGeometry, b: RouteGeometry, gap: float,
                among: NDArray[np.bool_] | None = None
                ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The sample pairs (ia (P,), ib (P,)) of a and b whose footprints come closer than
    gap [m] (point to point), of those where among (S_a, S_b) is True (None: all). A
    bounding test by the centroids first keeps it cheap."""
    dc = np.hypot(a.centre[:, None, 0] - b.centre[None, :, 0],
                  a.centre[:, None, 1] - b.centre[None, :, 1])
    near = dc < a.reach + b.reach + gap
    ia, ib = np.nonzero(near if among is None else near & among)
    if not ia.size:
        return ia, ib
    pa, pb = a.points[ia], b.points[ib]  # (P, n, 2), (P, m, 2)
    d = np.hypot(pa[:, :, None, 0] - pb[:, None, :, 0], pa[:, :, None, 1] - pb[:, None, :, 1])
    hit = d.min(axis=(1, 2)) < gap
    return ia[hit], ib[hit]


def conflict(a: RouteGeometry, b: RouteGeometry, gap: float, narrow_a: NDArray[np.bool_],
             narrow_b: NDArray[np.bool_]) -> Conflict | None:
    """The samples of a and b whose footprints come closer than gap [m] (point to point)
    where at least one of them is in a narrow passage (narrow_a (S_a,), narrow_b (S_b,):
    `narrow_samples`), or None."""
    ia, ib = _near_pairs(a, b, gap, narrow_a[:, None] | narrow_b[None, :])
    if not ia.size:
        return None
    # the zone on each route is where that route is itself in the passage (when it is at
    # all): a group waiting just outside a passage is near the other's samples inside it,
    # which must not stretch its zone back to where it waits
    za, zb = ia[narrow_a[ia]], ib[narrow_b[ib]]
    za, zb = (za if za.size else ia), (zb if zb.size else ib)
    return Conflict(int(za.min()), int(za.max()), int(zb.min()), int(zb.max()))


@dataclass(frozen=True)
class OpenRule:
    """When two groups that meet in the open take turns (`open_conflict`): slack_m [m], how
    much farther apart in arc length than one combined footprint (both reaches and the
    gap) two samples may be and still count as reached at about the same time (both
    groups start at once and share one speed limit, so arc length stands for time);
    range_m [m], how near a static obstacle must come to a group at the meeting for the
    meeting to count (the circulation's range: within it the obstacle's own vortex acts
    on the group and may cancel the groups' circulation about each other, which is what
    leaves an open crossing to a stall); cos_max, how much the two ways must oppose each
    other where they meet closest (the cosine of the angle between them below it; 0: more
    than 90 degrees apart: groups heading the same general way merge, one trailing the
    other, and do not block each other); obstacle_distance: the distance [m] (K,) from
    points (K, 2) [m] to the nearest static obstacle (inf: none)."""

    slack_m: float
    range_m: float
    cos_max: float
    obstacle_distance: Callable[[FloatArray], FloatArray]


def _tangents(g: RouteGeometry) -> FloatArray:
    """(S, 2) the unit direction of the centroid's way at each sample (central
    differences; (0, 0) where the centroid stands still, turning on the spot)."""
    n = len(g.s)
    idx = np.arange(n)
    fwd = g.centre[np.minimum(idx + 1, n - 1)] - g.centre[np.maximum(idx - 1, 0)]
    norm = np.hypot(fwd[:, 0], fwd[:, 1])
    out = np.zeros_like(fwd)
    keep = norm > 1e-9
    out[keep] = fwd[keep] / norm[keep, None]
    return out


def open_conflict(a: RouteGeometry, b: RouteGeometry, gap: float, rule: OpenRule
                  ) -> Conflict | None:
    """Where two routes meet in the open at about the same time, heading against each
    other, with a static obstacle in play, or None. The pairs of samples closer than gap
    [m] (`_near_pairs`) whose arc lengths differ by less than a.reach + b.reach + gap +
    rule.slack_m [m] are the meeting; it counts only when the two ways' directions at the
    meeting's closest pair of centroids (the most opposed of equally close pairs, so that
    the answer for (a, b) is the one for (b, a)) have a cosine below rule.cos_max, and at
    one of its samples a static obstacle lies within rule.range_m [m] of either group's
    footprint (centroid distance less the group's reach). Zones: a0 (b0) the first sample
    of a (b) in the meeting; a1 the last sample of a near b's route from b0 on, b1 the
    last of b near a's route from a0 on (after the zone, neither route comes near the
    other's remaining route again)."""
    ia, ib = _near_pairs(a, b, gap)
    same = np.abs(a.s[ia] - b.s[ib]) < a.reach + b.reach + gap + rule.slack_m
    if not same.any():
        return None
    pa, pb = ia[same], ib[same]
    dc = np.hypot(a.centre[pa, 0] - b.centre[pb, 0], a.centre[pa, 1] - b.centre[pb, 1])
    closest = dc <= float(dc.min()) + 1e-9
    cos = np.sum(_tangents(a)[pa[closest]] * _tangents(b)[pb[closest]], axis=1)
    if not float(cos.min()) < rule.cos_max:
        return None
    ma, mb = np.unique(pa), np.unique(pb)
    da = np.asarray(rule.obstacle_distance(a.centre[ma]), dtype=float) - a.reach
    db = np.asarray(rule.obstacle_distance(b.centre[mb]), dtype=float) - b.reach
    if not (float(np.min(da)) < rule.range_m or float(np.min(db)) < rule.range_m):
        return None
    a0, b0 = int(ma.min()), int(mb.min())
    return Conflict(a0, int(ia[ib >= b0].max()), b0, int(ib[ia >= a0].max()))


@dataclass(frozen=True)
class Yield:
    """This group holds its route's reference at arc length wait_s [m] until group `other`
    is past arc length clear_s [m] of its own route (`RouteGeometry.progress_of` its
    ellipse centre); while it holds it stands at `siding` (3,) [x m, y m, theta rad], a pose
    beside its route near the wait point clear of the other's whole route (the wait point
    itself when there is none), so that the other can come out of the passage past it."""

    other: str
    wait_s: float
    clear_s: float
    siding: tuple[float, float, float]


# lateral offsets [m] and steps back along the route [m] tried for a siding
SIDING_SHIFTS_M = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.5)
SIDING_BACK_M = (0.0, 0.5, 1.0, 1.5)


def siding(mine: RouteGeometry, wait_s: float, theirs: RouteGeometry, gap: float,
           free_me: FreeTest) -> tuple[float, float, float]:
    """Where group `mine` waits near arc length wait_s [m] of its route: the nearest pose
    (fewest steps back, then smallest shift across its way) whose footprint is free of the
    static map, keeps `gap` [m] from every point of the other group's whole route, and is
    reached from the route by a straight free motion; the route's pose at wait_s if none."""
    offsets = mine.points[0] - mine.centre[0]  # the start shape (rotation 0)
    theirs_pts = theirs.points.reshape(-1, 2)
    best = None
    for back in SIDING_BACK_M:
        s = max(0.0, wait_s - back)
        i = int(np.searchsorted(mine.s, s))
        i = min(i, len(mine.s) - 1)
        j, k = max(i - 1, 0), min(i + 1, len(mine.s) - 1)
        fwd = mine.centre[k] - mine.centre[j]
        n = math.hypot(float(fwd[0]), float(fwd[1]))
        perp = np.array([-fwd[1], fwd[0]]) / n if n > 1e-9 else np.array([0.0, 1.0])
        base = np.array([*mine.centre[i], mine.theta[i]])
        for shift in SIDING_SHIFTS_M:
            for sgn in ((1.0,) if shift == 0.0 else (1.0, -1.0)):
                pose = base.copy()
                pose[:2] += sgn * shift * perp
                if _siding_ok(base, pose, offsets, theirs_pts, gap, free_me):
                    best = pose
                    break
            if best is not None:
                break
        if best is not None:
            break
    if best is None:
        i = min(int(np.searchsorted(mine.s, wait_s)), len(mine.s) - 1)
        best = np.array([*mine.centre[i], mine.theta[i]])
    return (float(best[0]), float(best[1]), float(best[2]))


def _siding_ok(base: FloatArray, pose: FloatArray, offsets: FloatArray, theirs: FloatArray,
               gap: float, free_me: FreeTest) -> bool:
    """The siding test of `siding`: the footprint (offsets (n, 2) [m]) at pose (3,) keeps
    gap [m] from the points theirs (P, 2) [m], and the straight motion from base (3,) to
    pose is free of the static map."""
    co, si = math.cos(float(pose[2])), math.sin(float(pose[2]))
    pts = np.column_stack([pose[0] + co * offsets[:, 0] - si * offsets[:, 1],
                           pose[1] + si * offsets[:, 0] + co * offsets[:, 1]])
    d = np.hypot(pts[:, None, 0] - theirs[None, :, 0], pts[:, None, 1] - theirs[None, :, 1])
    if float(d.min()) < gap:
        return False
    steps = np.linspace(0.0, 1.0, 11)[:, None]
    return bool(np.all(free_me(base[None, :] + steps * (pose - base)[None, :])))


def yields(me: str, routes: Mapping[str, RouteGeometry], free: Mapping[str, FreeTest],
           order: Sequence[str], gap: float, open_rule: OpenRule | None = None
           ) -> tuple[Yield, ...]:
    """Who group `me` gives way to, and where. routes: every group's sampled route; free:
    every group's footprint test; order: the group ids in scenario order (ties); gap [m]:
    how close two footprints may come; open_rule: when groups that meet in the open take
    turns too (`open_conflict`; None: only in narrow passages). For every other group
    whose route meets ours in a narrow passage (`narrow_samples`), or else in the open
    at about the same time with an obstacle in play, the one whose plan reaches the
    conflict first (the shorter way to it at the common speed limit) goes first (tie:
    scenario order), unless its goal lies in the conflict zone (`_goes_first`); the other
    waits `gap` short of it, at a `siding`, until the first is `gap` past it."""
    mine = routes[me]
    out: list[Yield] = []
    for other in order:
        if other == me or other not in routes:
            continue
        theirs = routes[other]
        c = conflict(mine, theirs, gap,
                     narrow_samples(mine, theirs, float(np.median(theirs.theta)), gap,
                                    free[other]),
                     narrow_samples(theirs, mine, float(np.median(mine.theta)), gap, free[me]))
        if c is None and open_rule is not None:
            c = open_conflict(mine, theirs, gap, open_rule)
        if c is None:
            continue
        if _goes_first(mine, theirs, c, order.index(me) < order.index(other)):
            continue
        s_me = float(mine.s[c.a0])
        wait = max(0.0, s_me - gap)
        out.append(Yield(other, wait, min(float(theirs.s[-1]), float(theirs.s[c.b1]) + gap),
                         siding(mine, wait, theirs, gap, free[me])))
    return tuple(out)


def _goes_first(mine: RouteGeometry, theirs: RouteGeometry, c: Conflict, earlier: bool) -> bool:
    """Whether group `mine` goes first through the conflict c with `theirs`. A group whose
    goal lies in the passage (its conflict zone runs to its route's end) parks there: it
    goes last whenever the other's does not, or the other could never pass. Otherwise the
    plan that reaches the passage first goes first; a tie goes by scenario order
    (earlier: `mine` comes first in it)."""
    ends_me, ends_other = c.a1 >= len(mine.s) - 1, c.b1 >= len(theirs.s) - 1
    if ends_me != ends_other:
        return ends_other
    s_me, s_other = float(mine.s[c.a0]), float(theirs.s[c.b0])
    if abs(s_me - s_other) <= 1e-6:
        return earlier
    return s_me < s_other


def hold_at(ylds: Sequence[Yield], progress: float, where: Mapping[str, Sequence[float]],
            routes: Mapping[str, RouteGeometry]) -> Yield | None:
    """The yield that holds this group's reference this tick (None: none): of the yields
    whose other group has not yet cleared the passage, as far as its latest ellipse centre
    (where: group id -> (2,) [m]) says, the one with the nearest wait point; a group with
    no ellipse known yet counts as not clear. A yield whose wait point lies behind the
    group's progress no longer applies: the group is in the passage already."""
    held: Yield | None = None
    for y in ylds:
        if progress > y.wait_s:
            continue
        c = where.get(y.other)
        if (c is None or routes[y.other].progress_of(c) < y.clear_s) and (
                held is None or y.wait_s < held.wait_s):
            held = y
    return held
