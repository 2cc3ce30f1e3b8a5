"""What the recorder adds to a lockstep run: paired runs with and without it, CPU and wall.

Each repetition runs the same scenario (`orchestrator.py run ... --no-figures`) once per arm
(`--no-record`, recording run.mcap, and any `--arm NAME=ARGS` given), in alternating order
(ABBA: a load change on the shared machine hits every arm alike), and keeps from each run:
- sim phase = report.json run_wall_s (Control(start) to the final ground truth: the lockstep
  simulation itself) [s, wall];
- CPU per control tick [ms] of every process of the run (the orchestrator with its embedded
  router, plant, camera, each robot, the recorder), utime + stime from /proc/PID/stat read
  at the orchestrator's progress lines (one per tenth of the scenario): the window runs from
  the second progress line to the last one before the end of the scenario (start-up, the
  first tenth and shutdown left out), ticks = its simulated span x control_hz;
- wall per tick in that window [ms].
Processes are told apart by the log file their stdout goes to (DIR/logs/<name>.log: the
same for a forked and an exec'd child). Medians over the repetitions and each arm's change
against "no recorder" are printed as a markdown section; `--write BENCHMARKS.md` replaces
the section "Recording overhead".

Usage: .venv/bin/python -m bench.bench_recorder [--scenario scenarios/paper_s1.toml]
       [--duration 20] [--reps 6] [--arm 'discard=--recorder-arg=--intake=discard']
       [--base DIR (a worktree of an older revision)] [--notes FILE] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench._md import emit, machine
from bench._proc import children, cpu_s

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Recording overhead"
NONE = "no recorder"
RECORDER = "recorder"
_PROGRESS = re.compile(r"t=\s*([0-9.]+)/")
ROLES = ("orchestrator", "plant", "camera", "robots", "recorder")


def _role_of(pid: int) -> str | None:
    """Role of a child of the orchestrator by its stdout's log file (None: not a fleet
    process, e.g. the zygote)."""
    try:
        name = Path(os.readlink(f"/proc/{pid}/fd/1")).stem
    except OSError:
        return None
    if name.startswith("robot-"):
        return "robots"
    return name if name in ("plant", "camera", "recorder") else None


@dataclass
class Run:
    """One run's figures: sim phase [s], window wall per tick [ms], CPU per tick [ms] by
    role (robots summed), the window's ticks."""

    sim_s: float
    wall_ms: float
    cpu_ms: dict[str, float] = field(default_factory=dict)
    ticks: float = 0.0
    total_s: float = 0.0  # the whole command [s, wall]
    whole_cpu_s: float = 0.0  # CPU of the whole command and every process it reaped [s]

    @property
    def total_ms(self) -> float:
        return sum(self.cpu_ms.values())


def _sample(orch: int, roles: dict[int, str]) -> dict[int, float]:
    """CPU [s] of the orchestrator and every fleet child; `roles` learns new children."""
    for pid in children(orch):
        if pid not in roles:
            r = _role_of(pid)
            if r is not None:
                roles[pid] = r
    out: dict[int, float] = {}
    for pid in (orch, *roles):
        c = cpu_s(pid)
        if c is not None:
            out[pid] = c
    return out


