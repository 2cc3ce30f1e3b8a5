"""The recorder's CPU priority: idle during the run, normal again for its shutdown.

During a run the recorder is an observer: it runs at SCHED_IDLE (or a raised niceness) so
that its threads yield to the fleet. At shutdown that would leave it draining its backlog on
whatever CPU time nobody else wants, which on a busy host (two runs at once, 2 cores) is
none: the orchestrator then killed it with its file cut short. So on stop it raises every
thread back (`raise_priority`). An unprivileged process may not (Linux treats SCHED_IDLE as
nice 20 and only lets it go back within RLIMIT_NICE, usually 0); the shutdown work therefore
runs on a `NormalPriorityWorker`, a thread created before the priority was lowered: policy
and niceness are per thread on Linux, inherited at thread creation, so it keeps the normal
priority whatever the rest of the process runs at.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Literal, TypeVar

T = TypeVar("T")


def lower_priority(sched: Literal["idle", "nice"], nice: int) -> str:
    """Lower the calling thread's CPU priority before any other thread starts (threads
    inherit it), so that the recorder's Zenoh and writer threads yield to the fleet. Returns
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


class NormalPriorityWorker:
    """One thread, created at construction (so: construct before `lower_priority`), that
    runs the callables given to `submit` at the priority the process had then."""

    def __init__(self, name: str = "recorder-finish") -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        # The pool starts its thread on the first submit: make it exist now.
        self._pool.submit(threading.get_native_id).result()

    def submit(self, fn: Callable[[], T]) -> Future[T]:
        return self._pool.submit(fn)

    def run(self, fn: Callable[[], T], poll_s: float = 0.5) -> T:
        """`fn()` on the worker; the caller waits in steps of `poll_s` [s] so that its
        signal handlers still run. Re-raises what `fn` raised."""
        fut = self._pool.submit(fn)
        while True:
            with contextlib.suppress(TimeoutError):
                return fut.result(timeout=poll_s)

    def close(self) -> None:
        self._pool.shutdown(wait=True)
