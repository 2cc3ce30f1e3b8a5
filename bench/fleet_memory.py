"""Where a robot process's memory goes, at one moment of a lockstep run: for every robot,
its OS threads (by name, digits stripped: Python threads show as "python", Zenoh's as
rx/tx/app/net, its shared-memory watchdogs as "Watchdog ..."), PSS and USS
(/proc/PID/smaps_rollup) and its private memory (Private_Clean + Private_Dirty of
/proc/PID/smaps) by kind of mapping: [heap] (brk), anonymous (mmap: thread stacks, malloc
arenas, Python's obmalloc arenas, large allocations), file-backed, [stack]. Leaders (each
group's first robot) and members apart, medians. Used to find why a robot grew with the
fleet (BENCHMARKS.md "Fleet size (bench_scale)").

The run is the stock orchestrator's (fork start, no recorder) on a generated c x n grid,
started from `--tree` (a checkout: the current one by default, or e.g. a worktree of an
older revision for a before/after figure); the sample is taken at the first progress
line at or after `--at` simulated seconds.

Usage: .venv/bin/python -m bench.fleet_memory --size 32x4 [--at 1.0] [--duration 4]
       [--tree DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.bench_scale import _robot_pids
from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml

ROOT = Path(__file__).resolve().parent.parent
_PROGRESS = re.compile(r"t=\s*([0-9.]+)/")
_VMA = re.compile(r"^[0-9a-f]+-[0-9a-f]+ ")


def _threads(pid: int) -> dict[str, int]:
    out: dict[str, int] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = re.sub(r"[-_:]?\d+$", "", f.read().strip())
        except OSError:
            continue
        out[name] = out.get(name, 0) + 1
    return out


def _private_by_kind(pid: int) -> dict[str, int]:
    """Private KiB by kind of mapping ([heap], anon, file, [stack], other [..])."""
    out: dict[str, int] = {}
    kind = "anon"
    with open(f"/proc/{pid}/smaps") as f:
        for line in f:
            if _VMA.match(line):
                parts = line.split()
                name = parts[5] if len(parts) > 5 else ""
                kind = ("anon" if not name else "file" if name.startswith("/") else name)
            elif line.startswith(("Private_Clean:", "Private_Dirty:")):
                out[kind] = out.get(kind, 0) + int(line.split()[1])
    return out


def _rollup(pid: int) -> tuple[int, int]:
    """(PSS, USS) [KiB]."""
    vals: dict[str, int] = {}
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 2 and parts[1].isdigit():
                vals[parts[0].rstrip(":")] = int(parts[1])
    return vals["Pss"], vals["Private_Clean"] + vals["Private_Dirty"]


def sample(orch_pid: int) -> list[dict[str, Any]]:
    rows = []
    for name, pid in sorted(_robot_pids(orch_pid).items()):
        try:
            pss, uss = _rollup(pid)
            rows.append({"name": name, "threads": _threads(pid), "pss_kib": pss,
                         "uss_kib": uss, "private_kib": _private_by_kind(pid)})
        except (OSError, KeyError):  # gone meanwhile
            continue
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians [MiB, threads] of leaders (names ending in r0) and of members."""
    out: dict[str, Any] = {}
    for part, sel in (("leaders", True), ("members", False)):
        rs = [r for r in rows if r["name"].endswith("r0") == sel]
        if not rs:
            continue
        kinds = sorted({k for r in rs for k in r["private_kib"]})
        out[part] = {
            "n": len(rs),
            "os_threads": float(np.median([sum(r["threads"].values()) for r in rs])),
            "python_threads": float(np.median([r["threads"].get("python", 0) for r in rs])),
            "thread_names": rs[0]["threads"],
            "pss_mib": round(float(np.median([r["pss_kib"] for r in rs])) / 1024, 2),
            "uss_mib": round(float(np.median([r["uss_kib"] for r in rs])) / 1024, 2),
            "private_mib": {k: round(float(np.median([r["private_kib"].get(k, 0)
                                                      for r in rs])) / 1024, 2)
                            for k in kinds},
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--size", default="32x4")
    ap.add_argument("--at", type=float, default=1.0, help="simulated time of the sample [s]")
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--tree", default=str(ROOT), help="checkout to run the fleet from")
    a = ap.parse_args(argv)
    c, _, n = a.size.partition("x")
    with tempfile.TemporaryDirectory(prefix="fleet_memory-") as tmp:
        toml = write_scenario_toml(generate_grid_scenario(int(c), int(n)),
                                   Path(tmp) / "grid.toml")
        cmd = [sys.executable, "orchestrator.py", "run", str(toml), "--out",
               str(Path(tmp) / "run"), "--no-record", "--no-figures", "--set",
               f"duration_s={a.duration}"]
        proc = subprocess.Popen(cmd, cwd=a.tree, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        rows: list[dict[str, Any]] = []
        if proc.stderr is None:  # for the type checker: stderr=PIPE above
            raise RuntimeError("no stderr pipe")
        for line in proc.stderr:
            m = _PROGRESS.search(line)
            if m and not rows and float(m.group(1)) >= a.at:
                rows = sample(proc.pid)
        proc.wait()
        rep = json.loads((Path(tmp) / "run" / "report.json").read_text())
    print(json.dumps({"size": a.size, "tree": a.tree, "startup_s": rep["startup_s"],
                      "load": os.getloadavg()[0], **summary(rows)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
