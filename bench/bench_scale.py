"""Fleet-size benchmark: generated c x n grids run in lockstep by the stock orchestrator, each
with robots forked from the zygote and (paired, in the same session) exec'd, next to a null
fleet of the same size (bench_floor, groups of n) as the reference.

Per size and start method: start-up (report.json `startup_s`: launch to the first ground
truth), PSS and USS per robot process (median and max over the robots, read from
/proc/PID/smaps_rollup by the orchestrator: report.json `memory`), CPU per robot per tick
and lockstep robot-ticks per second. CPU is read here from /proc/PID/stat (utime + stime)
of every robot process each time the orchestrator prints a progress line; the window runs
from the first progress line to the last, so start-up and shutdown are left out, and
ticks = simulated seconds in the window x control_hz. Robot-ticks/s = robots x ticks /
wall seconds of the window. The fleet runs without a recorder (--no-record), as the null
fleet has none; robots then build no Telemetry.

Usage: .venv/bin/python -m bench.bench_scale [--sizes 4x4,8x4,16x4,32x4] [--duration 3]
       [--starts fork,exec] [--null-ticks 200] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench._md import machine, replace_section
from bench.bench_floor import null_fleet
from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Fleet size (bench_scale)"
_PROGRESS = re.compile(r"t=\s*([0-9.]+)/")
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _children(pid: int) -> list[int]:
    """Direct children of `pid` (/proc/PID/task/*/children)."""
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def _robot_pids(orch: int) -> dict[str, int]:
    """Robot process name -> pid among the orchestrator's children, by the log file their
    stdout goes to (logs/robot-<id>.log: the same for a forked and an exec'd robot)."""
    out: dict[str, int] = {}
    for pid in _children(orch):
        try:
            target = os.readlink(f"/proc/{pid}/fd/1")
        except OSError:
            continue
        name = Path(target).stem
        if name.startswith("robot-"):
            out[name] = pid
    return out


def _cpu_s(pid: int) -> float | None:
    """utime + stime of `pid` [s], None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


@dataclass
class Sample:
    wall: float  # [s] monotonic
    sim: float  # simulated time of the progress line [s]
    cpu: dict[str, float] = field(default_factory=dict)  # robot -> CPU [s]


def _watch(proc: subprocess.Popen[str], robots: int, samples: list[Sample],
           warnings: list[str]) -> None:
    """Read the orchestrator's progress lines; at each, sample every robot's CPU time.
    Other lines of its stderr (e.g. a fork that fell back to exec) go to `warnings`."""
    pids: dict[str, int] = {}
    if proc.stderr is None:
        return
    for line in proc.stderr:
        if "fork start" in line or "error" in line:
            warnings.append(line.strip())
        m = _PROGRESS.search(line)
        if not m:
            continue
        if len(pids) < robots:
            pids = _robot_pids(proc.pid)
        s = Sample(time.monotonic(), float(m.group(1)))
        for name, pid in pids.items():
            c = _cpu_s(pid)
            if c is not None:
                s.cpu[name] = c
        samples.append(s)


def run_fleet(toml: Path, out: Path, start: str, robots: int, control_hz: float,
              duration_s: float) -> dict[str, Any]:
    """One lockstep run of the stock orchestrator; its figures (module docstring)."""
    cmd = [sys.executable, "orchestrator.py", "run", str(toml), "--out", str(out),
           "--no-figures", "--no-record", "--start", start, "--set", f"duration_s={duration_s}"]
    samples: list[Sample] = []
    warnings: list[str] = []
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    watcher = threading.Thread(target=_watch, args=(proc, robots, samples, warnings),
                               daemon=True)
    watcher.start()
    code = proc.wait(timeout=3600)
    watcher.join(timeout=10)
    rep = json.loads((out / "report.json").read_text())
    rm = rep["memory"]["by_role"]["robot"]
    row: dict[str, Any] = {"start": start, "exit": code, "startup_s": rep["startup_s"],
                           "pss_median_mib": rm["pss_median_mib"], "pss_max_mib": rm["pss_max_mib"],
                           "uss_median_mib": rm["uss_median_mib"], "uss_max_mib": rm["uss_max_mib"],
                           "realtime_factor": rep["realtime_factor"],
                           "exec_fallbacks": sum("fork start of" in w for w in warnings)}
    if len(samples) >= 2:
        a, b = samples[0], samples[-1]
        ticks = (b.sim - a.sim) * control_hz
        per = [(b.cpu[n] - a.cpu[n]) * 1e3 / ticks for n in a.cpu if n in b.cpu]
        row["window_ticks"] = round(ticks)
        row["cpu_ms_per_robot_tick"] = float(np.median(per)) if per else None
        row["robot_ticks_per_s"] = robots * ticks / (b.wall - a.wall)
    return row


def _parse_sizes(text: str) -> list[tuple[int, int]]:
    out = []
    for part in text.split(","):
        c, _, n = part.strip().partition("x")
        out.append((int(c), int(n)))
    return out


def _table(rows: list[dict[str, Any]]) -> str:
    head = ("| fleet | start | start-up [s] | PSS/robot median (max) [MiB] | USS/robot median "
            "(max) [MiB] | CPU/robot/tick [ms] | robot-ticks/s | exit |\n"
            "|---|---|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        if r["start"] == "null":
            lines.append(f"| {r['size']} | null fleet | - | - | - | "
                         f"{r['cpu_ms_per_robot_tick']:.2f} | {r['robot_ticks_per_s']:.0f} | - |")
            continue
        cpu = r.get("cpu_ms_per_robot_tick")
        rts = r.get("robot_ticks_per_s")
        lines.append(
            f"| {r['size']} | {r['start']} | {r['startup_s']} | {r['pss_median_mib']} "
            f"({r['pss_max_mib']}) | {r['uss_median_mib']} ({r['uss_max_mib']}) | "
            f"{'-' if cpu is None else f'{cpu:.2f}'} | {'-' if rts is None else f'{rts:.0f}'} "
            f"| {r['exit']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="4x4,8x4,16x4,32x4")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--starts", default="fork,exec")
    ap.add_argument("--null-ticks", type=int, default=200)
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    a = ap.parse_args(argv)
    info = machine()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench_scale-") as tmp:
        for c, n in _parse_sizes(a.sizes):
            data = generate_grid_scenario(c, n)
            toml = write_scenario_toml(data, Path(tmp) / f"grid_{c}x{n}.toml")
            hz = float(data.get("rates", {}).get("control_hz", 20.0))
            for start in a.starts.split(","):
                r = run_fleet(toml, Path(tmp) / f"{c}x{n}-{start}", start, c * n, hz,
                              a.duration)
                rows.append({"size": f"{c}x{n}", "load": os.getloadavg()[0], **r})
                print(json.dumps(rows[-1]), flush=True)
            nf = null_fleet(c * n, a.null_ticks, n)
            rows.append({"size": f"{c}x{n}", "start": "null", "load": os.getloadavg()[0],
                         "cpu_ms_per_robot_tick": nf["cpu_ms_per_robot_tick"],
                         "robot_ticks_per_s": c * n * nf["ticks_per_s"]})
            print(json.dumps(rows[-1]), flush=True)
    cmd = (f".venv/bin/python -m bench.bench_scale --sizes {a.sizes} --duration {a.duration:g} "
           f"--starts {a.starts} --null-ticks {a.null_ticks} --write BENCHMARKS.md")
    loads = ", ".join(f"{r['size']} {r['start']}: {r['load']:.1f}" for r in rows)
    text = f"""Command: `{cmd}`

Machine: {info}; load average after each run: {loads}.

Generated grids (fleet.scenario.generate, groups of {_parse_sizes(a.sizes)[0][1]}), lockstep,
{a.duration:g} s simulated, no recorder, stock orchestrator (`orchestrator.py run --start
fork|exec`); the null fleet (bench_floor, same robots in groups of the same size, raw bytes,
{a.null_ticks} ticks) ran in the same session right after each size. How each figure is
read: bench/bench_scale.py's docstring.

{_table(rows)}
"""
    print(f"## {HEADING}\n\n{text}")
    if a.write:
        replace_section(Path(a.write), HEADING, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
