"""Planning time of planner.plan_formation (issue 20) and the import cost of `planner`.

Test maps (tests/unit/planner_maps.py: gap that needs a turn, U pocket, corridor) with
--seeds seeds each, and every group of every scenario in scenarios/ and scenarios/suite/
(start shape pose -> goal pose, clearance robot.radius_m + robot.lookahead_m) with seed 1.
Also: one motion check (200 states x 5 points) by the exact numpy distances, the distance
grid and shapely (prepared union of circles and 64-gon ellipses, dwithin), and the time to
import `planner` (which imports ompl) in a fresh process.

Usage: .venv/bin/python -m bench.bench_planner [--seeds 5] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench._md import emit, machine
from fleet.scenario.load import load_scenario
from planner import DistanceGrid, StaticMap, formation_problem, plan_formation, states_valid
from planner.collide import interpolate_motion
from tests.unit import planner_maps

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Planner"


def _import_s(stmt: str, n: int = 5) -> float:
    """Median wall time [s] of `stmt` (an import) in n fresh interpreters."""
    code = f"import time; t = time.perf_counter(); {stmt}; print(time.perf_counter() - t)"
    return statistics.median(
        float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, cwd=ROOT).stdout) for _ in range(n))


def _timed(fn: Callable[[], object], n: int) -> float:
    """Median wall time [s] of fn() over n calls."""
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return statistics.median(out)


def _checks() -> list[str]:
    """One motion of the gap map's line of 5 checked three ways (median of 200)."""
    import shapely  # only measured here: the planner does not use it

    w, fp, _, _ = planner_maps.gap_wall()
    qs = interpolate_motion((-0.5, -0.6, 0.0), (0.5, 0.6, 1.5), 0.01, fp.radius_m())[:200]
    grid = DistanceGrid.build(w, 0.01, fp.clearance_m + 0.02)
    polys = [shapely.Point(x, y).buffer(r, 64) for x, y, r in w.circles]
    for x, y, a, b, th in w.ellipses:
        t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        # circumscribed 64-gon: holds the ellipse, so a clear answer is a safe one
        k = 1.0 / np.cos(np.pi / 64)
        ex, ey = k * a * np.cos(t), k * b * np.sin(t)
        polys.append(shapely.Polygon(np.column_stack(
            (x + ex * np.cos(th) - ey * np.sin(th), y + ex * np.sin(th) + ey * np.cos(th)))))
    union = shapely.union_all(polys)
    shapely.prepare(union)

    def shp() -> bool:
        pts = shapely.points(
            (qs[:, None, :2] + np.einsum("kij,nj->kni", _rot(qs[:, 2]), fp.offsets)
             ).reshape(-1, 2))
        return not bool(np.any(shapely.dwithin(union, pts, fp.clearance_m)))

    rows = [("exact numpy", lambda: states_valid(w, fp, qs)),
            ("distance grid (planner)", lambda: states_valid(w, fp, qs, grid)),
            ("shapely dwithin, prepared", shp)]
    times = [_timed(fn, 200) for _, fn in rows]
    return [f"| {name} | {t * 1e6:.0f} | {t / times[1]:.1f} |"
            for (name, _), t in zip(rows, times, strict=True)]


def _rot(th: np.ndarray) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)


def _row(name: str, times: list[float], statuses: list[str], iters: list[int]) -> str:
    kinds = ", ".join(f"{statuses.count(k)} {k}" for k in sorted(set(statuses)))
    return (f"| {name} | {len(times)} | {statistics.median(times):.3f} | {max(times):.3f} | "
            f"{statistics.median(iters):.0f} | {kinds} |")


def _maps(seeds: int) -> list[str]:
    rows = []
    for name, make in planner_maps.MAPS.items():
        w, fp, s, g = make()
        plans = [plan_formation(w, fp, s, g, seed=k, max_time_s=60.0)
                 for k in range(1, seeds + 1)]
        rows.append(_row(name, [p.solve_time_s for p in plans], [p.status for p in plans],
                         [p.iterations for p in plans]))
    return rows


def _scenarios() -> tuple[list[str], list[float]]:
    rows, every = [], []
    files = sorted((ROOT / "scenarios").glob("*.toml")) + sorted(
        (ROOT / "scenarios" / "suite").glob("*.toml"))
    for f in files:
        sc = load_scenario(f)
        w = StaticMap.from_scenario(sc)
        times, statuses, iters = [], [], []
        for k in range(len(sc.groups)):
            fp, s, g = formation_problem(sc, k)
            p = plan_formation(w, fp, s, g, seed=1, max_time_s=60.0)
            times.append(p.solve_time_s)
            statuses.append(p.status)
            iters.append(p.iterations)
        every += times
        rows.append(_row(f.relative_to(ROOT).as_posix(), times, statuses, iters))
    return rows, every


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per test map (default 5)")
    ap.add_argument("--write", default=None, help="replace the section in this file")
    a = ap.parse_args(argv)
    head = machine()
    imp_planner = _import_s("import planner")
    imp_ompl = _import_s("import ompl.base, ompl.geometric")
    imp_numpy = _import_s("import numpy")
    checks = _checks()
    map_rows = _maps(a.seeds)
    sc_rows, every = _scenarios()
    load = Path("/proc/loadavg").read_text().split()[:3]
    table = "| problem | plans | median [s] | max [s] | median iterations | statuses |\n"
    table += "|---|---|---|---|---|---|\n"
    cmd = f".venv/bin/python -m bench.bench_planner --seeds {a.seeds} --write BENCHMARKS.md"
    text = f"""Command: `{cmd}`
Machine: {head}; load average at the end {' '.join(load)} (1, 5, 15 min; `uptime`).
Times are wall time per plan_formation call (grid build included), so they scale with the
load; iteration counts do not (the search ends on them, not on time).

Import in a fresh interpreter (median of 5): `import planner` {imp_planner:.3f} s (ompl
and numpy included), `import ompl.base, ompl.geometric` {imp_ompl:.3f} s, `import numpy`
{imp_numpy:.3f} s. A zygote that preloads `planner` pays this once.

One motion check (200 states x 5 points, gap map; median of 200 calls):

| checker | us per motion | ratio to the grid |
|---|---|---|
{chr(10).join(checks)}

Test maps (seeds 1..{a.seeds}):

{table}{chr(10).join(map_rows)}

Scenarios (seed 1, one plan per group; "trivial" = the straight motion is free):

{table}{chr(10).join(sc_rows)}

All scenario plans: {len(every)}, median {statistics.median(every):.3f} s, max {max(every):.3f} s.
"""
    emit(HEADING, text, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
