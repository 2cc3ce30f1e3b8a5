"""Paired cost of the run's authentication and access policy (docs/SECURITY.md): the same
lockstep scenario run alternately (ABBA) with the default security and with `--insecure`,
from this checkout, in one session, so that both see the same load on this shared machine.

Reports per variant the median over the repetitions of: the lockstep real-time factor
(simulated s per wall s from Control(start) to the final truth), the start-up time, and the
CPU time of the whole run (orchestrator with its embedded router, which checks every
message against the policy, and every fleet process: getrusage of the waited-for children)
[s], and the ratio of the medians (secure / insecure). Both variants must reach the goal at
the same time and publish the same message counts per category (checked: the policy must
let everything of the design through).

    .venv/bin/python -m bench.bench_acl --runs 5 --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._md import machine, replace_section

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Access policy (lockstep fleet, secure vs --insecure)"
FIGURES = ("realtime_factor", "startup_s", "cpu_s")
VARIANTS = {"secure": (), "insecure": ("--insecure",)}


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def one_run(scenario: str, out: Path, extra: tuple[str, ...]) -> tuple[dict[str, float],
                                                                       dict[str, int]]:
    """One `orchestrator.py run`; its figures and its message count per category."""
    cmd = [sys.executable, str(ROOT / "orchestrator.py"), "run", scenario, "--out", str(out),
           "--no-record", "--no-figures", "--no-progress", *extra]
    cpu0 = _children_cpu_s()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
    cpu = _children_cpu_s() - cpu0
    if p.returncode != 0:
        raise SystemExit(f"run {extra} failed ({p.returncode}): {p.stderr[-2000:]}")
    r = json.loads((out / "report.json").read_text())
    counts = {c: int(v["messages"]) for c, v in r["communication"]["by_category"].items()
              if "messages" in v and c != "shutdown"}  # acks: after the run, timing-bound
    return ({"realtime_factor": float(r["realtime_factor"]),
             "startup_s": float(r["startup_s"]), "cpu_s": cpu,
             "goal_s": float(r["goal"]["time_s"] or r["sim_time_s"])}, counts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_acl")
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs = {a.runs}: must be >= 1")
    scenario = str((ROOT / a.scenario).resolve())
    got: dict[str, list[dict[str, float]]] = {v: [] for v in VARIANTS}
    counts: set[str] = set()
    header = machine()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.runs):
            for name in (("secure", "insecure") if i % 2 == 0 else ("insecure", "secure")):
                figs, c = one_run(scenario, Path(tmp) / f"{name}{i}", VARIANTS[name])
                got[name].append(figs)
                counts.add(json.dumps(c, sort_keys=True))
                print(f"run {i + 1}/{a.runs} {name}: {figs['realtime_factor']:.2f}x, "
                      f"cpu {figs['cpu_s']:.1f} s", file=sys.stderr)
    goals = {round(g["goal_s"], 6) for runs in got.values() for g in runs}
    if len(goals) != 1 or len(counts) != 1:
        raise SystemExit(f"the variants differ (goal times {sorted(goals)}, {len(counts)} "
                         "different message counts): not comparable")
    med = {n: {f: statistics.median(r[f] for r in runs) for f in FIGURES}
           for n, runs in got.items()}
    rows = "\n".join(
        f"| {f} | {med['secure'][f]:.3f} | {med['insecure'][f]:.3f} | "
        f"{med['secure'][f] / med['insecure'][f]:.3f} |" for f in FIGURES)
    total = sum(json.loads(counts.pop()).values())
    body = f"""Command: `.venv/bin/python -m bench.bench_acl --scenario {a.scenario} \
--runs {a.runs}`; {header}.
Default runs (usrpwd identities, the generated access policy in the embedded router)
against `--insecure`, alternated (ABBA), medians of {a.runs}; both reach the goal at
{goals.pop():.2f} s of simulated time with the same {total} messages (every category).
cpu_s: CPU time of the orchestrator (with its router) and all fleet processes [s].

| figure | secure | insecure | secure / insecure |
|---|---:|---:|---:|
{rows}
"""
    print(body)
    if a.write is not None:
        replace_section(a.write, HEADING, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
