"""Numbers for people: rounded, with their unit, and a word instead of `None`.

Used by every text a person reads of a run (the console summary, report.md, the rebuild's
line); pure functions of their arguments.
"""

from __future__ import annotations

import math


def num(x: float | int | None, unit: str = "", none: str = "-", digits: int = 3) -> str:
    """x rounded to `digits` significant digits (whole numbers from 1000 on, never an
    exponent above 1e-4) with its unit; `none` when x is None or not finite."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    v = float(x)
    if isinstance(x, int) or abs(v) >= 10 ** digits:
        text = f"{round(v):d}"
    elif v != 0.0 and abs(v) < 1e-4:
        text = f"{v:.{digits - 1}e}"
    else:
        text = f"{v:.{digits}g}"
    return f"{text} {unit}" if unit else text


def secs(x: float | None, none: str = "-") -> str:
    """A time [s] to the hundredth (the control period is a multiple of 0.01 s), trailing
    zeros dropped: 33.6 s, 31.55 s."""
    if x is None or not math.isfinite(x):
        return none
    return f"{x:.2f}".rstrip("0").rstrip(".") + " s"


def size(n_bytes: int | None) -> str:
    """A byte count in kB / MB / GB (decimal, 3 significant digits)."""
    if n_bytes is None:
        return "-"
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n_bytes >= scale:
            return num(n_bytes / scale, unit)
    return f"{n_bytes} B"
