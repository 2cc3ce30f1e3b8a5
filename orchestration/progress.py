"""The run's status line on stderr: simulated time, goal error, safety margin."""

from __future__ import annotations

import sys

import numpy as np

from analysis.safety import SafetySample
from fleet.wire.messages import Truth


class Progress:
    """One status line on stderr, rewritten in place on a terminal; otherwise one line per
    tenth of the run. duration_s: the scenario's simulated duration [s]."""

    def __init__(self, duration_s: float, enabled: bool) -> None:
        self.duration_s = duration_s
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self._last = -1.0

    def show(self, truth: Truth | None, sample: SafetySample | None,
             force: bool = False) -> None:
        """truth: the latest ground truth; sample: the safety monitor's latest sample."""
        if not self.enabled or truth is None or sample is None:
            return
        t, dur = truth.stamp, self.duration_s
        step = 0.0 if self.tty else dur / 10
        if not force and t - self._last < max(step, 0.2):
            return
        self._last = t
        err = float(np.max(sample.goal_error)) if sample.goal_error.size else 0.0
        margin = min((v for v in sample.min_h.values() if v is not None), default=float("nan"))
        frac = min(1.0, t / dur)
        bar = "#" * int(frac * 30)
        line = (f"[{bar:<30}] t={t:6.1f}/{dur:.0f}s  goal err={err:6.3f} m  "
                f"min h={margin:+.4f}")
        if self.tty:
            sys.stderr.write("\r" + line)
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")
