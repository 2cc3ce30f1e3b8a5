"""The recorder's progress file: how far its writing has got, so that the orchestrator waits
for a recorder that is still draining what it received instead of cutting it off after a
fixed time (a SIGKILLed recorder leaves a file without its last second and its summary).

One small JSON object, replaced atomically (written beside the file, then renamed), so a
reader sees either the previous or the next state, never half of one::

    {"pid": 1234, "state": "recording", "written": 51234, "stamp_s": 12.35, "wall_s": ...}

state: "recording" (the run goes on), "stopping" (stop seen: draining the receive channel,
then the summary), "finalised" (the file is complete; the process then only publishes its
metrics and exits). written: messages written to the file so far; stamp_s: the latest
simulated stamp written [s] (None before the first); wall_s: time.time() of the update [s].
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

PROGRESS_NAME = "recorder.progress.json"
State = Literal["recording", "stopping", "finalised"]
_STATES = ("recording", "stopping", "finalised")


@dataclass(frozen=True)
class RecorderProgress:
    """One state of the recorder (see the module docstring for the fields and units)."""

    pid: int
    state: State
    written: int
    stamp_s: float | None
    wall_s: float

    def advanced_since(self, other: RecorderProgress | None) -> bool:
        """True if this state shows work done after `other` (None: nothing seen yet)."""
        if other is None:
            return True
        return (self.written, _STATES.index(self.state)) > (
            other.written, _STATES.index(other.state))


class ProgressFile:
    """Writes the progress file at most every `period_s` [s, wall] (and at every change of
    state). Not thread-safe: one thread at a time updates it."""

    def __init__(self, path: str | os.PathLike[str], period_s: float = 0.25) -> None:
        self.path = Path(path)
        self.period_s = period_s
        self._last_wall = -math.inf
        self._last_state: str | None = None

    def update(self, state: State, written: int, stamp_s: float | None) -> None:
        """Record `state`; skipped when the last write is younger than `period_s` and the
        state is unchanged. An OSError is swallowed: progress is advice, the recording
        itself must not fail because of it."""
        now = time.monotonic()
        if state == self._last_state and now - self._last_wall < self.period_s:
            return
        self._last_wall, self._last_state = now, state
        stamp = stamp_s if stamp_s is not None and math.isfinite(stamp_s) else None
        text = json.dumps({"pid": os.getpid(), "state": state, "written": written,
                           "stamp_s": stamp, "wall_s": time.time()})
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, self.path)
        except OSError:
            pass


def read_progress(path: str | os.PathLike[str]) -> RecorderProgress | None:
    """The last state written to `path`; None if there is none (yet) or it cannot be read."""
    try:
        data = json.loads(Path(path).read_text())
        state = data["state"]
        if state not in _STATES:
            return None
        stamp = data.get("stamp_s")
        return RecorderProgress(pid=int(data["pid"]), state=state, written=int(data["written"]),
                                stamp_s=None if stamp is None else float(stamp),
                                wall_s=float(data["wall_s"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
