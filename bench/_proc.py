"""What the benchmarks read of a process tree in /proc: children and CPU time."""

from __future__ import annotations

import os

CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def children(pid: int) -> list[int]:
    """Direct children of `pid` (/proc/PID/task/*/children)."""
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def process_tree(pid: int) -> list[int]:
    """pid and every process below it."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children(p)
    return out


def cpu_s(pid: int) -> float | None:
    """utime + stime of `pid` [s], None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def thread_kind(comm: str) -> str:
    """A fleet process's thread by its name: "worker" (the Python main thread: the
    control loop), "rx" (Zenoh's receive threads, which also run the direct callbacks:
    decoding, checks, the mailbox), "tx" (Zenoh's send thread), "zenoh" (its others)."""
    if comm.startswith("rx-"):
        return "rx"
    if comm.startswith("tx-"):
        return "tx"
    if comm.startswith(("app-", "net-", "acc-")):
        return "zenoh"
    return "worker"


def thread_cpu_s(pid: int) -> dict[str, float]:
    """utime + stime [s] of `pid`'s live threads, summed by `thread_kind`; {} once it is
    gone (a thread that has ended takes its time with it)."""
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                kind = thread_kind(f.read().strip())
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out
