"""The smallest ellipse around discs: how a group's `ellipse.margin` becomes semi-axes a, b
(docs/SCENARIO.md, "Ellipse rule"). Pure numpy; h of eq. (7) from fleet.geometry."""

from __future__ import annotations

import math

import numpy as np

from fleet.geometry import ellipse_h


def ellipse_from_margin(uv: np.ndarray, margin: float, sides: int = 64) -> tuple[float, float]:
    """Smallest-area ellipse (a >= b) [m], axes fixed along the frame of `uv` (points (n, 2)
    in the ellipse frame: u along the major axis, centred on the ellipse centre [m]), that
    encloses a disc of radius `margin` [m] around every point.

    Sound and tight: each disc is replaced by the regular `sides`-gon circumscribed about it
    (vertices at radius margin / cos(pi / sides)); a convex ellipse holding every vertex holds
    every polygon, hence every disc. For a given a the smallest b follows in closed form; a is
    searched on a fine geometric grid, then refined; the result is checked numerically.
    """
    centres = np.asarray(uv, dtype=float).reshape(-1, 2)
    ang = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    rv = margin / math.cos(math.pi / sides)
    cu = np.abs(centres[:, :1] + rv * np.cos(ang)[None, :]).ravel()
    cv = np.abs(centres[:, 1:] + rv * np.sin(ang)[None, :]).ravel()
    a_min = float(cu.max())
    a_hi = 8.0 * max(a_min, float(cv.max()))

    def best_on(grid: np.ndarray) -> tuple[float, float, int]:
        # b(a)^2 = max_i cv_i^2 / (1 - cu_i^2 / a^2); infeasible where a <= cu_i
        denom = 1.0 - (cu[None, :] / grid[:, None]) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            b2 = np.where(denom > 0, cv[None, :] ** 2 / denom, np.inf).max(axis=1)
        b = np.sqrt(b2)
        area = np.where(b <= grid, grid * b, np.inf)
        k = int(np.argmin(area))
        return float(grid[k]), float(b[k]), k

    grid = a_min * np.geomspace(1.0 + 1e-9, a_hi / a_min, 4000)
    a, b, k = best_on(grid)
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    a, b, _ = best_on(np.linspace(lo, hi, 2001))
    # Float safety: inflate by a part in 1e9 so the verification below never fails on rounding.
    a, b = a * (1 + 1e-9), b * (1 + 1e-9)
    if b > a:  # only when the refined optimum sits exactly at a == b
        a = b
    if not _discs_inside(centres, margin, a, b):  # pragma: no cover - sound by construction
        raise ValueError("internal: ellipse from margin does not enclose the discs")
    return a, b


def _discs_inside(uv: np.ndarray, r: float, a: float, b: float, samples: int = 90) -> bool:
    """Numerical check: sampled boundary points of every disc are inside the ellipse."""
    ang = np.linspace(0.0, 2 * math.pi, samples, endpoint=False)
    u = uv[:, 0:1] + r * np.cos(ang)[None, :]
    v = uv[:, 1:2] + r * np.sin(ang)[None, :]
    return bool((ellipse_h(u, v, a, b, 0.0) <= 1e-9).all())  # (u, v): ellipse frame
