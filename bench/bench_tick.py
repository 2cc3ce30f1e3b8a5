"""The lockstep tick of the plant, the camera and the orchestrator, paired against another
checkout (issue 15): CPU per control tick of each process and the wall time per tick of
the whole lockstep run, runs alternated ABBA in one session so that both revisions see the
same load on this shared machine.

A run's steady window is the simulated time between its first and its last progress line
(start-up and shutdown left out); CPU is read from /proc/PID/stat of the orchestrator and
every process below it (forked fleet processes are re-parented to it) at those lines.

    git worktree add /tmp/base <commit>
    .venv/bin/python -m bench.bench_tick --other /tmp/base --pairs 4 [--write BENCHMARKS.md]

`--trace` adds the latency chain of a tick (median of the steady ticks, one traced run per
checkout; bench/tick_trace/sitecustomize.py timestamps every publish and every callback
entry of every process): plant Truth put -> camera callback -> last Pose put -> last
Command put -> plant's last Command callback -> Truth put. `--micro` times the per-tick
pieces of the plant and camera in this process (no Zenoh).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._md import machine, replace_section

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Plant and camera tick (issue 15)"
ROLES = (("agents", "-m agents"), ("plant", "-m plant_sim"), ("camera", "-m camera_sim"),
         ("recorder", "-m recorder"), ("zygote", "orchestration.zygote"),
         ("orchestrator", "orchestrator.py"))
TCK = os.sysconf("SC_CLK_TCK")
PROGRESS = re.compile(r"t=\s*([0-9.]+)/")


def _run_pids(pid: int, out: Path) -> list[int]:
    """The orchestrator `pid` and every process whose command line names the run's folder
    `out` (each fleet process gets its scenario file there). /proc/PID/task/*/children was
    not reliable for this: under load a snapshot now and then missed a process."""
    mark = f"{out}/"
    found = [pid]
    for name in os.listdir("/proc"):
        if name.isdigit() and int(name) != pid:
            with contextlib.suppress(OSError):
                if mark in Path(f"/proc/{name}/cmdline").read_text():
                    found.append(int(name))
    return found


def _cpu(pid: int) -> tuple[float, str] | None:
    """(user + system CPU [s], role) of a process, None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        cmd = Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return None
    role = next((r for r, pat in ROLES if pat in cmd), "other")
    return (int(fields[11]) + int(fields[12])) / TCK, role


ZENOH_THREAD = re.compile(r"^(rx|tx|acc|app|net)-\d+$")  # Tokio worker names of zenoh


def _threads(pid: int) -> dict[str, float]:
    """CPU [s] of a process's threads: "zenoh" (its runtime's workers) and "python" (the
    interpreter's threads, which keep the process's name)."""
    out = {"zenoh": 0.0, "python": 0.0}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tasks:
        with contextlib.suppress(OSError):
            f = Path(f"/proc/{pid}/task/{t}/stat").read_text().rsplit(")", 1)[1].split()
            name = Path(f"/proc/{pid}/task/{t}/comm").read_text().strip()
            out["zenoh" if ZENOH_THREAD.match(name) else "python"] += (
                (int(f[11]) + int(f[12])) / TCK)
    return out


def one_run(tree: Path, scenario: str, out: Path, control_hz: float,
            env: dict[str, str] | None = None) -> dict[str, float]:
    """One lockstep run from checkout `tree`: wall ms per tick and CPU ms per tick by role
    (agents: per robot process) in the steady window."""
    cmd = [sys.executable, "orchestrator.py", "run", scenario, "--out", str(out),
           "--no-record", "--no-figures"]
    p = subprocess.Popen(cmd, cwd=tree, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                         text=True, env=env)
    stderr = p.stderr
    if stderr is None:
        raise RuntimeError("no stderr pipe")  # cannot happen: stderr=PIPE
    snaps: list[tuple[float, float, dict[int, tuple[float, str]],
                      dict[int, dict[str, float]]]] = []
    buf = ""
    for ch in iter(lambda: stderr.read(1), ""):
        buf += ch
        if ch in "\r\n":
            m = PROGRESS.search(buf)
            if m:
                got = {q: s for q in _run_pids(p.pid, out) if (s := _cpu(q)) is not None}
                threads = {q: _threads(q) for q, (_, r) in got.items()
                           if r in ("plant", "camera", "orchestrator")}
                snaps.append((float(m.group(1)), time.monotonic(), got, threads))
            buf = ""
    if p.wait() != 0 or len(snaps) < 2:
        raise SystemExit(f"run in {tree} failed ({p.returncode}): see {out}")
    (t0, w0, a, ta), (t1, w1, b, tb) = snaps[0], snaps[-1]
    for role in ("plant", "camera", "orchestrator", "agents"):
        if not any(r == role and q in a for q, (_, r) in b.items()):
            raise RuntimeError(f"run in {tree}: no {role} process seen in both snapshots")
    ticks = (t1 - t0) * control_hz
    by: dict[str, float] = collections.defaultdict(float)
    n: collections.Counter[str] = collections.Counter()
    for q, (cpu, role) in b.items():
        if q in a:
            by[role] += cpu - a[q][0]
            n[role] += 1
    res = {f"{r}_ms": by[r] / ticks * 1e3 / (n[r] if r == "agents" else 1)
           for r in ("plant", "camera", "orchestrator", "agents")}
    res["total_ms"] = sum(by.values()) / ticks * 1e3
    res["wall_ms"] = (w1 - w0) / ticks * 1e3
    for q, cls in tb.items():
        if q in ta:
            for k, v in cls.items():
                res[f"{b[q][1]}_{k}_ms"] = (v - ta[q][k]) / ticks * 1e3
    return res


FIGURES = (("wall_ms", "wall per tick (whole run)"), ("plant_ms", "plant CPU per tick"),
           ("camera_ms", "camera CPU per tick"), ("orchestrator_ms", "orchestrator CPU per tick"),
           ("agents_ms", "robot CPU per tick (each)"), ("total_ms", "all processes CPU per tick"))


def git_head(tree: Path) -> str:
    p = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                       capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "-uno"],
                           capture_output=True, text=True).stdout.strip()
    return (p.stdout.strip() or "?") + (" + uncommitted changes" if dirty else "")


def paired(trees: dict[str, Path], scenario: str, pairs: int, control_hz: float,
           tmp: Path) -> dict[str, list[dict[str, float]]]:
    got: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    names = list(trees)
    for i in range(pairs):
        # ABBA: each pair runs both orders, so a load trend hits both arms alike
        for name in (names if i % 2 == 0 else names[::-1]):
            try:
                r = one_run(trees[name], scenario, tmp / f"{name}{i}", control_hz)
            except RuntimeError as exc:  # a snapshot missed a process: run it again
                print(f"{exc}; again", file=sys.stderr)
                r = one_run(trees[name], scenario, tmp / f"{name}{i}b", control_hz)
            got[name].append(r)
            print(f"pair {i + 1}/{pairs} {name}: wall {r['wall_ms']:.2f} ms/tick, plant "
                  f"{r['plant_ms']:.2f}, camera {r['camera_ms']:.2f}, orchestrator "
                  f"{r['orchestrator_ms']:.2f} ms CPU/tick, load "
                  f"{os.getloadavg()[0]:.1f}", file=sys.stderr)
    return got


def table(got: dict[str, list[dict[str, float]]]) -> str:
    this, other = got["this"], got["other"]
    rows = []
    for key, label in FIGURES:
        a = statistics.median(r[key] for r in this)
        b = statistics.median(r[key] for r in other)
        # ratio of each pair's runs, then their geometric mean: the pairs alternate the
        # order (ABBA), so a cost of running first or second cancels out of it (a median
        # does not: seen here, the first run of each pair was the slow one for a while)
        ratio = statistics.geometric_mean(
            x[key] / y[key] for x, y in zip(this, other, strict=True) if x[key] > 0 < y[key])
        rows.append(f"| {label} [ms] | {a:.3f} | {b:.3f} | {ratio:.3f} |")
    return ("| figure | this (median) | other (median) | this / other (geometric mean of the "
            "pair ratios) |\n"
            "|---|---:|---:|---:|\n" + "\n".join(rows))


def thread_table(got: dict[str, list[dict[str, float]]]) -> str:
    rows = []
    for role in ("plant", "camera", "orchestrator"):
        for cls, label in (("python", "Python threads"), ("zenoh", "Zenoh's threads")):
            key = f"{role}_{cls}_ms"
            a = statistics.median(r.get(key, 0.0) for r in got["this"])
            b = statistics.median(r.get(key, 0.0) for r in got["other"])
            rows.append(f"| {role}: {label} | {a:.3f} | {b:.3f} |")
    return ("CPU per tick by thread (medians of the same runs; /proc/PID/task, 10 ms clock "
            "ticks):\n\n| process: threads | this [ms] | other [ms] |\n|---|---:|---:|\n"
            + "\n".join(rows))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_tick")
    ap.add_argument("--other", type=Path, help="the other checkout (e.g. a git worktree)")
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--pairs", type=int, default=4, help="runs per checkout, alternated")
    ap.add_argument("--trace", action="store_true", help="also the latency chain of a tick")
    ap.add_argument("--micro", action="store_true", help="also the in-process piece timings")
    ap.add_argument("--notes", type=Path, default=None,
                    help="a markdown file whose text goes first in the section (analysis)")
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    a = ap.parse_args(argv)
    if a.pairs < 1:
        ap.error(f"--pairs = {a.pairs}: must be >= 1")
    parts = [a.notes.read_text().strip()] if a.notes is not None else []
    parts.append(f"{machine()}.")
    from fleet.scenario import load_scenario

    control_hz = load_scenario(ROOT / a.scenario).rates.control_hz
    scenario = str((ROOT / a.scenario).resolve())
    load0 = os.getloadavg()
    if a.other is not None:
        other = a.other.resolve()
        if not (other / "orchestrator.py").is_file():
            ap.error(f"--other {other}: no orchestrator.py there")
        trees = {"this": ROOT, "other": other}
        with tempfile.TemporaryDirectory() as tmp:
            got = paired(trees, scenario, a.pairs, control_hz, Path(tmp))
            chains = ({n: trace_chain(t, scenario, Path(tmp) / f"trace-{n}")
                       for n, t in trees.items()} if a.trace else None)
        load1 = os.getloadavg()
        parts.append(
            f"Command: `.venv/bin/python -m bench.bench_tick --other OTHER --scenario "
            f"{a.scenario} --pairs {a.pairs}{' --trace' if a.trace else ''}"
            f"{' --micro' if a.micro else ''}` (OTHER: `git worktree add OTHER "
            f"{git_head(other)}`). This checkout: {git_head(ROOT)}. Lockstep, no recorder; "
            f"{a.pairs} runs per checkout alternated ABBA; steady window between the first "
            f"and the last progress line; load average (1, 5, 15 min) "
            f"{load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f} at start, "
            f"{load1[0]:.1f}/{load1[1]:.1f}/{load1[2]:.1f} at the end.\n\n" + table(got))
        parts.append(thread_table(got))
        if chains is not None:
            parts.append(chain_table(chains))
    if a.micro:
        from bench import tick_micro

        parts.append(tick_micro.report())
    body = "\n\n".join(parts)
    print(body)
    if a.write is not None:
        replace_section(a.write, HEADING, body)
    return 0


# -- latency chain ---------------------------------------------------------------------------
TRACER = ROOT / "bench" / "tick_trace"
CHAIN = (("truth_to_camera", "plant Truth put -> camera callback (router hop)"),
         ("camera", "camera callback -> its last Pose put"),
         ("robots", "last Pose put -> last Command put (robots)"),
         ("command_hop", "last Command put -> plant's last Command callback"),
         ("plant", "plant's last Command callback -> Truth put returned"),
         ("tick", "= one tick"))


def trace_chain(tree: Path, scenario: str, out: Path) -> dict[str, float]:
    """One traced run from `tree`; medians [us] of the hops of the steady ticks."""
    tdir = out.with_suffix(".trace")
    tdir.mkdir(parents=True)
    env = dict(os.environ, TICK_TRACE=str(tdir),
               PYTHONPATH=os.pathsep.join([str(TRACER), str(tree)]))
    subprocess.run([sys.executable, "orchestrator.py", "run", scenario, "--out", str(out),
                    "--no-record", "--no-figures", "--no-progress"], cwd=tree, env=env,
                   check=True, capture_output=True)
    return chain_medians(tdir)


def _events(path: Path) -> tuple[str, dict[tuple[str, str], list[int]]]:
    lines = path.read_text().splitlines()
    ev: dict[tuple[str, str], list[int]] = collections.defaultdict(list)
    for line in lines[1:]:
        t, e, key = line.split(" ", 2)
        short = key.split("/r/", 1)[1] if "/r/" in key else key.rsplit("/", 1)[-1]
        ev[(e, short)].append(int(t))
    return lines[0].split()[-1], ev


def chain_medians(tdir: Path) -> dict[str, float]:
    procs: dict[str, list[dict[tuple[str, str], list[int]]]] = collections.defaultdict(list)
    for f in tdir.iterdir():
        role, ev = _events(f)
        procs[role].append(ev)
    plant, cam = procs["plant_sim"][0], procs["camera_sim"][0]
    rids = sorted({k[1].split("/")[0] for k in plant if k[0] == "C0" and k[1].endswith("/cmd")})
    robots = {}
    for ev in procs["agents"]:
        own = next(k[1].split("/")[0] for k in ev if k[0] == "P1" and k[1].endswith("/cmd"))
        robots[own] = ev
    truth_out = plant[("P1", "truth")]
    cam_in = cam[("C0", "truth")]
    pose_out = [cam[("P1", f"{r}/pose")] for r in rids]
    cmd_out = [robots[r][("P1", f"{r}/cmd")] for r in rids]
    cmd_in = [plant[("C0", f"{r}/cmd")] for r in rids]
    n = min(len(truth_out) - 1, len(cam_in), *(len(x) for x in pose_out + cmd_out + cmd_in))
    seg: dict[str, list[int]] = collections.defaultdict(list)
    for k in range(int(n * 0.3), int(n * 0.95)):  # steady ticks (ordinal: one of each per tick)
        last_pose = max(p[k] for p in pose_out)
        last_cmd = max(c[k] for c in cmd_out)
        last_in = max(c[k] for c in cmd_in)
        seg["truth_to_camera"].append(cam_in[k] - truth_out[k])
        seg["camera"].append(last_pose - cam_in[k])
        seg["robots"].append(last_cmd - last_pose)
        seg["command_hop"].append(last_in - last_cmd)
        seg["plant"].append(truth_out[k + 1] - last_in)
        seg["tick"].append(truth_out[k + 1] - truth_out[k])
    return {k: statistics.median(v) / 1e3 for k, v in seg.items()}


def chain_table(chains: dict[str, dict[str, float]]) -> str:
    rows = "\n".join(f"| {label} | {chains['this'][k]:.0f} | {chains['other'][k]:.0f} |"
                     for k, label in CHAIN)
    return ("Latency chain of a lockstep tick (one traced run per checkout, median over its "
            "steady ticks, us; the tracer's own timestamps add a few us per hop):\n\n"
            "| hop | this [us] | other [us] |\n|---|---:|---:|\n" + rows)


if __name__ == "__main__":
    raise SystemExit(main())
