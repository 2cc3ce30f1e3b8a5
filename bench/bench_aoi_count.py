"""Counting simulation of ellipse sharing by area of interest (issue 24), without processes:
messages per control tick for the leaders' "all" scheme, "area" and the all_pairs baseline
from 8x4 to 1024x4 groups, and the CBF-row coverage check on every tick.

    .venv/bin/python -m bench.bench_aoi_count --write BENCHMARKS.md

The grid is paper_s2's (`fleet.scenario.aoi.area_budget`: cell side, hysteresis, data-age
bound lambda, the use reach R_use, the point speed s). c groups are placed uniformly at
random on a square field of side sqrt(c) x `--spacing` (one group per spacing^2 m^2 at every
size) and driven at full speed s on random headings, turning now and then, reflected at the
field's edges. Every leader keys its ellipse on its sticky cell and subscribes through an
`AreaTracker` (hold from the budget) as a robot would.

Counted per tick (inter-group deliveries, as docs/COMMUNICATION.md counts them): "all":
c (c - 1) ellipses + c (n - 1) disseminations; "area": the (sender, receiver) pairs whose
put key matches one of the receiver's subscriptions + c (n - 1); all_pairs: N (N - n).
Matching: the cell arithmetic, confirmed by Zenoh's own key-expression intersection
(`zenoh.KeyExpr.intersects`, no session) on every matched pair and on a seeded sample of
unmatched pairs every tick.

Coverage (docs/DESIGN.md, "Ellipses by area of interest"): every ellipse of tick k that a
receiver would use (its centre within R_use of the receiver's centre at a tick of
[k + 1, k + lambda / dt]) must find the receiver's subscriptions in force under the
router's worst case (declarations lag the whole latency, undeclarations none): its cell
subscribed at every tick of [k - ceil(lambda / dt), k + floor(lambda / dt)]. A miss is
counted and the run fails (exit 1).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from bench._md import emit, machine
from fleet.aoi import AreaGrid, AreaTracker, sticky_cell
from fleet.scenario import load_scenario
from fleet.scenario.aoi import area_budget
from fleet.wire.keys import Keys

ROOT = Path(__file__).resolve().parents[1]
HEADING = "Ellipse sharing by area of interest: counting simulation (issue 24)"
SIZES = (8, 16, 32, 64, 128, 256, 512, 1024)
ROBOTS = 4
SAMPLE_UNMATCHED = 200  # unmatched pairs checked with Zenoh per tick


@dataclass(frozen=True)
class SizeResult:
    groups: int
    field_m: float
    cells: int
    all_per_tick: int
    area_mean: float
    area_max: int
    pairs_per_tick: int
    leader_rx_mean: float
    leader_rx_max: int
    switches: int
    needed: int
    missed: int
    zenoh_checked: int
    seconds: float


def _drive(rng: np.random.Generator, c: int, side: float, speed: float, dt: float,
           ticks: int) -> np.ndarray:
    """(ticks, c, 2) [m] centres at full speed, random headings turned with p = 0.05 per
    tick, reflected at the field [0, side]^2."""
    pos = rng.uniform(0.0, side, size=(c, 2))
    head = rng.uniform(-math.pi, math.pi, size=c)
    out = np.empty((ticks, c, 2))
    for k in range(ticks):
        turn = rng.random(c) < 0.05
        head = np.where(turn, rng.uniform(-math.pi, math.pi, size=c), head)
        pos = pos + speed * dt * np.stack([np.cos(head), np.sin(head)], axis=1)
        for ax in (0, 1):
            low, high = pos[:, ax] < 0.0, pos[:, ax] > side
            pos[:, ax] = np.where(low, -pos[:, ax], np.where(high, 2 * side - pos[:, ax],
                                                             pos[:, ax]))
            flip = low | high
            head = np.where(flip, (math.pi - head) if ax == 0 else -head, head)
        out[k] = pos
    return out


def _cells(grid: AreaGrid, cen: np.ndarray, hold: int) -> tuple[np.ndarray, list[list[
        frozenset[tuple[int, int]]]], int]:
    """Sticky cells (ticks, c, 2) and each leader's subscribed cells per tick, from one
    AreaTracker per leader; the number of cell switches."""
    ticks, c, _ = cen.shape
    trackers = [AreaTracker(grid, hold) for _ in range(c)]
    cells = np.empty((ticks, c, 2), dtype=np.int64)
    subs: list[list[frozenset[tuple[int, int]]]] = []
    switches = 0
    for k in range(ticks):
        row = []
        for i, tr in enumerate(trackers):
            before = tr.cell
            up = tr.update((float(cen[k, i, 0]), float(cen[k, i, 1])))
            switches += before is not None and up.cell != before
            cells[k, i] = up.cell
            row.append(up.cells)
        subs.append(row)
    return cells, subs, switches


def _matched(cells_k: np.ndarray, subs_k: list[frozenset[tuple[int, int]]]) -> np.ndarray:
    """(c, c) bool: receiver a is subscribed to sender b's cell (a != b)."""
    c = len(subs_k)
    m = np.zeros((c, c), dtype=bool)
    index: dict[tuple[int, int], list[int]] = {}
    for b in range(c):
        index.setdefault((int(cells_k[b, 0]), int(cells_k[b, 1])), []).append(b)
    for a, cs in enumerate(subs_k):
        for cell in cs:
            for b in index.get(cell, ()):
                m[a, b] = True
    np.fill_diagonal(m, False)
    return m


