"""Liveness cost of keeping bodies clear (issue 20, part 3): the suite's scenarios plus
paper_s1, paper_s2 and six_robot, lockstep, seed 1, one fleet at a time, then a before/after
table of the outcome, the smallest body clearance per family (< 0: the worst penetration)
and the time to goal.

    python -m bench.bench_bodies run --out runs/bodies-off --set controller.body_rows=false
    python -m bench.bench_bodies run --out runs/bodies-on
    python -m bench.bench_bodies table runs/bodies-off runs/bodies-on

`run` writes DIR/<scenario>/report.json (no recording, no figures) and DIR/uptime.txt;
`table` reads two such folders (a folder of reports rebuilt from recordings with
`orchestrator.py report` works too) and prints the table (BENCHMARKS.md, "Bodies").
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
FAMILIES = ("body_obstacle", "body_boundary", "body_intergroup", "body_intragroup")


def scenarios() -> list[Path]:
    """The suite's scenarios, then paper_s1, paper_s2, six_robot."""
    extra = [ROOT / "scenarios" / f"{n}.toml" for n in ("paper_s1", "paper_s2", "six_robot")]
    return sorted((ROOT / "scenarios" / "suite").glob("*.toml")) + extra


def run(out: Path, sets: list[str]) -> int:
    """Run every scenario once (lockstep, seed 1) into out/<name>; returns 0."""
    out.mkdir(parents=True, exist_ok=True)
    load = [subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()]
    for sc in scenarios():
        cmd = ["nice", "-n", "10", sys.executable, str(ROOT / "orchestrator.py"), "run",
               str(sc), "--out", str(out / sc.stem), "--set", "seed=1", "--no-record",
               "--no-figures", "--no-progress"]
        for s in sets:
            cmd += ["--set", s]
        code = subprocess.run(cmd, capture_output=True, text=True).returncode
        print(f"{sc.stem}: exit {code}", flush=True)
    load.append(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    (out / "uptime.txt").write_text("\n".join(load) + "\n")
    return 0


def _row(rep: dict[str, Any] | None) -> tuple[str, str, str]:
    """(outcome, smallest body clearances obstacle / boundary / inter / intra [mm] (< 0: a
    penetration), goal time [s])."""
    if rep is None:
        return "no report", "-", "-"
    s = rep["safety"]
    bodies = s.get("bodies") or {}
    pen = " / ".join(f"{1000 * bodies[f]['min_clearance_m']:+.0f}"
                     if bodies.get(f, {}).get("counts") else "-" for f in FAMILIES)
    point = [v for v in s["violations"] if not v["family"].startswith("body_")]
    body = [v for v in s["violations"] if v["family"].startswith("body_")]
    if rep.get("failure"):
        what = "failed"
    elif not rep["goal"]["reached"]:
        what = "no goal"
    else:
        what = "goal"
    what += (", point violation" if point else "") + (", body violation" if body else "")
    t = rep["goal"]["time_s"]
    return what, pen, "-" if t is None else f"{t:.1f}"


def _load(d: Path, name: str) -> dict[str, Any] | None:
    f = d / name / "report.json"
    return json.loads(f.read_text()) if f.exists() else None


def table(before: Path, after: Path) -> str:
    """The markdown table of the two folders, one line per scenario."""
    lines = ["| scenario | before: outcome | before: min body clearance [mm] obstacle / "
             "boundary / inter / intra | before: goal [s] | after: outcome | after: min body "
             "clearance [mm] | after: goal [s] |", "|---|---|---|---:|---|---|---:|"]
    for sc in scenarios():
        b, a = _row(_load(before, sc.stem)), _row(_load(after, sc.stem))
        lines.append(f"| {sc.stem} | {b[0]} | {b[1]} | {b[2]} | {a[0]} | {a[1]} | {a[2]} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--set", action="append", default=[])
    t = sub.add_parser("table")
    t.add_argument("before", type=Path)
    t.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "run":
        return run(args.out, args.set)
    print(table(args.before, args.after))
    return 0


if __name__ == "__main__":
    sys.exit(main())
