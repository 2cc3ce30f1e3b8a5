"""Peak memory of the fleet's processes, measured from outside by the orchestrator.

A process that reports its own peak (ProcessMetrics' `max_rss_kb`) measures it before its
exit work (building and publishing the metrics, closing the Zenoh session), which was
measured to raise a robot's VmHWM by about 17 MiB more. The orchestrator therefore reads
`/proc/PID/status` (VmHWM: the kernel's high-water mark of resident memory, monotonic over
the life of the process) and `/proc/PID/smaps_rollup` (PSS: resident memory with every shared
page divided among the processes that map it; USS: Private_Clean + Private_Dirty +
Private_Hugetlb, what exiting the process would free) of every child while it runs.

Reading status costs about 25 us per process, smaps_rollup about 0.5 ms (the kernel walks the
page tables), so the main loop reads VmHWM every `hwm_period_s` and the rollup every
`rollup_period_s`; during shutdown, while the children do their exit work, the stop loop
reads VmHWM on every pass and the rollup every 0.2 s. A zombie (exited, not yet reaped) has
no memory lines: its last sample while alive stands. Linux only; elsewhere no figures are
reported."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from analysis.report import OutsideMemory

# the /proc fields read, all in kB (= KiB)
_STATUS_FIELDS = ("VmHWM", "VmRSS")
_ROLLUP_FIELDS = ("Pss", "Private_Clean", "Private_Dirty", "Private_Hugetlb")


def parse_kib_fields(text: str, names: Iterable[str]) -> dict[str, int]:
    """The `Name:   1234 kB` lines of a /proc status or smaps_rollup text, by name [KiB].

    Only the names asked for; a missing name (a zombie's status has no Vm* lines) is absent
    from the result, never zero."""
    wanted = set(names)
    out: dict[str, int] = {}
    for line in text.splitlines():
        key, sep, rest = line.partition(":")
        if not sep or key not in wanted:
            continue
        fields = rest.split()
        if fields and fields[0].isdigit():
            out[key] = int(fields[0])
    return out


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:  # gone, a zombie being reaped, or no /proc: no sample this time
        return None


@dataclass
class ProcessMemory:
    """What was seen of one named process (across restarts: the peaks of all its lives).

    role: "robot" (leaders too), "plant", "camera", "recorder" or "orchestrator";
    vmhwm_kib: the last VmHWM read while it ran, i.e. its peak RSS [KiB]; pss_kib / uss_kib:
    the largest PSS / USS read [KiB] (None before the first rollup); samples: reads of status
    that gave a VmHWM."""

    role: str
    vmhwm_kib: int = 0
    pss_kib: int | None = None
    uss_kib: int | None = None
    samples: int = 0


def _max_opt(a: int | None, b: int) -> int:
    return b if a is None else max(a, b)


class MemorySampler:
    """Peaks of VmHWM, PSS and USS per process name, read from /proc.

    `sample(procs)` takes (name, role, pid) of the processes running now and reads what is
    due; `force=True` reads everything (shutdown). `clock` is time.monotonic unless a test
    passes its own."""

    def __init__(self, hwm_period_s: float = 0.5, rollup_period_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not hwm_period_s > 0 or not rollup_period_s > 0:
            raise ValueError(f"sampling periods must be > 0 s: hwm_period_s = {hwm_period_s}, "
                             f"rollup_period_s = {rollup_period_s}")
        self.hwm_period_s = hwm_period_s
        self.rollup_period_s = rollup_period_s
        self._clock = clock
        self._next_hwm = -float("inf")
        self._next_rollup = -float("inf")
        self.seen: dict[str, ProcessMemory] = {}

    def shutting_down(self, rollup_period_s: float = 0.2) -> None:
        """From now on read the rollup every `rollup_period_s` [s]: the exit work raises PSS
        and USS too, within a fraction of a second."""
        self.rollup_period_s = min(self.rollup_period_s, rollup_period_s)
        self._next_rollup = min(self._next_rollup, self._clock() + self.rollup_period_s)

    def peaks(self) -> dict[str, OutsideMemory]:
        """What was seen, by process name, for the report."""
        return {n: OutsideMemory(role=m.role, vmhwm_kib=m.vmhwm_kib, pss_kib=m.pss_kib,
                                 uss_kib=m.uss_kib) for n, m in sorted(self.seen.items())}

    def sample(self, procs: Iterable[tuple[str, str, int]], force: bool = False,
               force_hwm: bool = False) -> None:
        """Read the processes (name, role, pid) if a period is due. force: read everything
        now; force_hwm: read VmHWM now (cheap), the rollup only when due (shutdown)."""
        now = self._clock()
        hwm = force or force_hwm or now >= self._next_hwm
        rollup = force or now >= self._next_rollup
        if not hwm and not rollup:
            return
        if hwm:
            self._next_hwm = now + self.hwm_period_s
        if rollup:
            self._next_rollup = now + self.rollup_period_s
        for name, role, pid in procs:
            self.read_one(name, role, pid, rollup=rollup)

    def read_one(self, name: str, role: str, pid: int | str, rollup: bool = True) -> None:
        """Read one process now: VmHWM, and with `rollup` PSS and USS. pid may be "self"."""
        status = _read(f"/proc/{pid}/status")
        fields = parse_kib_fields(status, _STATUS_FIELDS) if status is not None else {}
        if "VmHWM" not in fields:
            return  # exited (a zombie keeps no memory figures): the last sample stands
        pm = self.seen.setdefault(name, ProcessMemory(role=role))
        pm.vmhwm_kib = max(pm.vmhwm_kib, fields["VmHWM"])
        pm.samples += 1
        if not rollup:
            return
        text = _read(f"/proc/{pid}/smaps_rollup")
        roll = parse_kib_fields(text, _ROLLUP_FIELDS) if text is not None else {}
        if "Pss" in roll:
            pm.pss_kib = _max_opt(pm.pss_kib, roll["Pss"])
            uss = (roll.get("Private_Clean", 0) + roll.get("Private_Dirty", 0)
                   + roll.get("Private_Hugetlb", 0))
            pm.uss_kib = _max_opt(pm.uss_kib, uss)