def _zenoh_check(keys: Keys, cells_k: np.ndarray, subs_k: list[frozenset[tuple[int, int]]],
                 matched: np.ndarray, rng: np.random.Generator) -> int:
    """Zenoh's intersection must agree with `matched` on every matched pair and on a
    sample of unmatched ones; returns the pairs checked (RuntimeError on a disagreement)."""
    sub_kx: dict[tuple[int, int], zenoh.KeyExpr] = {}

    def agrees(a: int, b: int) -> bool:
        put = zenoh.KeyExpr(keys.ellipse_cell(int(cells_k[b, 0]), int(cells_k[b, 1]),
                                              f"g{b}"))
        hit = False
        for cell in subs_k[a]:
            kx = sub_kx.get(cell)
            if kx is None:
                kx = sub_kx[cell] = zenoh.KeyExpr(keys.ellipse_cell_any(*cell))
            if kx.intersects(put):
                hit = True
                break
        return hit == bool(matched[a, b])

    pairs = [(int(a), int(b)) for a, b in np.argwhere(matched)]
    c = matched.shape[0]
    un = rng.integers(0, c, size=(SAMPLE_UNMATCHED, 2))
    pairs += [(int(a), int(b)) for a, b in un if a != b and not matched[a, b]]
    for a, b in pairs:
        if not agrees(a, b):
            raise RuntimeError(f"Zenoh's matching disagrees for receiver {a}, sender {b}")
    return len(pairs)


def _coverage(cen: np.ndarray, cells: np.ndarray, subs: list[list[frozenset[tuple[int,
              int]]]], r_use: float, lag: int, lead: int) -> tuple[int, int]:
    """(needed deliveries, missed ones) over every tick with a full window."""
    ticks, c, _ = cen.shape
    needed = missed = 0
    for k in range(lag, ticks - lead):
        need = np.zeros((c, c), dtype=bool)
        for u in range(k + 1, k + lead + 1):
            d = np.linalg.norm(cen[u][:, None, :] - cen[k][None, :, :], axis=2)
            need |= d < r_use
        np.fill_diagonal(need, False)
        for a, b in np.argwhere(need):
            needed += 1
            cell = (int(cells[k, b, 0]), int(cells[k, b, 1]))
            if not all(cell in subs[n][a] for n in range(k - lag, k + lead + 1)):
                missed += 1
    return needed, missed


def run_size(c: int, ticks: int, spacing: float, seed: int) -> SizeResult:
    sc = load_scenario(ROOT / "scenarios" / "paper_s2.toml")
    bud = area_budget(sc)
    grid = AreaGrid((0.0, 0.0), bud.cell_m, bud.hysteresis_m)
    r_use = bud.use_reach_m
    lam, dt = bud.latency_s, bud.period_s
    lag, lead = math.ceil(lam / dt - 1e-9), math.floor(lam / dt + 1e-9)
    rng = np.random.default_rng(seed)
    side = math.sqrt(c) * spacing
    t0 = time.perf_counter()
    cen = _drive(rng, c, side, bud.speed_m_s, dt, ticks)
    cells, subs, switches = _cells(grid, cen, bud.hold)
    keys = Keys("count")
    per_tick: list[int] = []
    rx_max = 0
    checked = 0
    for k in range(ticks):
        m = _matched(cells[k], subs[k])
        per_tick.append(int(m.sum()))
        rx_max = max(rx_max, int(m.sum(axis=1).max()))
        checked += _zenoh_check(keys, cells[k], subs[k], m, rng)
    needed, missed = _coverage(cen, cells, subs, r_use, lag, lead)
    # the sticky cells repeat the trackers' own
    assert_same = sticky_cell(grid, None, (float(cen[0, 0, 0]), float(cen[0, 0, 1])))
    if assert_same != (int(cells[0, 0, 0]), int(cells[0, 0, 1])):
        raise RuntimeError("tracker and sticky_cell disagree")
    dis = c * (ROBOTS - 1)
    n_all = c * ROBOTS
    return SizeResult(
        groups=c, field_m=side, cells=math.ceil(side / bud.cell_m) ** 2,
        all_per_tick=c * (c - 1) + dis, area_mean=float(np.mean(per_tick)) + dis,
        area_max=max(per_tick) + dis, pairs_per_tick=n_all * (n_all - ROBOTS),
        leader_rx_mean=float(np.mean(per_tick)) / c, leader_rx_max=rx_max,
        switches=switches, needed=needed, missed=missed, zenoh_checked=checked,
        seconds=time.perf_counter() - t0)


