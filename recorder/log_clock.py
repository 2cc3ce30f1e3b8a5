"""The recording's log time: simulated time (the default, as the live view and the ROS 2 bag
export show it) or wall-clock receive time (`--log-time wall`).

In a lockstep run the fleet's clock is not the wall's (a run may take 10 s or 10 min for
the same 60 s), so a recording whose log time is the receive time plays back at the speed
the machine happened to have. With `sim` a message's log time is its simulated stamp [ns];
a message without one (metrics, control) takes the newest stamp seen before it, so the log
times of a recording never run backwards past what was already written. The wall-clock
receive times are kept as a range in the "recording" metadata (`wall_start_ns`,
`wall_end_ns`), so a reader still knows how long the run took. Pure; no clock of its own.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Literal

LogTime = Literal["sim", "wall"]
LOG_TIMES: tuple[LogTime, ...] = ("sim", "wall")
# every fleet message's JSON puts its "stamp" near the start (pydantic field order)
_STAMP_RE = re.compile(rb'"stamp":(-?[0-9.eE+-]+)')


def stamp_of(payload: bytes) -> float | None:
    """The simulated stamp [s] of a fleet message's JSON bytes (None if absent)."""
    m = _STAMP_RE.search(payload, 0, 256)
    if m is None:
        return None
    try:
        v = float(m.group(1))
    except ValueError:
        return None
    return v if math.isfinite(v) else None


@dataclass
class LogClock:
    """Maps a received message's wall-clock receive time [ns since the epoch] and its
    simulated stamp [s] (None: unknown) to the log time written [ns]; keeps the wall range."""

    mode: LogTime = "sim"
    _last_sim_ns: int = 0
    _wall: list[int] = field(default_factory=list)  # [first, last] receive time [ns]

    def __post_init__(self) -> None:
        if self.mode not in LOG_TIMES:
            raise ValueError(f"log time {self.mode!r}: must be one of {', '.join(LOG_TIMES)}")

    def log_ns(self, wall_ns: int, stamp_s: float | None) -> int:
        """The log time [ns] of a message received at wall_ns [ns] with stamp stamp_s [s]."""
        w = int(wall_ns)
        if self._wall:
            self._wall[0] = min(self._wall[0], w)
            self._wall[1] = max(self._wall[1], w)
        else:
            self._wall[:] = [w, w]
        if self.mode == "wall":
            return w
        if stamp_s is not None and math.isfinite(stamp_s) and 0.0 <= stamp_s < 1e9:
            ns = round(stamp_s * 1e9)
            self._last_sim_ns = max(self._last_sim_ns, ns)
            return ns
        return self._last_sim_ns

    def metadata(self) -> dict[str, str]:
        """What the "recording" metadata says of the log time: its kind and the wall-clock
        range of the messages received [ns since the epoch] ("" when none arrived)."""
        lo, hi = (str(self._wall[0]), str(self._wall[1])) if self._wall else ("", "")
        return {"log_time": self.mode, "wall_start_ns": lo, "wall_end_ns": hi}
