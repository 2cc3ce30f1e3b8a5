"""Runtime benchmark: lockstep speed, control latency, start-up and memory of a whole fleet.

Runs `orchestrator.py run` (real processes, real Zenoh) several times on one scenario and
reports medians over the repetitions:
- realtime factor: simulated seconds per wall second from Control(start) to the final truth
  (target for paper_s1 lockstep: >= 10x);
- control latency: own pose received to command published, p50/p99 over every control step
  of every robot (target p99 <= 2 ms);
- start-up: launch to the first ground-truth message (target <= 3 s);
- peak resident memory of each robot process (VmHWM; target <= 60 MB).

    .venv/bin/python -m bench.bench_runtime --runs 5 --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from analysis.report_model import Report
from bench._md import machine, replace_section

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Runtime (lockstep fleet)"


def one_run(scenario: str, out: Path, record: bool, extra: list[str]) -> Report:
    cmd = [sys.executable, str(ROOT / "orchestrator.py"), "run", scenario, "--out", str(out),
           "--no-progress", *([] if record else ["--no-record"]), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
    if p.returncode != 0:
        raise SystemExit(f"run failed ({p.returncode}): {p.stderr[-2000:]}")
    return Report.model_validate(json.loads((out / "report.json").read_text()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--record", action="store_true", help="keep the recorder on")
    ap.add_argument("--write", type=Path, default=None)
    a = ap.parse_args(argv)
    info = machine()
    rows: list[Report] = []
    with tempfile.TemporaryDirectory() as d:
        for i in range(a.runs):
            r = one_run(a.scenario, Path(d) / f"r{i}", a.record, [])
            rows.append(r)
            print(f"run {i}: factor {r.realtime_factor}x, start-up {r.startup_s} s, "
                  f"latency p99 {r.control_latency_ms.p99} ms", file=sys.stderr)

    def med(field: Callable[[Report], float | None]) -> float:
        vals = [field(r) for r in rows]
        return float(statistics.median(v for v in vals if v is not None))

    factor = med(lambda r: r.realtime_factor)
    lat50 = med(lambda r: r.control_latency_ms.median)
    lat99 = med(lambda r: r.control_latency_ms.p99)
    start = med(lambda r: r.startup_s)
    mem = med(lambda r: r.memory.robot_max_mib)
    sim = rows[0].sim_time_s
    verdict = {
        "factor": "met" if factor >= 10 else "NOT met",
        "latency": "met" if lat99 <= 2.0 else "NOT met",
        "startup": "met" if start <= 3.0 else "NOT met",
        "memory": "met" if mem * 1.048576 <= 60 else "NOT met",  # MiB -> MB
    }
    body = f"""Command: `.venv/bin/python -m bench.bench_runtime --scenario {a.scenario} --runs \
{a.runs}{' --record' if a.record else ''} --write BENCHMARKS.md`

Machine: {info}. Shared and noisy: medians over {a.runs} runs made one after another.
Each run: {len(rows[0].processes)} OS processes, {sim:.1f} s of simulated time, lockstep,
recorder {'on' if a.record else 'off'}.

| figure | median over runs | target | |
|---|---:|---:|---|
| realtime factor (sim s / wall s, start to goal) | {factor:.1f}x | >= 10x | {verdict['factor']} |
| control latency p50 (pose in -> command out) | {lat50:.2f} ms | | |
| control latency p99 | {lat99:.2f} ms | <= 2 ms | {verdict['latency']} |
| start-up (launch -> first ground truth) | {start:.2f} s | <= 3 s | {verdict['startup']} |
| peak RSS of a robot process (VmHWM) | {mem:.1f} MiB ({mem * 1.048576:.1f} MB) | <= 60 MB | \
{verdict['memory']} |

Per run (factor, start-up s, latency p99 ms): {', '.join(
    f"({r.realtime_factor}, {r.startup_s}, {r.control_latency_ms.p99})"
    for r in rows)}.

Reading (the floor under each figure: "Floor (null fleet, bare process)" below):
- The fleet is CPU-bound on 2 cores (6 processes plus the orchestrator's router; the
  recorder adds a 7th, see "Recording overhead"). A null fleet with the same processes,
  message pattern, QoS and router but no code of ours runs near 29x: our Python per tick
  (decoding, the mailbox, the trust policy, the QP, bookkeeping) is what costs the rest.
- Control latency is measured from the pose callback to the command put. In lockstep it
  includes the barrier with the graph neighbours (a robot waits for every neighbour's state
  of the same tick), so it measures the slowest neighbour's scheduling on the shared cores
  as well as the robot's own work; the null fleet's p99 is already about 2 ms.
- Peak RSS counts the shared libraries (numpy, zenoh, pydantic, piqp) in every process; a
  bare process with that stack, one pydantic model and one Zenoh session is already at about
  56 MiB (floor section), so our own code and models add about 5 MiB. During a run,
  `awk '/^(Rss|Pss):/' /proc/PID/smaps_rollup` for a robot process showed Rss 64 MiB,
  Pss 33 MiB: the memory each extra robot really costs is about half its RSS.
"""
    print(body)
    if a.write is not None:
        replace_section(a.write, HEADING, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
