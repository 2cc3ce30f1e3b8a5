"""What the recorder adds to the wall time of a lockstep run: paired runs with and without it.

Each repetition runs the same scenario (`orchestrator.py run ... --no-figures`) once with
`--no-record` and once recording run.mcap, in alternating order (so a load change on the
shared machine hits both arms alike), and keeps from each run's report.json:
- run phase = wall_time_s - startup_s: from the first ground truth to the end of the stop
  (every process, the recorder included, has exited; its file is finalised);
- total = the whole `orchestrator.py run` command (start-up included).
Medians over the repetitions and the overhead (recorder / none - 1) are printed as a markdown
section; `--write BENCHMARKS.md` replaces the section "Recording overhead".
`--baseline-rev REV` adds a third arm: the recorder of an older git revision (a temporary
`git worktree`), to show the change.

Usage: .venv/bin/python -m bench.bench_recorder [--scenario scenarios/paper_s1.toml]
       [--duration 20] [--reps 5] [--baseline-rev REV] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from analysis.report_model import Report
from bench._md import replace_section

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Recording overhead"
DISCARD = "subscriber only (discard)"


def _one(root: Path, scenario: str, duration: float, record: bool, out: Path,
         figures_flag: bool, extra: tuple[str, ...]) -> tuple[float, float, float]:
    """(sim phase, run phase, total) [s, wall] of one `orchestrator.py run`."""
    cmd = [sys.executable, str(root / "orchestrator.py"), "run", scenario,
           "--set", f"duration_s={duration}", "--no-progress", "--out", str(out), *extra]
    if figures_flag:
        cmd.append("--no-figures")
    if not record:
        cmd.append("--no-record")
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600)
    total = time.monotonic() - t0
    rp = out / "report.json"
    if not rp.exists():
        raise SystemExit(f"run failed ({proc.returncode}): {proc.stderr[-2000:]}")
    r = Report.model_validate(json.loads(rp.read_text()))
    if r.failure:
        raise SystemExit(f"run failed: {r.failure}")
    if r.run_wall_s is None:
        raise SystemExit(f"run failed: no final ground truth in {rp}")
    return (float(r.run_wall_s), float(r.wall_time_s) - float(r.startup_s or 0.0), total)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--baseline-rev", default=None, help="also time this revision's recorder")
    ap.add_argument("--write", type=Path, default=None, help="markdown file to update")
    a = ap.parse_args(argv)
    scenario = str((ROOT / a.scenario).resolve()) if not Path(a.scenario).is_absolute() \
        else a.scenario
    tmp = Path(tempfile.mkdtemp(prefix="bench_recorder-"))
    arms: list[tuple[str, Path, bool, bool, tuple[str, ...]]] = [
        ("no recorder", ROOT, False, True, ()),
        ("recorder (this revision)", ROOT, True, True, ()),
        (DISCARD, ROOT, True, True, ("--recorder-arg=--intake=discard",)),
    ]
    if a.baseline_rev:
        wt = tmp / "baseline"
        subprocess.run(["git", "worktree", "add", "--detach", str(wt), a.baseline_rev],
                       cwd=ROOT, check=True, capture_output=True)
        arms.append((f"recorder at {a.baseline_rev}", wt, True, False, ()))
    results: dict[str, list[tuple[float, float, float]]] = {name: [] for name, *_ in arms}
    try:
        for rep in range(a.reps):
            order = arms if rep % 2 == 0 else list(reversed(arms))
            for name, root, record, fig, extra in order:
                out = tmp / f"{re.sub(r'[^a-z0-9]+', '_', name)}-{rep}"
                results[name].append(_one(root, scenario, a.duration, record, out, fig, extra))
                sim, run, tot = results[name][-1]
                print(f"rep {rep} {name}: sim phase {sim:.2f} s, run phase {run:.2f} s, "
                      f"total {tot:.2f} s", file=sys.stderr, flush=True)
    finally:
        if a.baseline_rev:
            subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "baseline")],
                           cwd=ROOT, capture_output=True)
    def med(name: str, i: int) -> float:
        return float(np.median([r[i] for r in results[name]]))

    rows = ["| arm | sim phase median [s] | overhead | run phase median [s] | overhead | "
            "total median [s] | overhead |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for name, *_ in arms:
        cells = [f"{med(name, i):.2f} | {100 * (med(name, i) / med('no recorder', i) - 1):+.1f} %"
                 for i in range(3)]
        rows.append(f"| {name} | {' | '.join(cells)} |")
    rec_over = 100 * (med("recorder (this revision)", 0) / med("no recorder", 0) - 1)
    disc_over = 100 * (med(DISCARD, 0) / med("no recorder", 0) - 1)
    share = 100 * disc_over / rec_over if rec_over > 0 else float("nan")
    verdict = "met" if rec_over < 5 else "NOT met"
    per_rep = "; ".join(
        f"{name}: {', '.join(f'{r[0]:.2f}' for r in results[name])}" for name, *_ in arms)
    rel = a.scenario if not Path(a.scenario).is_absolute() else scenario
    cmd = (f".venv/bin/python -m bench.bench_recorder --scenario {rel} --duration "
           f"{a.duration:g} --reps {a.reps}"
           + (f" --baseline-rev {a.baseline_rev}" if a.baseline_rev else "")
           + " --write BENCHMARKS.md")
    section = "\n".join([
        f"Command: `{cmd}`", "",
        f"{time.strftime('%Y-%m-%d')}, lockstep, {Path(rel).name} with {a.duration:g} s of "
        f"simulated time, {a.reps} paired repetitions (alternating order), 2-core shared "
        "machine. Sim phase = report.json run_wall_s (Control(start) to the final ground "
        "truth: the lockstep simulation itself); run phase = wall_time_s - startup_s (first "
        "ground truth to the end of the stop, recorder finalised); total = the whole "
        "command.", "",
        *rows, "",
        f"Sim phase of every repetition [s]: {per_rep}.", "",
        f"'{DISCARD}' is the recorder with `--intake discard`: it subscribes to the whole key "
        "space like the recorder, so the router sends it every message, but Zenoh drops "
        "each one in its own threads (a one-slot ring never read): no Python work, nothing "
        "written. Its sim-phase overhead is what the subscription alone costs the fleet, "
        "the floor under any recorder that receives every message. (Its run phase also "
        "skips the wait for the other processes' final metrics, which it never sees.)", "",
        f"Verdict (target: the recorder adds under 5 % to a lockstep run): {verdict}. "
        f"The recorder adds {rec_over:+.1f} % to the sim phase; the subscription alone "
        f"adds {disc_over:+.1f} %, i.e. {share:.0f} % of the recorder's overhead comes before "
        "any Python of the recorder runs: the embedded router sends every message once more "
        "(to a 7th process), that process's Zenoh threads receive it, and every robot "
        "publishes one Telemetry per control tick that exists only for the recorder; on 2 "
        "shared cores that competes with the lockstep critical path. The rest is the "
        "recorder's own work (MCAP writing, the Foxglove views), under SCHED_IDLE (--sched "
        "idle, the default), drained in batches from Zenoh's FIFO channel. A baseline arm's "
        "'total' includes its first run from a fresh git worktree (bytecode compilation).",
        "",
    ])
    print(f"## {HEADING}\n\n{section}")
    if a.write is not None:
        replace_section(a.write, HEADING, section)
        print(f"updated {a.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
