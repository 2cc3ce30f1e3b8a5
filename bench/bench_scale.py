"""Fleet-size benchmark: generated c x n grids run by the stock orchestrator, in lockstep
(memory, start-up, CPU, throughput) and in realtime at a given control rate (late
commands, control latency), optionally next to a null fleet of the same size (bench_floor,
groups of n) as the reference.

Lockstep figures per size and start method: start-up (report.json `startup_s`: launch to
the first ground truth), PSS and USS per robot process (median and max over the robots,
and the medians of leaders and of members apart; read from /proc/PID/smaps_rollup by the
orchestrator: report.json `memory`, the largest sample of each process over its life),
CPU per robot per tick and lockstep robot-ticks per second. CPU is read here from
/proc/PID/stat (utime + stime) of every robot process each time the orchestrator prints a
progress line; the window runs from the first progress line to the last, so start-up and
shutdown are left out, and ticks = simulated seconds in the window x control_hz; the
figure is the mean over the robots (the kernel counts CPU in 10 ms clock ticks, too coarse
for a median of 60 ticks), and apart over the groups' leaders and their members, and by
thread (/proc/PID/task: the worker thread that runs the control loop, Zenoh's receive
threads, which also run the direct callbacks that decode and check every message, its send
thread and its others; bench/_proc.py `thread_kind`). Robot-ticks/s = robots x ticks /
wall seconds of the window.
"CPU to first tick": CPU seconds the orchestrator (with its embedded router) and all
robots together had used at the first progress line (start-up plus the first ticks). The
fleet runs without a recorder (--no-record), as the null fleet has none; robots then build
no Telemetry.
"Ellipses/robot/tick": the leaders' ellipse messages delivered over the run (report.json
communication, leader_ellipse delivered_messages) per robot per simulated tick;
"received/robot/tick": every message the robots received (report.json communication
by_edge, receivers robot-*: state, consensus, poses, commands, ellipses, ...) per robot per
simulated tick.
`--sharing all,area`: every size runs under each controller.ellipse_sharing, paired in
the same pass (the order reversed on every second pass); a row's fleet names its sharing
when it is not "all".

Realtime figures (`--realtime-sizes`, `--realtime-hz`): the same grid with
rates.control_hz set (camera and plant rates unchanged), `--mode realtime`. A robot's
control latency is what it measures itself per command (agents.robot: from the arrival of
its camera pose to the publication of its command, wall clock [ms]); it sends the samples
in its final ProcessMetrics, which this benchmark receives on its own Zenoh client session
(the orchestrator listens on a loopback port for it; the run is `--insecure` so that this
client needs no identity). A command is late when its latency exceeds one control period
(1000 / control_hz ms): the next camera pose has been taken by then. A robot that falls
behind acts on its newest pose and skips the older ones, so there can be fewer commands
than robot-ticks (robots x simulated seconds x control_hz); "late or missing" counts
those skipped ticks as late too. Percentiles are over every command of every robot.

Usage: .venv/bin/python -m bench.bench_scale [--sizes 4x4,8x4,16x4,32x4] [--duration 3]
       [--starts fork] [--repeat 1] [--null-ticks 0] [--realtime-sizes 16x4,32x4]
       [--realtime-hz 10] [--realtime-duration 10] [--sharing all,area]
       [--write BENCHMARKS.md]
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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench._md import emit, machine
from bench._proc import children, cpu_s, thread_cpu_s
from bench.bench_floor import null_fleet
from fleet.net.session import ZenohEndpoints, free_loopback_port, open_session
from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml
from fleet.wire.keys import Keys

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Fleet size (bench_scale)"
# the orchestrator's progress line: "[####    ]   4.7 of 5 s ..." (orchestration/progress.py;
# "t= 4.7/5" before it)
_PROGRESS = re.compile(r"(?:t=\s*|\]\s+)([0-9.]+)(?:/| of | s)")
# How long the metrics tap keeps trying to reach the orchestrator's router [s]
_TAP_CONNECT_S = 120.0


def _robot_pids(orch: int) -> dict[str, int]:
    """Robot process name -> pid among the orchestrator's children, by the log file their
    stdout goes to (logs/robot-<id>.log: the same for a forked and an exec'd robot)."""
    out: dict[str, int] = {}
    for pid in children(orch):
        try:
            target = os.readlink(f"/proc/{pid}/fd/1")
        except OSError:
            continue
        name = Path(target).stem
        if name.startswith("robot-"):
            out[name] = pid
    return out


@dataclass
class Sample:
    wall: float  # [s] monotonic
    sim: float  # simulated time of the progress line [s]
    cpu: dict[str, float] = field(default_factory=dict)  # robot -> CPU [s]
    # robot -> thread kind (bench._proc.thread_kind) -> CPU [s]
    threads: dict[str, dict[str, float]] = field(default_factory=dict)
    # the first sample only: CPU [s] of the orchestrator (embedded router) and of every
    # other child by name (zygote, plant, camera), and of all robots together
    startup_cpu: dict[str, float] = field(default_factory=dict)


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
            c = cpu_s(pid)
            if c is not None:
                s.cpu[name] = c
                s.threads[name] = thread_cpu_s(pid)
        if not samples:
            s.startup_cpu = _startup_cpu(proc.pid, s.cpu)
        samples.append(s)


def _startup_cpu(orch: int, robots: dict[str, float]) -> dict[str, float]:
    """CPU [s] spent up to now by the orchestrator, the robots (together) and each other
    child: at the first progress line, what start-up cost (plus the first few ticks)."""
    out = {"orchestrator": cpu_s(orch) or 0.0, "robots": sum(robots.values())}
    for pid in children(orch):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
            name = Path(os.readlink(f"/proc/{pid}/fd/1")).stem
        except OSError:
            continue
        if b"orchestration.zygote" in argv:
            name = "zygote"
        if not name.startswith("robot-"):
            out[name] = cpu_s(pid) or 0.0
    return out


class MetricsTap:
    """The robots' final ProcessMetrics of one run, received on a Zenoh client session to
    the orchestrator's router (module docstring): control latency samples [ms] by robot."""

    def __init__(self, endpoint: str, run_id: str) -> None:
        self._endpoint = endpoint
        self._key = Keys(run_id).metrics("*")
        self._lock = threading.Lock()
        self.latency_ms: dict[str, list[float]] = {}
        self.error: str | None = None
        self._session: zenoh.Session | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._connect, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            m = json.loads(sample.payload.to_bytes())
            if m.get("role") == "robot":
                with self._lock:
                    self.latency_ms[m["name"]] = [
                        float(x) for x in m["samples"].get("control_latency_ms", [])]
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            self.error = f"metrics not read: {exc!r}"

    def _connect(self) -> None:
        """Retry until the router listens (it comes up after the orchestrator's imports)."""
        deadline = time.monotonic() + _TAP_CONNECT_S
        while not self._stop.is_set() and time.monotonic() < deadline:
            try:
                s = open_session(ZenohEndpoints(mode="client", connect=(self._endpoint,)))
            except Exception:  # not listening yet (TransportError)
                time.sleep(0.2)
                continue
            s.declare_subscriber(self._key, self._on_sample)
            self._session = s
            return
        self.error = f"could not reach {self._endpoint}"

    def close(self) -> dict[str, list[float]]:
        self._stop.set()
        self._thread.join(timeout=_TAP_CONNECT_S)
        if self._session is not None:
            self._session.close()
        with self._lock:
            return dict(self.latency_ms)


def _leaders(out: Path) -> set[str]:
    """Process names of the groups' leaders at the start (fleet.scenario; the generated
    grids have no faults, so the leaders stay)."""
    from fleet.scenario import scenario_from_resolved_json

    sc = scenario_from_resolved_json((out / "scenario.resolved.json").read_text())
    return {f"robot-{g.leader}" for g in sc.groups}


def _memory_rows(out: Path, rep: dict[str, Any]) -> dict[str, Any]:
    """PSS/USS per robot [MiB]: median and max over all robots, medians of leaders and of
    members (a group's first robot leads at the start: fleet.scenario)."""
    leaders = _leaders(out)
    mem = rep["memory"]
    row: dict[str, Any] = {}
    for kind in ("pss", "uss"):
        by = {n: v for n, v in mem[f"{kind}_mib"].items() if n.startswith("robot-")}
        lead = [v for n, v in by.items() if n in leaders]
        memb = [v for n, v in by.items() if n not in leaders]
        row[f"{kind}_median_mib"] = float(np.median(list(by.values())))
        row[f"{kind}_max_mib"] = max(by.values())
        row[f"{kind}_leader_median_mib"] = float(np.median(lead)) if lead else None
        row[f"{kind}_member_median_mib"] = float(np.median(memb)) if memb else None
    return row


def _orchestrator(toml: Path, out: Path, start: str, duration_s: float,
                  extra: Sequence[str]) -> list[str]:
    return [sys.executable, "orchestrator.py", "run", str(toml), "--out", str(out),
            "--no-figures", "--no-record", "--start", start, "--set",
            f"duration_s={duration_s}", *extra]


def _ellipse_rows(rep: dict[str, Any], robots: int, control_hz: float) -> dict[str, Any]:
    """Leaders' ellipse messages received per robot per tick (report.json communication,
    the leader_ellipse category: deliveries counted at the receivers)."""
    cat = rep.get("communication", {}).get("by_category", {}).get("leader_ellipse", {})
    ticks = float(rep.get("sim_time_s") or 0.0) * control_hz
    n = cat.get("delivered_messages")
    # every message any robot received (by_edge: "<sender>-><receiver>", receptions only;
    # "bytes" and the dropped:/missing: counts are not messages received)
    got = sum(v for edge, counts in rep.get("communication", {}).get("by_edge", {}).items()
              if edge.partition("->")[2].startswith("robot-")
              for k, v in counts.items() if k != "bytes" and ":" not in k)
    ok = bool(ticks and robots)
    return {"ellipse_msgs_per_robot_tick": n / (robots * ticks)
            if n is not None and ok else None,
            "received_msgs_per_robot_tick": got / (robots * ticks) if ok else None}


def run_fleet(toml: Path, out: Path, start: str, robots: int, control_hz: float,
              duration_s: float, tree: Path = ROOT, extra: Sequence[str] = ()
              ) -> dict[str, Any]:
    """One lockstep run of the stock orchestrator; its figures (module docstring).
    `extra`: more orchestrator arguments (e.g. --set controller.ellipse_sharing=area)."""
    samples: list[Sample] = []
    warnings: list[str] = []
    proc = subprocess.Popen(_orchestrator(toml, out, start, duration_s, extra), cwd=tree,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    watcher = threading.Thread(target=_watch, args=(proc, robots, samples, warnings),
                               daemon=True)
    watcher.start()
    code = proc.wait(timeout=3600)
    watcher.join(timeout=10)
    rep = json.loads((out / "report.json").read_text())
    row: dict[str, Any] = {"mode": "lockstep", "start": start, "exit": code,
                           "startup_s": rep["startup_s"], **_memory_rows(out, rep),
                           "realtime_factor": rep["realtime_factor"],
                           "exec_fallbacks": sum("fork start of" in w for w in warnings),
                           **_ellipse_rows(rep, robots, control_hz)}
    if len(samples) >= 2:
        a, b = samples[0], samples[-1]
        ticks = (b.sim - a.sim) * control_hz
        per = {n: (b.cpu[n] - a.cpu[n]) * 1e3 / ticks for n in a.cpu if n in b.cpu}
        leaders = _leaders(out)
        lead = [v for n, v in per.items() if n in leaders]
        memb = [v for n, v in per.items() if n not in leaders]
        row["window_ticks"] = round(ticks)
        # the mean: utime + stime come in clock ticks (10 ms), too coarse for a median
        row["cpu_ms_per_robot_tick"] = float(np.mean(list(per.values()))) if per else None
        row["cpu_ms_leader"] = float(np.mean(lead)) if lead else None
        row["cpu_ms_member"] = float(np.mean(memb)) if memb else None
        kinds = ("worker", "rx", "tx", "zenoh")
        row["cpu_ms_by_thread"] = {
            k: float(np.mean([(b.threads[n].get(k, 0.0) - a.threads[n].get(k, 0.0)) * 1e3
                              / ticks for n in per if n in a.threads and n in b.threads]))
            for k in kinds} if per else None
        row["robot_ticks_per_s"] = robots * ticks / (b.wall - a.wall)
        row["startup_cpu_s"] = {k: round(v, 2) for k, v in a.startup_cpu.items()}
        row["first_progress_sim_s"] = a.sim
    return row


def run_realtime(toml: Path, out: Path, start: str, control_hz: float,
                 duration_s: float, tree: Path = ROOT, more: Sequence[str] = ()
                 ) -> dict[str, Any]:
    """One realtime run at `control_hz`; late commands and latency (module docstring).
    `more`: more orchestrator arguments."""
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    run_id = f"benchscale{os.getpid()}{int(time.monotonic() * 1e3) % 100000}"
    tap = MetricsTap(ep, run_id)
    tap.start()
    extra = ["--mode", "realtime", "--set", f"rates.control_hz={control_hz:g}",
             "--insecure", "--listen", ep, "--run-id", run_id, "--no-progress", *more]
    code = subprocess.run(_orchestrator(toml, out, start, duration_s, extra), cwd=tree,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          timeout=3600).returncode
    lat = tap.close()
    rep = json.loads((out / "report.json").read_text())
    allv = np.array([x for v in lat.values() for x in v], dtype=float)
    period_ms = 1e3 / control_hz
    # robot-ticks of the run: a robot that falls behind acts on its newest pose only, so
    # the commands can be fewer than the ticks; a tick without a command counts as late
    ticks = round(rep["sim_time_s"] * control_hz) * len(
        [p for p in rep["processes"] if str(p["name"]).startswith("robot-")])
    row: dict[str, Any] = {"mode": "realtime", "start": start, "exit": code,
                           "control_hz": control_hz, "startup_s": rep["startup_s"],
                           "robots_heard": len(lat), "commands": int(allv.size),
                           "robot_ticks": ticks,
                           "tap_error": tap.error,
                           "report_latency_ms": rep["control_latency_ms"]}
    if allv.size:
        row["late_share"] = float(np.mean(allv > period_ms))
        row["late_commands"] = int(np.sum(allv > period_ms))
        row["late_or_missing_share"] = (
            (row["late_commands"] + max(0, ticks - allv.size)) / ticks if ticks else None)
        for q in (50, 90, 99):
            row[f"latency_p{q}_ms"] = float(np.percentile(allv, q))
        row["latency_max_ms"] = float(allv.max())
    return row


def _parse_sizes(text: str) -> list[tuple[int, int]]:
    out = []
    for part in text.split(","):
        if part.strip():
            c, _, n = part.strip().partition("x")
            out.append((int(c), int(n)))
    return out


def _f(x: Any, fmt: str = ".1f") -> str:
    return "-" if x is None else format(x, fmt)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _threads(by: dict[str, float] | None) -> str:
    """CPU per robot per tick [ms] of the worker, rx, tx and other Zenoh threads."""
    if not by:
        return "-"
    return " / ".join(f"{by.get(k, 0.0):.2f}" for k in ("worker", "rx", "tx", "zenoh"))


def _tag(r: dict[str, Any]) -> str:
    """The row's ellipse sharing after the fleet size, when it is not the default."""
    return f" {r['sharing']}" if r.get("sharing", "all") != "all" else ""


def _table(rows: list[dict[str, Any]]) -> str:
    head = ("| fleet | start | start-up [s] | PSS/robot median (max) [MiB] | PSS leaders / "
            "members [MiB] | USS/robot median (max) [MiB] | USS leaders / members [MiB] | "
            "CPU/robot/tick [ms] | CPU leaders / members [ms] | CPU worker / rx / tx / zenoh "
            "[ms] | robot-ticks/s | CPU to first tick: orchestrator / robots [s] | "
            "ellipses/robot/tick | received/robot/tick | load |\n"
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        if r["mode"] == "null":
            lines.append(f"| {r['size']} | null fleet | - | - | - | - | - | "
                         f"{r['cpu_ms_per_robot_tick']:.2f} | - | - | "
                         f"{r['robot_ticks_per_s']:.0f} | "
                         f"- | - | - | {r['load']:.1f} |")
        elif r["mode"] == "lockstep":
            sc = r.get("startup_cpu_s", {})
            lines.append(
                f"| {r['size']}{_tag(r)} | {r['start']} | {r['startup_s']} | "
                f"{_f(r['pss_median_mib'])} "
                f"({_f(r['pss_max_mib'])}) | {_f(r['pss_leader_median_mib'])} / "
                f"{_f(r['pss_member_median_mib'])} | {_f(r['uss_median_mib'])} "
                f"({_f(r['uss_max_mib'])}) | {_f(r['uss_leader_median_mib'])} / "
                f"{_f(r['uss_member_median_mib'])} | {_f(r.get('cpu_ms_per_robot_tick'), '.2f')}"
                f" | {_f(r.get('cpu_ms_leader'), '.2f')} / {_f(r.get('cpu_ms_member'), '.2f')}"
                f" | {_threads(r.get('cpu_ms_by_thread'))}"
                f" | {_f(r.get('robot_ticks_per_s'), '.0f')} | {_f(sc.get('orchestrator'))} / "
                f"{_f(sc.get('robots'))} | {_f(r.get('ellipse_msgs_per_robot_tick'), '.2f')} | "
                f"{_f(r.get('received_msgs_per_robot_tick'), '.2f')} | {r['load']:.1f} |")
    return "\n".join(lines)


def _rt_table(rows: list[dict[str, Any]]) -> str:
    head = ("| fleet | control_hz | start-up [s] | commands / robot-ticks | late (> 1 period) "
            "| late or missing | latency p50 / p90 / p99 / max [ms] | load |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        if r["mode"] != "realtime":
            continue
        late = (f"{100 * r['late_share']:.2f} % ({r['late_commands']})"
                if "late_share" in r else "-")
        lines.append(
            f"| {r['size']}{_tag(r)} | {r['control_hz']:g} | {r['startup_s']} | {r['commands']} / "
            f"{r['robot_ticks']} | {late} | {_pct(r.get('late_or_missing_share'))} | "
            f"{_f(r.get('latency_p50_ms'))} / {_f(r.get('latency_p90_ms'))} / "
            f"{_f(r.get('latency_p99_ms'))} / {_f(r.get('latency_max_ms'))} | "
            f"{r['load']:.1f} |")
    return "\n".join(lines)


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--sizes", default="4x4,8x4,16x4,32x4")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--starts", default="fork")
    ap.add_argument("--repeat", type=int, default=1,
                    help="passes over the sizes; every second pass in reverse order")
    ap.add_argument("--null-ticks", type=int, default=0, help="0: no null fleet")
    ap.add_argument("--realtime-sizes", default="")
    ap.add_argument("--realtime-hz", type=float, default=10.0)
    ap.add_argument("--realtime-duration", type=float, default=10.0,
                    help="simulated (= wall) seconds per realtime run")
    ap.add_argument("--pause", type=float, default=0.0,
                    help="wall seconds to wait between runs (heavy runs, shared machine)")
    ap.add_argument("--tree", type=Path, default=ROOT,
                    help="checkout whose orchestrator runs the fleet (a paired comparison of "
                         "two revisions: alternate calls with two worktrees)")
    ap.add_argument("--sharing", default="all",
                    help="controller.ellipse_sharing values, comma-separated: each size runs "
                         "each, paired (order reversed on every second pass)")
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    return ap.parse_args(argv)


def _runs(a: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    sizes = _parse_sizes(a.sizes)
    plan = [(s, "lockstep") for p in range(a.repeat)
            for s in (sizes if p % 2 == 0 else sizes[::-1])]
    plan += [(s, "realtime") for s in _parse_sizes(a.realtime_sizes)]
    for i, ((c, n), mode) in enumerate(plan):
        data = generate_grid_scenario(c, n)
        toml = write_scenario_toml(data, tmp / f"grid_{c}x{n}.toml")
        hz = float(data.get("rates", {}).get("control_hz", 20.0))
        shares = a.sharing.split(",")
        for start, share in [(st, sh) for st in a.starts.split(",")
                             for sh in (shares if i % 2 == 0 else shares[::-1])]:
            if i and a.pause:
                time.sleep(a.pause)
            out = tmp / f"{c}x{n}-{start}-{share}-{mode}-{i}"
            more = ("--set", f"controller.ellipse_sharing={share}")
            r = (run_fleet(toml, out, start, c * n, hz, a.duration, a.tree, more)
                 if mode == "lockstep"
                 else run_realtime(toml, out, start, a.realtime_hz, a.realtime_duration,
                                   a.tree, more))
            rows.append({"size": f"{c}x{n}", "sharing": share, "load": os.getloadavg()[0],
                         **r})
            print(json.dumps(rows[-1]), flush=True)
        if mode == "lockstep" and a.null_ticks > 0 and i < len(sizes):
            nf = null_fleet(c * n, a.null_ticks, n)
            rows.append({"size": f"{c}x{n}", "mode": "null", "start": "null",
                         "load": os.getloadavg()[0],
                         "cpu_ms_per_robot_tick": nf["cpu_ms_per_robot_tick"],
                         "robot_ticks_per_s": c * n * nf["ticks_per_s"]})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    info = machine()
    with tempfile.TemporaryDirectory(prefix="bench_scale-") as tmp:
        rows = _runs(a, Path(tmp))
    rt_sizes = a.realtime_sizes or "''"
    cmd = (f".venv/bin/python -m bench.bench_scale --sizes {a.sizes} --duration {a.duration:g} "
           f"--starts {a.starts} --repeat {a.repeat} --null-ticks {a.null_ticks} "
           f"--realtime-sizes {rt_sizes} --realtime-hz {a.realtime_hz:g} "
           f"--realtime-duration {a.realtime_duration:g} --pause {a.pause:g} "
           f"--sharing {a.sharing} "
           "--write BENCHMARKS.md")
    text = f"""Command: `{cmd}`

Machine: {info}; the load column is the 1-minute load average right after each run.

Generated grids (fleet.scenario.generate), stock orchestrator (`orchestrator.py run`), no
recorder. Lockstep: {a.duration:g} s simulated per run; realtime: {a.realtime_duration:g} s
at control_hz = {a.realtime_hz:g}. How each figure is read: bench/bench_scale.py's
docstring.

{_table(rows)}

{_rt_table(rows)}
"""
    emit(HEADING, text, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