def one_run(scenario: str, duration: float, hz: float, out: Path,
            extra: list[str], tree: Path = ROOT) -> Run:
    """One `orchestrator.py run` of the source tree `tree` (its own packages: cwd and
    PYTHONPATH), with its CPU sampled at each progress line."""
    cmd = [sys.executable, str(tree / "orchestrator.py"), "run", scenario, "--set",
           f"duration_s={duration}", "--out", str(out), "--no-figures", *extra]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t_start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=tree, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True, env=env)
    roles: dict[int, str] = {proc.pid: "orchestrator"}
    snaps: list[tuple[float, float, dict[int, float]]] = []
    tail: list[str] = []
    if proc.stderr is None:
        raise RuntimeError("Popen without stderr")
    for line in proc.stderr:
        tail = [*tail[-29:], line]
        m = _PROGRESS.search(line)
        if m and float(m.group(1)) < duration - 1e-6:
            snaps.append((float(m.group(1)), time.monotonic(), _sample(proc.pid, roles)))
    # wait4: the rusage of the orchestrator and of every process it reaped (the fleet's
    # processes, forked or exec'd, are its children: it is their subreaper)
    _pid, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    total = time.monotonic() - t_start
    rp = out / "report.json"
    if not rp.exists():
        raise SystemExit(f"run failed ({proc.returncode}): {''.join(tail)}")
    # plain JSON: an older tree's report may not fit this revision's Report model
    r = json.loads(rp.read_text())
    if r.get("failure") or r.get("run_wall_s") is None:
        raise SystemExit(f"run failed: {r.get('failure') or 'no final ground truth'} ({rp})")
    if len(snaps) < 3:
        raise SystemExit(f"run {out}: fewer than 3 progress lines, no CPU window")
    # from the second line: the first comes with the first ground truth, while processes
    # still finish their start-up (first messages of each kind, channel registration)
    (t0, w0, a), (t1, w1, b) = snaps[1], snaps[-1]
    ticks = (t1 - t0) * hz
    cpu: dict[str, float] = defaultdict(float)
    for pid, c in b.items():
        if pid in a:
            cpu[roles[pid]] += (c - a[pid]) / ticks * 1e3
    return Run(float(r["run_wall_s"]), (w1 - w0) / ticks * 1e3, dict(cpu), ticks, total,
               usage.ru_utime + usage.ru_stime)


def _med(xs: list[float]) -> float:
    return float(np.median(xs))


def _pct(a: float, b: float) -> str:
    return f"{100 * (a / b - 1):+.1f} %"


def table(results: dict[str, list[Run]]) -> list[str]:
    """Markdown rows: medians per arm and each arm against 'no recorder' of its own source
    tree ('X @ rev' against 'no recorder @ rev'; paired: the median of the per-repetition
    ratios)."""
    rows = ["| arm | sim phase [s] | vs none (paired) | CPU/tick all [ms] | vs none (paired) "
            "| wall/tick [ms] | " + " | ".join(f"{r} [ms]" for r in ROLES)
            + " | command [s] | vs none | whole-run CPU [s] | vs none |",
            "|---|---:|---:|---:|---:|---:|" + "---:|" * len(ROLES) + "---:|---:|---:|---:|"]
    for name, runs in results.items():
        _, at, rev = name.partition(" @ ")
        base = results[f"{NONE} @ {rev}" if at else NONE]
        sim_r = _med([r.sim_s / b.sim_s for r, b in zip(runs, base, strict=True)])
        cpu_r = _med([r.total_ms / b.total_ms for r, b in zip(runs, base, strict=True)])
        roles = " | ".join(f"{_med([r.cpu_ms.get(k, 0.0) for r in runs]):.2f}" for k in ROLES)
        tot_r = _med([r.total_s / b.total_s for r, b in zip(runs, base, strict=True)])
        whole_r = _med([r.whole_cpu_s / b.whole_cpu_s for r, b in zip(runs, base, strict=True)])
        rows.append(f"| {name} | {_med([r.sim_s for r in runs]):.2f} | "
                    f"{100 * (sim_r - 1):+.1f} % | {_med([r.total_ms for r in runs]):.2f} | "
                    f"{100 * (cpu_r - 1):+.1f} % | {_med([r.wall_ms for r in runs]):.2f} | "
                    f"{roles} | {_med([r.total_s for r in runs]):.2f} | "
                    f"{100 * (tot_r - 1):+.1f} % | "
                    f"{_med([r.whole_cpu_s for r in runs]):.2f} | {100 * (whole_r - 1):+.1f} % |")
    return rows