def _table(rows: list[SizeResult]) -> str:
    out = ["| groups x robots | field [m] | cells | all | area (mean, max) | all_pairs | "
           "all / area | area / c | ellipses per leader (mean, max) | cell switches | "
           "rows needed / missed | pairs checked with Zenoh |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(
            f"| {r.groups}x{ROBOTS} | {r.field_m:.1f} | {r.cells} | {r.all_per_tick} | "
            f"{r.area_mean:.1f}, {r.area_max} | {r.pairs_per_tick} | "
            f"{r.all_per_tick / r.area_mean:.1f}x | {r.area_mean / r.groups:.2f} | "
            f"{r.leader_rx_mean:.2f}, {r.leader_rx_max} | {r.switches} | "
            f"{r.needed} / {r.missed} | {r.zenoh_checked} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_aoi_count")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)),
                    help="group counts, comma-separated")
    ap.add_argument("--ticks", type=int, default=200, help="control ticks per size")
    ap.add_argument("--spacing", type=float, default=3.0,
                    help="field side per sqrt(group) [m]: one group per spacing^2 m^2")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    a = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in a.sizes.split(",")]
    except ValueError:
        print(f"bench_aoi_count: --sizes {a.sizes!r}: not comma-separated integers",
              file=sys.stderr)
        return 2
    if a.ticks < 10 or a.spacing <= 0 or any(s < 2 for s in sizes):
        print("bench_aoi_count: --ticks >= 10, --spacing > 0 and sizes >= 2 only",
              file=sys.stderr)
        return 2
    header = machine()
    rows = []
    for c in sizes:
        r = run_size(c, a.ticks, a.spacing, a.seed)
        print(f"{c}x{ROBOTS}: area {r.area_mean:.1f}/tick, all {r.all_per_tick}, "
              f"missed {r.missed} of {r.needed}, {r.seconds:.1f} s", file=sys.stderr)
        rows.append(r)
    sc = load_scenario(ROOT / "scenarios" / "paper_s2.toml")
    bud = area_budget(sc)
    cmd = "`.venv/bin/python -m bench.bench_aoi_count " + (
        f"--sizes {a.sizes} --ticks {a.ticks} --spacing {a.spacing} --seed {a.seed}`")
    missed = sum(r.missed for r in rows)
    body = (
        f"{cmd} ({header}; one process, no Zenoh session: deterministic for a seed, so the "
        "load changes only the wall time). The grid of paper_s2 "
        f"(`fleet.scenario.aoi.area_budget`): {bud.terms()}. c groups of {ROBOTS} on a square "
        f"field of side sqrt(c) x {a.spacing} m, each driven at full speed "
        f"{bud.speed_m_s:.3f} m/s on random headings for {a.ticks} ticks "
        f"({a.ticks * bud.period_s:.0f} s). Inter-group deliveries per tick: all = "
        "c (c - 1) + c (n - 1), area = matched (sender, receiver) pairs + c (n - 1), "
        "all_pairs = N (N - n); the matching is the cell arithmetic, every matched pair "
        f"and {SAMPLE_UNMATCHED} unmatched ones per tick confirmed by "
        "`zenoh.KeyExpr.intersects`.\n\n"
        f"{_table(rows)}\n\n"
        "Total ellipse traffic with area sharing grows as c, with all as c^2: area / c "
        "(deliveries per group and tick, the c (n - 1) disseminations included) is "
        f"{rows[0].area_mean / rows[0].groups:.2f} at {rows[0].groups} groups and "
        f"{rows[-1].area_mean / rows[-1].groups:.2f} at {rows[-1].groups} (it rises while "
        "the field's edge, where a leader has fewer neighbouring groups, is a large share "
        "of a small field, then levels off), while all / area grows in proportion to c. "
        "Coverage: "
        f"{'every' if missed == 0 else 'NOT every'} needed ellipse (centre within R_use = "
        f"{bud.use_reach_m:.3f} m of the receiver at a tick that uses it) "
        "was subscribed under the router's worst case, on every tick of every size "
        f"({missed} missed). Robots do not share by area yet (docs/DESIGN.md, \"Ellipses "
        "by area of interest\").")
    emit(HEADING, body, a.write)
    return 0 if missed == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
