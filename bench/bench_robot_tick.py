"""CPU per control tick of every fleet process, this checkout against another revision,
paired in one session, next to the null fleet (bench_floor) as the floor reference.

Each repetition runs the same lockstep scenario (`orchestrator.py run ... --no-record`) from
this checkout and from `--other` (e.g. a `git worktree` of an older commit), alternating the
order (ABBA), so that a load change on the shared machine hits both alike. While a run goes,
the CPU time (utime + stime, /proc/PID/stat) of the orchestrator and of every process under
it is read at each of the orchestrator's progress lines; the window runs from the first
progress line to the last (start-up and shutdown left out), and ticks = simulated seconds in
the window x control_hz. Per role (robot, plant, camera, orchestrator with its embedded
router): CPU ms per tick (robots: per robot), and the wall ms per tick and real-time factor
of the window. Medians over the repetitions and the ratios this / other are printed; the
null fleet (same processes and per-tick messages, raw bytes, no work) runs in between, and
the fleet's real-time factor is also given as a share of the null fleet's.

    git worktree add /tmp/base <commit>
    .venv/bin/python -m bench.bench_robot_tick --other /tmp/base --reps 4 --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._md import emit, machine
from bench._proc import cpu_s, process_tree
from bench.bench_floor import null_fleet

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Robot tick (CPU per control tick, paired)"
ROLES = ("robot", "plant", "camera", "orchestrator")
_PROGRESS = re.compile(r"t=\s*([0-9.]+)/")


def _role(cmdline: str) -> str | None:
    if " -m agents" in cmdline:
        return "robot"
    if " -m plant_sim" in cmdline:
        return "plant"
    if " -m camera_sim" in cmdline:
        return "camera"
    if "orchestrator.py" in cmdline:
        return "orchestrator"
    return None


def _snapshot(root: int) -> dict[int, tuple[str, float]]:
    """pid -> (role, CPU s) of the fleet's processes now."""
    out: dict[int, tuple[str, float]] = {}
    for p in process_tree(root):
        try:
            with open(f"/proc/{p}/cmdline") as f:
                role = _role(f.read().replace("\0", " "))
        except OSError:
            continue
        c = cpu_s(p)
        if role is not None and c is not None:
            out[p] = (role, c)
    return out


def one_run(tree: Path, scenario: str, control_hz: float, out: Path) -> dict[str, float]:
    """One lockstep run from checkout `tree`: CPU ms per tick per role in the window."""
    cmd = [sys.executable, str(tree / "orchestrator.py"), "run", scenario, "--out", str(out),
           "--no-record", "--no-figures"]
    proc = subprocess.Popen(cmd, cwd=tree, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(tree)})
    if proc.stderr is None:  # for the type checker: stderr=PIPE always gives one
        raise SystemExit("no stderr pipe")
    snaps: list[tuple[float, float, dict[int, tuple[str, float]]]] = []
    buf = ""
    while True:
        ch = proc.stderr.read(1)
        if not ch:
            break
        if ch in "\r\n":
            m = _PROGRESS.search(buf)
            if m:
                snaps.append((float(m.group(1)), time.monotonic(), _snapshot(proc.pid)))
            buf = ""
        else:
            buf += ch
    if proc.wait() not in (0, 4) or len(snaps) < 2:
        raise SystemExit(f"run in {tree} failed ({proc.returncode}) or printed no progress")
    (t0, w0, a), (t1, w1, b) = snaps[0], snaps[-1]
    ticks = (t1 - t0) * control_hz
    cpu = dict.fromkeys(ROLES, 0.0)
    robots = 0
    for pid, (role, c) in b.items():
        if pid in a:
            cpu[role] += c - a[pid][1]
            robots += role == "robot"
    res = {f"{r}_ms": 1e3 * cpu[r] / ticks for r in ROLES}
    res["robot_ms"] /= max(1, robots)
    res["total_ms"] = 1e3 * sum(cpu.values()) / ticks
    res["wall_ms"] = 1e3 * (w1 - w0) / ticks
    res["rtf"] = (t1 - t0) / (w1 - w0)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--other", required=True, type=Path, help="checkout to compare with")
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--control-hz", type=float, default=20.0)
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--null-ticks", type=int, default=672)
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    a = ap.parse_args(argv)
    started = machine()  # with the load average at the start
    rev = {t: subprocess.run(["git", "-C", str(t), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True).stdout.strip()
           for t in (ROOT, a.other)}
    runs: dict[str, list[dict[str, float]]] = {"this": [], "other": []}
    nulls: list[float] = []
    null_cpu: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.reps):
            order = ("this", "other") if i % 2 == 0 else ("other", "this")
            for arm in order:
                tree = ROOT if arm == "this" else a.other
                runs[arm].append(one_run(tree, a.scenario, a.control_hz, Path(tmp) / f"{arm}{i}"))
                print(arm, {k: round(v, 3) for k, v in runs[arm][-1].items()}, flush=True)
            nf = null_fleet(4, a.null_ticks)
            nulls.append(nf["ticks_per_s"] / a.control_hz)
            null_cpu.append(nf["cpu_ms_per_robot_tick"])
            print("null fleet real-time factor", round(nulls[-1], 2), flush=True)
    load1 = Path("/proc/loadavg").read_text().split()[0]

    def med(arm: str, key: str) -> float:
        return statistics.median(r[key] for r in runs[arm])

    rows = [("robot_ms", "CPU per robot per tick [ms]"), ("plant_ms", "plant CPU per tick [ms]"),
            ("camera_ms", "camera CPU per tick [ms]"),
            ("orchestrator_ms", "orchestrator (router) CPU per tick [ms]"),
            ("total_ms", "all processes, CPU per tick [ms]"),
            ("wall_ms", "wall per tick [ms]"), ("rtf", "real-time factor")]
    table = "\n".join(
        f"| {label} | {med('this', k):.3f} | {med('other', k):.3f} | "
        f"{med('this', k) / med('other', k):.2f} |" for k, label in rows)
    null = statistics.median(nulls)
    cmd = (f".venv/bin/python -m bench.bench_robot_tick --other {a.other} --reps {a.reps} "
           "--write BENCHMARKS.md")
    text = f"""Command: `{cmd}` (this = {rev[ROOT]} plus the working tree, other = {rev[a.other]});
{started}, {load1} at the end.

{a.scenario}, lockstep, no recorder, {a.reps} runs of each revision alternated (ABBA), medians;
CPU per control tick in the steady window between the orchestrator's first and last progress
lines (bench/bench_robot_tick.py docstring).

| figure | this | other | this / other |
|---|---:|---:|---:|
{table}

Null fleet (bench_floor: the same processes and per-tick messages as this revision's
paper_s1, raw bytes), run between the pairs: real-time factor {null:.2f} (runs:
{", ".join(f"{x:.1f}" for x in nulls)}); this revision's fleet runs at
{med('this', 'rtf') / null:.2f} of it, the other at {med('other', 'rtf') / null:.2f}.
A null robot's CPU per tick (its whole process, measured by itself over its tick loop): median
{statistics.median(null_cpu):.3f} ms (runs: {", ".join(f"{x:.2f}" for x in null_cpu)}).
"""
    emit(HEADING, text, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