def _parse_arm(text: str) -> tuple[str, list[str]]:
    name, sep, args = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"--arm {text!r}: expected NAME=ARGS")
    return name, shlex.split(args)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--hz", type=float, default=20.0, help="the scenario's control rate [Hz]")
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--arm", action="append", default=[], metavar="NAME=ARGS",
                    help="another arm: extra `orchestrator.py run` arguments (recording on)")
    ap.add_argument("--base", type=Path, default=None, metavar="DIR",
                    help="also run 'no recorder' and 'recorder' from the source tree DIR (a "
                    "git worktree of an older revision): its overhead, paired, as 'before'")
    ap.add_argument("--no-default-recorder", action="store_true",
                    help="leave out the plain 'recorder' arm (only 'no recorder' and --arm)")
    ap.add_argument("--write", type=Path, default=None, help="markdown file to update")
    ap.add_argument("--notes", type=Path, default=None,
                    help="markdown appended to the section (the analysis of these figures)")
    a = ap.parse_args(argv)
    scenario = str((ROOT / a.scenario).resolve())
    arms: list[tuple[str, list[str], Path]] = [(NONE, ["--no-record"], ROOT)]
    if not a.no_default_recorder:
        arms.append((RECORDER, [], ROOT))
    arms += [(*_parse_arm(t), ROOT) for t in a.arm]
    if a.base is not None:
        rev = subprocess.run(["git", "-C", str(a.base), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True).stdout.strip() or str(a.base)
        arms += [(f"{NONE} @ {rev}", ["--no-record"], a.base.resolve()),
                 (f"{RECORDER} @ {rev}", [], a.base.resolve())]
    load0 = Path("/proc/loadavg").read_text().split()[:3]
    head = machine()
    tmp = Path(tempfile.mkdtemp(prefix="bench_recorder-"))
    results: dict[str, list[Run]] = {name: [] for name, _, _ in arms}
    for rep in range(a.reps):
        for name, extra, tree in (arms if rep % 2 == 0 else arms[::-1]):
            out = tmp / f"{re.sub(r'[^a-z0-9]+', '_', name)}-{rep}"
            r = one_run(scenario, a.duration, a.hz, out, extra, tree)
            results[name].append(r)
            print(f"rep {rep} {name}: sim {r.sim_s:.2f} s, CPU/tick {r.total_ms:.2f} ms, "
                  + ", ".join(f"{k} {v:.2f}" for k, v in sorted(r.cpu_ms.items())),
                  file=sys.stderr, flush=True)
    load1 = Path("/proc/loadavg").read_text().split()[:3]
    rel = a.scenario
    cmd = (f".venv/bin/python -m bench.bench_recorder --scenario {rel} --duration "
           f"{a.duration:g} --reps {a.reps}" + "".join(f" --arm {shlex.quote(t)}" for t in a.arm)
           + (f" --base {a.base}" if a.base is not None else "")
           + (" --no-default-recorder" if a.no_default_recorder else "")
           + (f" --notes {a.notes}" if a.notes is not None else "") + " --write BENCHMARKS.md")
    per_rep = "; ".join(f"{n}: " + ", ".join(f"{r.sim_s:.2f}/{r.total_ms:.1f}" for r in rs)
                        for n, rs in results.items())
    body = "\n".join([
        f"Command: `{cmd}`", "",
        f"Machine: {head}; load average (1, 5, 15 min) {' '.join(load0)} at start, "
        f"{' '.join(load1)} at the end. Lockstep {Path(rel).name}, {a.duration:g} s of "
        f"simulated time, {a.reps} repetitions of every arm in alternating order (ABBA).", "",
        *table(results), "",
        "Medians over the repetitions; 'vs none' is the median of the per-repetition ratios "
        "to the 'no recorder' run of the same repetition. CPU/tick: all processes of the "
        "run in the steady window (start-up and shutdown left out), per control tick; the "
        "role columns are medians of their own (robots: the four summed).", "",
        f"Every repetition (sim phase s / CPU per tick ms): {per_rep}.", "",
        *([a.notes.read_text().strip(), ""] if a.notes is not None else []),
    ])
    emit(HEADING, body, a.write)
    if a.write is not None:
        print(f"updated {a.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
