"""Time to the first console line of `formation-fleet run`, paired against another checkout.

Starts `formation-fleet run SCENARIO --no-record --no-figures --out TMP` from this checkout
and from another one (e.g. a `git worktree` of an older commit) alternately (ABBA), reads
the first line of its stdout, notes the wall time since the start, then interrupts the run
(SIGINT: nothing is launched yet, or the run shuts down as on Ctrl-C). Reports the median
of each and the median of the paired ratios (other / this).

    git worktree add /tmp/base <commit>
    .venv/bin/python -m bench.bench_first_line --other /tmp/base --runs 5 --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._md import machine, replace_section
from bench.bench_paired import git_head

ROOT = Path(__file__).resolve().parent.parent
HEADING = "First console line of a run"


def first_line(tree: Path, scenario: str, out: Path) -> tuple[float, str]:
    """(wall seconds from the start to the first stdout line, that line) of one run from
    checkout `tree` (its .venv's formation-fleet, else its orchestrator.py)."""
    exe = tree / ".venv" / "bin" / "formation-fleet"
    cmd = [str(exe)] if exe.is_file() else [sys.executable, str(tree / "orchestrator.py")]
    t0 = time.monotonic()
    p = subprocess.Popen([*cmd, "run", scenario, "--no-record", "--no-figures", "--out",
                          str(out)], cwd=tree, stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True)
    line = p.stdout.readline().strip() if p.stdout is not None else ""
    dt = time.monotonic() - t0
    p.send_signal(signal.SIGINT)
    try:
        p.wait(120)
    except subprocess.TimeoutExpired:
        p.terminate()
        p.wait(30)
    if not line:
        raise SystemExit(f"no console line from {tree} (exit {p.returncode})")
    return dt, line


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_first_line")
    ap.add_argument("--other", required=True, type=Path, help="the other checkout")
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    ap.add_argument("--other-rev", default=None,
                    help="the other checkout's commit, when it is no git checkout")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs = {a.runs}: must be >= 1")
    other = a.other.resolve()
    if not (other / "orchestrator.py").is_file():
        ap.error(f"--other {other}: no orchestrator.py there")
    rev = a.other_rev or git_head(other)
    trees = {"this": ROOT, "other": other}
    got: dict[str, list[float]] = {"this": [], "other": []}
    lines: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.runs):
            for name in (("this", "other") if i % 2 == 0 else ("other", "this")):
                dt, lines[name] = first_line(trees[name], a.scenario, Path(tmp) / f"{name}{i}")
                got[name].append(dt)
                print(f"run {i + 1}/{a.runs} {name}: {dt:.2f} s", file=sys.stderr)
    med = {n: statistics.median(v) for n, v in got.items()}

    def row(name: str) -> str:
        runs = ", ".join(f"{x:.2f}" for x in got[name])
        return f"| {name} | {med[name]:.2f} | {runs} | `{lines[name][:60]}...` |"

    ratio = statistics.median(o / t for o, t in zip(got["other"], got["this"], strict=True))
    body = f"""Command: `.venv/bin/python -m bench.bench_first_line --other OTHER --scenario \
{a.scenario} --runs {a.runs}` (OTHER: `git worktree add OTHER {rev}`); \
{machine()}.
Wall time from starting `formation-fleet run {a.scenario}` to its first stdout line, this
checkout {git_head(ROOT)} against {rev}, runs alternated (ABBA), medians of
{a.runs}; the run is interrupted right after that line.

| checkout | median [s] | runs [s] | first line |
|---|---:|---|---|
{row("this")}
{row("other")}

Median of the paired ratios other / this: {ratio:.1f}.
"""
    print(body)
    if a.write is not None:
        replace_section(a.write, HEADING, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
