"""Band on ground truth (issue 20 part 4): the formation's worst excess over its band,
success and time to goal, on the scenarios that broke the band, one lockstep fleet at a time.

    .venv/bin/python -m bench.bench_band --json runs/band/after.json \
        [--before runs/band/before.json] [--write BENCHMARKS.md] [--only NAME,...]

Each case is `orchestrator.py run FILE --no-record --set ...` under `nice -n 10`; the
figures come from report.json (ground truth from the plant: `safety.formation_max_abs_error_m`
is max over edges and time of |d - a| on the true look-ahead points). The excess over the
band is that less epsilon (> 0: the band broke on ground truth). With --before, the table
shows the earlier run's figures beside this run's (same cases, same commands).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from bench._md import emit, machine
from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml

NOISE_2MM = ("noise.position_std_m=0.002", "noise.heading_std_rad=0.005")


def _cases(out: Path) -> list[tuple[str, str, tuple[str, ...]]]:
    """(case name, scenario file, --set overrides)."""
    grid = out / "grid_4x4.toml"
    write_scenario_toml(generate_grid_scenario(4, 4, seed=1, name="grid_4x4", duration_s=240.0,
                                               swap="corners"), grid)
    g = str(grid)
    pairs = out / "grid_4x4_pairs.toml"
    write_scenario_toml(generate_grid_scenario(4, 4, seed=1, name="grid_4x4_pairs",
                                               duration_s=240.0, swap="pairs"), pairs)
    cases: list[tuple[str, str, tuple[str, ...]]] = [
        (f"head_on_squares seed {s}", "scenarios/suite/head_on_squares.toml", (f"seed={s}",))
        for s in (1, 2, 3)
    ]
    cases += [(f"{n} seed 1", f"scenarios/suite/{n}.toml", ("seed=1",))
              for n in ("grid_corners", "crossing_3", "crossing_4", "mixed_sizes")]
    for label, path in (("grid_4x4_pairs", str(pairs)), ("grid_4x4", g)):
        cases += [
            (f"{label} noise 0", path, ("noise.position_std_m=0.0", "noise.heading_std_rad=0.0")),
            (f"{label} noise 0.1 mm", path, ("noise.position_std_m=0.0001",
                                             "noise.heading_std_rad=0.00025")),
            (f"{label} noise 2 mm", path, NOISE_2MM),
            (f"{label} noise 10 mm", path, ("noise.position_std_m=0.01",
                                            "noise.heading_std_rad=0.025")),
        ]
    return cases


def _run(name: str, path: str, sets: tuple[str, ...], out: Path) -> dict[str, Any]:
    d = out / name.replace(" ", "_").replace(".", "p")
    cmd = ["nice", "-n", "10", sys.executable, "orchestrator.py", "run", path, "--out", str(d),
           "--no-record", "--no-progress", "--no-figures"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    return figures(name, path, sets, d, time.monotonic() - t0, proc.stderr)


def figures(name: str, path: str, sets: tuple[str, ...], d: Path, wall: float,
            stderr: str = "") -> dict[str, Any]:
    """The case's figures from its run folder d (report.json, scenario.resolved.json)."""
    try:
        rep = json.loads((d / "report.json").read_text())
        sc = json.loads((d / "scenario.resolved.json").read_text())
    except (OSError, ValueError):
        return {"case": name, "error": stderr[-500:], "wall_s": wall}
    eps = min(float(g["epsilon"]) for g in sc["groups"])
    saf, goal = rep["safety"], rep["goal"]
    fmax = saf["formation_max_abs_error_m"]
    return {
        "case": name, "file": path, "sets": list(sets), "exit": rep["exit"]["code"],
        "reached": bool(goal["reached"]), "time_s": goal["time_s"],
        "formation_max_abs_error_m": fmax, "epsilon": eps,
        "excess_mm": None if fmax is None else 1e3 * (fmax - eps),
        "violations": len(saf["violations"]), "relaxed": rep["qp"]["relaxed"],
        "solves": rep["qp"]["solves"], "wall_s": wall,
    }


def _cell(r: dict[str, Any] | None) -> str:
    if r is None:
        return "-"
    if "error" in r:
        return "error"
    ok = "yes" if r["exit"] == 0 else f"no (exit {r['exit']})"
    t = f"{r['time_s']:.1f}" if r["reached"] and r["time_s"] is not None else "-"
    ex = "-" if r["excess_mm"] is None else f"{r['excess_mm']:+.1f}"
    return f"{ex} | {ok} | {t} | {r['relaxed']}/{r['solves']}"


def table(after: list[dict[str, Any]], before: list[dict[str, Any]] | None) -> str:
    """Markdown rows: case, (before,) after: excess [mm], success, time [s], relaxed QPs."""
    by = {r["case"]: r for r in before or []}
    head = "| case | excess [mm] | success | time to goal [s] | relaxed/solves |"
    sep = "|---|---|---|---|---|"
    if before is not None:
        head = ("| case | before: excess [mm] | success | time [s] | relaxed/solves "
                "| after: excess [mm] | success | time [s] | relaxed/solves |")
        sep = "|---|---|---|---|---|---|---|---|---|"
    rows = [head, sep]
    for r in after:
        cells = [_cell(by.get(r["case"]))] if before is not None else []
        cells.append(_cell(r))
        rows.append(f"| {r['case']} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="write this run's figures here")
    ap.add_argument("--before", help="an earlier --json to show beside this run")
    ap.add_argument("--write", help="replace the section in this markdown file")
    ap.add_argument("--only", help="comma-separated case names (exact)")
    ap.add_argument("--out", default="runs/band", help="run folders")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    head = machine()
    cases = _cases(out)
    if args.only:
        keep = tuple(args.only.split(","))
        cases = [c for c in cases if c[0] in keep]
    results = []
    for name, path, sets in cases:
        r = _run(name, path, sets, out)
        print(json.dumps(r), file=sys.stderr, flush=True)
        results.append(r)
    Path(args.json).write_text(json.dumps(results, indent=1))
    before = json.loads(Path(args.before).read_text()) if args.before else None
    load = os.getloadavg()[0]
    body = (f"{head}; load average {load:.2f} at the end. Lockstep, one fleet at a time, "
            f"`nice -n 10`. Excess = max over edges and time of |d - a| on ground truth, less "
            f"epsilon (> 0: the band broke).\n\n{table(results, before)}")
    emit("Band on ground truth", body, args.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
