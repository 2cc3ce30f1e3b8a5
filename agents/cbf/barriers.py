"""The constraint functions h of the safety filter (paper eqs. (4)-(7), field box) with their
gradients, as arrays: for tests, documentation and analysis.

Each formula exists once: h and its gradient w.r.t. p are read off the rows that the
per-tick row builder (`agents.cbf.rows`) makes for a one-entry scene, and the ellipse's are
`fleet.geometry.ellipse_terms`. So the domain is the filter's: distance > epsilon > 0,
radius > 0, a non-empty field (ValueError otherwise). Positions: world frame [m].
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.cbf.params import CbfParams
from agents.cbf.rows import BOX_GRADIENTS, CbfRows, CbfScene, build_rows, class_k, xy
from fleet.geometry import ellipse_terms

FloatArray = NDArray[np.float64]

__all__ = [
    "class_k",
    "h_box",
    "h_circle",
    "h_ellipse",
    "h_ellipse_grad_centre",
    "h_ellipse_grad_theta",
    "h_formation_lower",
    "h_formation_upper",
]

# unit gains and powers: only h and its gradient are read from these rows, never the bounds
_UNIT = CbfParams(1.0, (1.0, 1.0, 1.0), 1)


def _formation(p: ArrayLike, p_j: ArrayLike, distance: float, epsilon: float) -> CbfRows:
    scene = CbfScene(p, neighbours=[(p_j, distance)])
    return build_rows(_UNIT._replace(epsilon=epsilon), scene)


def h_formation_upper(
    p: ArrayLike, p_j: ArrayLike, distance: float, epsilon: float
) -> tuple[float, FloatArray]:
    """(4) h_fmu = (d + eps)^2 - ||p - p_j||^2 and its gradient -2 (p - p_j) w.r.t. p.

    p, p_j: (2,) [m] world frame; distance d > epsilon > 0 [m].
    Returns (h [m^2], grad (2,) [m])."""
    r = _formation(p, p_j, distance, epsilon)
    return r.h[0], np.array([r.gx[0], r.gy[0]])


def h_formation_lower(
    p: ArrayLike, p_j: ArrayLike, distance: float, epsilon: float
) -> tuple[float, FloatArray]:
    """(5) h_fml = ||p - p_j||^2 - (d - eps)^2 and its gradient 2 (p - p_j) w.r.t. p.

    p, p_j: (2,) [m] world frame; distance d > epsilon > 0 [m].
    Returns (h [m^2], grad (2,) [m])."""
    r = _formation(p, p_j, distance, epsilon)
    return r.h[1], np.array([r.gx[1], r.gy[1]])


def h_circle(p: ArrayLike, centre: ArrayLike, radius: float) -> tuple[float, FloatArray]:
    """(6) h_avo = ||p - c||^2 - R^2 and its gradient 2 (p - c) w.r.t. p.

    p, centre: (2,) [m] world frame; radius R > 0 [m]. Returns (h [m^2], grad (2,) [m])."""
    r = build_rows(_UNIT, CbfScene(p, obstacles=[(centre, radius)]))
    return r.h[0], np.array([r.gx[0], r.gy[0]])


def h_ellipse(
    p: ArrayLike, centre: ArrayLike, a: float, b: float, theta: float
) -> tuple[float, FloatArray]:
    """(7) h_avf = ||diag(1/a, 1/b) R(-theta)(p - c)||^2 - 1 and its gradient w.r.t. p.

    p, centre: (2,) [m] world frame; a, b semi-axes [m] (a along the axis at angle theta
    [rad]). Returns (h [dimensionless], grad (2,) [1/m])."""
    h, gx, gy, _ = ellipse_terms(*xy(p, "p"), *xy(centre, "centre"), a, b, theta)
    return h, np.array([gx, gy])


def h_ellipse_grad_centre(
    p: ArrayLike, centre: ArrayLike, a: float, b: float, theta: float
) -> FloatArray:
    """dh_avf/dc, (2,) [1/m]: equals -grad_p h_avf (h depends on p - c only)."""
    return -h_ellipse(p, centre, a, b, theta)[1]


def h_ellipse_grad_theta(
    p: ArrayLike, centre: ArrayLike, a: float, b: float, theta: float
) -> float:
    """dh_avf/dtheta [1/rad] = 2 q1 q2 (1/a^2 - 1/b^2) with q = R(-theta)(p - c)."""
    return ellipse_terms(*xy(p, "p"), *xy(centre, "centre"), a, b, theta)[3]


def h_box(
    p: ArrayLike, field: Sequence[float], margin: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Field-boundary CBFs [x - xmin', xmax' - x, y - ymin', ymax' - y] with the bounds
    shrunk by `margin` [m], and their gradients.

    p: (2,) [m] world frame; field (xmin, xmax, ymin, ymax) [m], not empty once shrunk.
    Returns (h (4,) [m], grads (4, 2) [dimensionless])."""
    r = build_rows(_UNIT._replace(field=field, field_margin=margin), CbfScene(p))
    return np.array(r.h), np.array(BOX_GRADIENTS)
