"""The run's status line on stderr: a bar in simulated time, which groups are at their goal,
the goal error and the safety margin.

On a terminal the line is rewritten in place (carriage return) at most every 0.2 s of wall
time; anywhere else (a log, CI) it is one plain line every `every_s` wall seconds, so a long
run does not flood its log. The bar is scaled to the scenario's duration and is drawn full
when the run ends, whether by reaching the goal or by running out of time.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np

from analysis.safety import SafetySample
from fleet.scenario import Scenario
from fleet.wire.messages import Truth

BAR = 24  # characters of the bar
TTY_PERIOD_S = 0.2  # wall seconds between redraws on a terminal
LOG_PERIOD_S = 10.0  # wall seconds between lines elsewhere
# at most this many groups are named on the line; more are counted
NAMED_GROUPS = 6


class Progress:
    """The status line of one run. sc: the resolved scenario (duration, groups, goal
    tolerance); stream: where it goes (stderr); clock: wall time [s]."""

    def __init__(self, sc: Scenario, enabled: bool, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 every_s: float = LOG_PERIOD_S) -> None:
        self.sc = sc
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.clock = clock
        self.period_s = TTY_PERIOD_S if self.tty else every_s
        self._last_wall = -np.inf
        self._width = 0
        self._drawn = False
        index = {rid: i for i, rid in enumerate(sc.robot_ids())}
        self._groups = [(g.id, [index[r.id] for r in g.robots]) for g in sc.groups]

    def line(self, truth: Truth, sample: SafetySample) -> str:
        """The status text for the latest ground truth and safety sample."""
        dur, t = self.sc.duration_s, truth.stamp
        frac = 1.0 if truth.final else min(1.0, t / dur)
        bar = "#" * round(frac * BAR)
        err = sample.goal_error
        tol = self.sc.goal_tolerance_m
        # the plant's verdict decides at the end (its errors are of its own control tick)
        arrived = [gid for gid, idx in self._groups
                   if (truth.final and truth.goal_reached)
                   or (err.size and bool((err[idx] <= tol).all()))]
        if len(self._groups) <= NAMED_GROUPS:
            at_goal = f"at goal: {', '.join(arrived) or 'none'}"
        else:
            at_goal = f"groups at goal {len(arrived)}/{len(self._groups)}"
        margins = [v for v in sample.min_h.values() if v is not None]
        margin = f"{min(margins):+.3g}" if margins else "-"
        worst = f"{float(np.max(err)):.3f} m" if err.size else "-"
        if truth.final:
            # the goal error is the summary's (the plant's, of its last control tick): the
            # monitor's sample may be a plant step later and read a different figure
            end = "goal reached" if truth.goal_reached else "time is up"
            return f"[{bar:<{BAR}}] {t:5.1f} s, {end}  {at_goal}  min h {margin}"
        head = f"[{bar:<{BAR}}] {t:5.1f} of {dur:g} s"
        return f"{head}  {at_goal}  goal error {worst}  min h {margin}"

    def show(self, truth: Truth | None, sample: SafetySample | None,
             force: bool = False) -> None:
        """Draw the line if it is due (or forced); truth: the latest ground truth; sample:
        the safety monitor's latest sample. Nothing before the first of both."""
        if not self.enabled or truth is None or sample is None:
            return
        now = self.clock()
        if not force and now - self._last_wall < self.period_s:
            return
        self._last_wall = now
        text = self.line(truth, sample)
        if self.tty:
            pad = max(0, self._width - len(text))
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self._drawn = True
        self.stream.flush()

    def done(self) -> None:
        """End the line on a terminal (what follows starts on a line of its own)."""
        if self.enabled and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
