"""Paired benchmark of two revisions: the same lockstep scenario run alternately from this
checkout and from another one (e.g. a `git worktree` of an older commit), in one session, so
that both see the same load on this shared machine.

Reports per revision the median over the repetitions of: the lockstep real-time factor
(simulated s per wall s from Control(start) to the final truth), the start-up time, the
QP solve time median, and the ratio of the medians (this / other). Both revisions must read
the same scenario file and produce the same goal time (checked: a revision that changed
behaviour is not comparable).

    git worktree add /tmp/base <commit>
    .venv/bin/python -m bench.bench_paired --other /tmp/base --runs 5 --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._md import machine, replace_section

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Paired revisions (lockstep fleet)"
FIGURES = ("realtime_factor", "startup_s", "qp_median_us", "goal_s")


def one_run(tree: Path, scenario: str, out: Path) -> dict[str, float]:
    """One `orchestrator.py run` from checkout `tree`; figures read from its report.json."""
    cmd = [sys.executable, str(tree / "orchestrator.py"), "run", scenario, "--out", str(out),
           "--no-record", "--no-figures", "--no-progress"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=tree, timeout=900)
    if p.returncode != 0:
        raise SystemExit(f"run in {tree} failed ({p.returncode}): {p.stderr[-2000:]}")
    r = json.loads((out / "report.json").read_text())
    return {"realtime_factor": float(r["realtime_factor"]), "startup_s": float(r["startup_s"]),
            "qp_median_us": float(r["qp"]["solve_time_us"]["median"]),
            "goal_s": float(r["goal"]["time_s"] or r["sim_time_s"])}


def git_head(tree: Path) -> str:
    p = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                       capture_output=True, text=True)
    return p.stdout.strip() or "?"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_paired")
    ap.add_argument("--other", required=True, type=Path, help="the other checkout")
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs = {a.runs}: must be >= 1")
    other = a.other.resolve()
    if not (other / "orchestrator.py").is_file():
        ap.error(f"--other {other}: no orchestrator.py there")
    scenario = str((ROOT / a.scenario).resolve())
    trees = {"this": ROOT, "other": other}
    got: dict[str, list[dict[str, float]]] = {"this": [], "other": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.runs):
            for name in (("this", "other") if i % 2 == 0 else ("other", "this")):
                got[name].append(one_run(trees[name], scenario, Path(tmp) / f"{name}{i}"))
                print(f"run {i + 1}/{a.runs} {name}: "
                      f"{got[name][-1]['realtime_factor']:.2f}x", file=sys.stderr)
    goals = {round(g["goal_s"], 6) for runs in got.values() for g in runs}
    if len(goals) != 1:
        raise SystemExit(f"the revisions reach the goal at different times {sorted(goals)}: "
                         "not comparable")
    med = {n: {f: statistics.median(r[f] for r in runs) for f in FIGURES}
           for n, runs in got.items()}
    rows = "\n".join(
        f"| {f} | {med['this'][f]:.3f} | {med['other'][f]:.3f} | "
        f"{med['this'][f] / med['other'][f]:.3f} |" for f in FIGURES[:3])
    rel = Path(a.scenario)
    body = f"""Command: `.venv/bin/python -m bench.bench_paired --other OTHER --scenario {rel} \
--runs {a.runs}` (OTHER: `git worktree add OTHER {git_head(other)}`); {machine()}.
This checkout {git_head(ROOT)} against {git_head(other)}, runs alternated (ABBA), medians of
{a.runs}; both reach the goal at {goals.pop():.2f} s of simulated time.

| figure | this | other | this / other |
|---|---:|---:|---:|
{rows}
"""
    print(body)
    if a.write is not None:
        replace_section(a.write, HEADING, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
