"""The recorder's CPU priority: its writer thread idle during the run, normal at shutdown.

During a run the recorder is an observer: its writer thread (where its CPU time goes:
parsing, views, compression) runs at SCHED_IDLE (or a raised niceness) so that it yields to
the fleet. Only that thread: policy and niceness are per thread on Linux (inherited by the
threads a thread creates), and a recorder lowered as a whole saw a stop or the orchestrator's
token going seconds late on a busy host (measured: 2.1 s at load 17 on 2 cores), Zenoh's
own threads being idle too. At shutdown an idle writer would drain its backlog on whatever
CPU time nobody else wants, which on a busy host is none: the orchestrator then killed it
with its file cut short. So on stop every thread is raised back (`raise_priority`); an
unprivileged process may not (Linux treats SCHED_IDLE as nice 20 and only lets it go back
within RLIMIT_NICE, usually 0), which is why the final drain runs on the main thread
(recorder.process), never lowered.
"""

from __future__ import annotations

import contextlib
import os
from typing import Literal


def lower_priority(sched: Literal["idle", "nice"], nice: int) -> str:
    """Lower the calling thread's CPU priority (the threads it starts afterwards inherit
    it): the recorder's writer thread calls it, to yield to the fleet. Returns
    what took effect: "idle", "nice+N" or "unchanged" (best effort: a platform without these
    only loses the hint). Measured on lockstep paper_s1 (bench/bench_recorder.py): idle costs
    the fleet less than nice 10."""
    if sched == "idle":
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return "idle"
        except (OSError, AttributeError):
            pass
    if nice > 0:
        with contextlib.suppress(OSError, AttributeError):
            os.nice(nice)
            return f"nice+{nice}"
    return "unchanged"


def _thread_ids() -> list[int]:
    """Native ids of this process's threads (Linux /proc; empty elsewhere)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def raise_priority() -> str:
    """Put every thread of this process back to SCHED_OTHER at niceness 0 (best effort).
    Returns "normal" if every thread was raised (or none was lowered), "refused (N of M
    threads)" where the system does not allow it (unprivileged, RLIMIT_NICE) and
    "unsupported" off Linux."""
    tids = _thread_ids()
    if not tids or not hasattr(os, "sched_setscheduler"):
        return "unsupported"
    refused = 0
    for tid in tids:
        try:
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            if os.getpriority(os.PRIO_PROCESS, tid) > 0:
                os.setpriority(os.PRIO_PROCESS, tid, 0)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError:
            refused += 1
    return "normal" if refused == 0 else f"refused ({refused} of {len(tids)} threads)"
