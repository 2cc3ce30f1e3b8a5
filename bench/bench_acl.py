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
    .venv/bin/python -m bench.bench_acl --router --messages 20000 --runs 6 --write BENCHMARKS.md

`--router` measures the router alone, in this process (as the orchestrator embeds it):
robot-r1 putting States to its neighbour under the policy of paper_s1 or none, the wall
and CPU time per message (the fleet run is too noisy on a loaded machine to see it).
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
from typing import Any

from bench._md import machine, replace_section
from fleet.net.acl import access_control, grants
from fleet.scenario import load_scenario
from fleet.wire.keys import Keys

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Access policy (lockstep fleet, secure vs --insecure)"
ROUTER_HEADING = "Access policy (router, per message)"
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


def router_pass(tmp: Path, secure: bool, messages: int) -> tuple[float, float]:
    """One router (embedded in this process, as the orchestrator's is) and two clients of
    it: robot-r1 puts `messages` States on its state key (BLOCK, as the fleet does), its
    neighbour robot-r2 receives them. Returns (wall s, CPU s of this process) from the
    first put to the last arrival; the clients cost the same in both variants, so the
    difference is the router's checks."""
    import threading
    import time

    import zenoh

    from fleet.net import ZenohEndpoints, free_loopback_port, open_session
    from fleet.wire.messages import State, encode
    from orchestration.security import write_access

    k = Keys("bench")
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    access = (write_access(load_scenario(ROOT / "scenarios" / "paper_s1.toml"), k, tmp)
              if secure else None)
    router = open_session(ZenohEndpoints(mode="router", listen=(ep,)),
                          access=access.router if access is not None else None)
    client = ZenohEndpoints(mode="client", connect=(ep,))
    pub_s = open_session(client, access.credentials("robot-r1") if access else None)
    sub_s = open_session(client, access.credentials("robot-r2") if access else None)
    done = threading.Event()
    got = [0]

    def on_sample(_s: zenoh.Sample) -> None:
        got[0] += 1
        if got[0] >= messages:
            done.set()

    key = k.state("g1", "r1")
    sub_s.declare_subscriber(key, on_sample)
    pub = pub_s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    status: Any = pub.matching_status  # typed bool by the stubs: a MatchingStatus
    while not status.matching:
        done.wait(0.01)  # the subscription reaches the publisher through the router
        status = pub.matching_status
    payload = encode(State(seq=1, stamp=1.0, tick=20, sender="robot-r1", robot="r1",
                           point=(0.5, 0.25)))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(messages):
        pub.put(payload)
    if not done.wait(120):
        raise SystemExit(f"router pass: {got[0]} of {messages} messages arrived")
    out = (time.perf_counter() - t0, time.process_time() - c0)
    for s in (pub_s, sub_s, router):
        s.close()
    return out


def router_main(messages: int, reps: int, write: Path | None) -> int:
    """The router's cost per message, secure vs insecure alternated (ABBA)."""
    got: dict[str, list[tuple[float, float]]] = {"secure": [], "insecure": []}
    header = machine()
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(reps):
            for name in (("secure", "insecure") if rep % 2 == 0 else ("insecure", "secure")):
                got[name].append(router_pass(Path(tmp) / f"{name}{rep}", name == "secure",
                                             messages))
                w, c = got[name][-1]
                print(f"pass {rep + 1}/{reps} {name}: {w:.2f} s, cpu {c:.2f} s",
                      file=sys.stderr)
    med = {n: (statistics.median(w for w, _ in v) * 1e6 / messages,
               statistics.median(c for _, c in v) * 1e6 / messages) for n, v in got.items()}
    sec, ins = med["secure"], med["insecure"]
    rules = len(access_control(grants(load_scenario(ROOT / "scenarios" / "paper_s1.toml"),
                                      Keys("bench")))["rules"])
    cmd = f".venv/bin/python -m bench.bench_acl --router --messages {messages} --runs {reps}"
    body = f"""Command: `{cmd}`; {header}.
One router in the benchmark's process (as the orchestrator embeds it) with and without the
generated policy of paper_s1 (usrpwd, {rules} rules), robot-r1 putting {messages} States
(BLOCK) to its neighbour robot-r2, both clients of it; passes alternated (ABBA), medians
of {reps}, per message [us] (CPU: the whole process, clients included).

| figure | secure | insecure | secure / insecure |
|---|---:|---:|---:|
| wall per message [us] | {sec[0]:.1f} | {ins[0]:.1f} | {sec[0] / ins[0]:.3f} |
| CPU per message [us] | {sec[1]:.1f} | {ins[1]:.1f} | {sec[1] / ins[1]:.3f} |
"""
    print(body)
    if write is not None:
        replace_section(write, ROUTER_HEADING, body)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_acl")
    ap.add_argument("--scenario", default="scenarios/paper_s1.toml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    ap.add_argument("--router", action="store_true",
                    help="the router alone: cost per message of the policy")
    ap.add_argument("--messages", type=int, default=20000, help="with --router")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs = {a.runs}: must be >= 1")
    if a.router:
        if a.messages < 1:
            ap.error(f"--messages = {a.messages}: must be >= 1")
        return router_main(a.messages, a.runs, a.write)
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
