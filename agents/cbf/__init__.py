"""The CBF safety filter of one robot: paper eqs. (4)-(12), solved with piqp.

Pure mathematics: numpy in, a frozen `SafeInput` out; no I/O and no module-level mutable
state. All positions are look-ahead points (the paper's p_i) in the world frame [m]; inputs
are point velocities [m/s] in the world frame (single integrator p_dot = u, eq. (3)).

Constraint functions h (safe set: h >= 0) and their gradients w.r.t. p_i (`barriers`):
- (4) formation upper  h_fmu = (d + eps)^2 - ||p - p_j||^2,      grad = -2 (p - p_j)
- (5) formation lower  h_fml = ||p - p_j||^2 - (d - eps)^2,      grad =  2 (p - p_j)
- (6) circle obstacle  h_avo = ||p - c||^2 - R^2,                grad =  2 (p - c)
- (7) ellipse          h_avf = ||diag(1/a, 1/b) R(-theta) (p - c)||^2 - 1
      with q = R(-theta)(p - c): grad_p = R(theta) [2 q1 / a^2, 2 q2 / b^2],
      dh/dc = -grad_p, dh/dtheta = 2 q1 q2 (1/a^2 - 1/b^2)
      (other groups' ellipses, family "group", and static elliptic obstacles, "obstacle")
- field box            x - xmin', xmax' - x, y - ymin', ymax' - y  (primes: shrunk by margin)

Each h gives one QP row grad_p h . u >= -beta(h) (rows (8)-(11)); with the `moving` rule an
ellipse row's right side also subtracts dh/dc . c_dot + dh/dtheta . theta_dot, so that the
total derivative dh/dt >= -beta(h) while the other group moves.

The pieces: `CbfParams` (gains, powers, epsilon, box, field; validated once), `CbfScene`
(what the robot sees this tick), `build_rows(params, scene) -> CbfRows` (rows, labels, box,
residual) and `solve(rows, u_nominal, workspace) -> SafeInput`. `safe_input` is the same in
one call with keyword arguments.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from numpy.typing import ArrayLike

from agents.cbf.barriers import (
    class_k,
    h_box,
    h_circle,
    h_ellipse,
    h_ellipse_grad_centre,
    h_ellipse_grad_theta,
    h_formation_lower,
    h_formation_upper,
)
from agents.cbf.params import FAMILIES, CbfParams
from agents.cbf.qp import CbfError, QPWorkspace, SafeInput, nominal, solve, solve_from
from agents.cbf.rows import H_KEYS, CbfRows, CbfScene, FloatArray, Label, build_rows

__all__ = [
    "FAMILIES",
    "H_KEYS",
    "CbfError",
    "CbfParams",
    "CbfRows",
    "CbfScene",
    "QPWorkspace",
    "SafeInput",
    "build_constraints",
    "build_rows",
    "class_k",
    "h_box",
    "h_circle",
    "h_ellipse",
    "h_ellipse_grad_centre",
    "h_ellipse_grad_theta",
    "h_formation_lower",
    "h_formation_upper",
    "safe_input",
    "solve",
]


def build_constraints(
    point: ArrayLike,
    *,
    neighbours: Sequence[tuple[ArrayLike, float]] = (),
    epsilon: float,
    obstacles: Sequence[tuple[ArrayLike, float]] = (),
    ellipses: Sequence[tuple[ArrayLike, float, float, float]] = (),
    gamma_formation: float,
    gamma_obstacle: float,
    gamma_group: float,
    power: float | Mapping[str, float] = 3,
    u_box: float | None = None,
    ellipse_rates: Sequence[tuple[ArrayLike, float]] | None = None,
    obstacle_ellipses: Sequence[tuple[ArrayLike, float, float, float]] = (),
    field: Sequence[float] | None = None,
    gamma_field: float | None = None,
    field_margin: float = 0.0,
) -> tuple[FloatArray, FloatArray, list[Label]]:
    """Rows of QP (12) as G u >= lower, same arguments as `safe_input` (minus u_nominal):
    `build_rows(params, scene).matrices()`.

    Returns (G (m, 2), lower (m,), labels): labels[i] = (family, index) with families in
    this order: formation_upper (one per neighbour), formation_lower (one per neighbour),
    obstacle (circles, then obstacle_ellipses), group (one per ellipse), field (4 rows:
    x - xmin, xmax - x, y - ymin, ymax - y), box (4 rows if u_box is given: u_x >= -u_box,
    -u_x >= -u_box, u_y >= -u_box, -u_y >= -u_box). Row units: those of h per second.
    """
    params = CbfParams(
        epsilon, (gamma_formation, gamma_obstacle, gamma_group, gamma_field), power, u_box,
        field, field_margin,
    )  # fmt: skip
    scene = CbfScene(point, neighbours, obstacles, ellipses, ellipse_rates, obstacle_ellipses)
    return build_rows(params, scene).matrices()


def safe_input(
    point: ArrayLike,
    u_nominal: ArrayLike,
    *,
    neighbours: Sequence[tuple[ArrayLike, float]],
    epsilon: float,
    obstacles: Sequence[tuple[ArrayLike, float]],
    ellipses: Sequence[tuple[ArrayLike, float, float, float]],
    gamma_formation: float,
    gamma_obstacle: float,
    gamma_group: float,
    power: float | Mapping[str, float] = 3,
    u_box: float | None = None,
    ellipse_rates: Sequence[tuple[ArrayLike, float]] | None = None,
    obstacle_ellipses: Sequence[tuple[ArrayLike, float, float, float]] = (),
    field: Sequence[float] | None = None,
    gamma_field: float | None = None,
    field_margin: float = 0.0,
    solver: QPWorkspace | None = None,
) -> SafeInput:
    """Safety filter, QP (12): u = argmin ||u - u_nominal||^2 s.t. rows (8)-(11), the
    optional box |u_x|, |u_y| <= u_box and the optional field-boundary rows.

    point: (2,) [x m, y m] this robot's look-ahead point, world frame.
    u_nominal: (2,) [m/s] nominal input (eq. (14)), world frame.
    neighbours: (neighbour_point (2,) [m], desired_distance [m]) per formation edge.
    epsilon: formation tolerance [m] (> 0, < every desired distance).
    obstacles: (centre (2,) [m], radius [m]) circles, eq. (6).
    ellipses: (centre (2,) [m], a [m], b [m], theta [rad]) of other groups, eq. (7).
    gamma_formation, gamma_obstacle, gamma_group: class-K gains (> 0) of the families
        formation, obstacle (circles and obstacle_ellipses), group.
    power: class-K power, a number or a mapping family -> power (families FAMILIES; missing
        families default to 3). beta(h) = gamma sign(h) |h|**power.
    u_box: bound on |u_x| and |u_y| [m/s] (kept hard, never relaxed), or None.
    ellipse_rates: None (paper's rule: ellipses static) or, aligned with ellipses,
        (centre_velocity (2,) [m/s], theta_rate [rad/s]): the `moving` rule.
    obstacle_ellipses: static elliptic obstacles (centre, a, b, theta), family obstacle.
    field: (xmin, xmax, ymin, ymax) [m] -> four boundary CBFs, shrunk by field_margin [m],
        gain gamma_field (defaults to gamma_obstacle).
    solver: optional `QPWorkspace` reused across calls (saves the solver set-up); the answer
        is the same with or without it.

    The same as `solve(build_rows(CbfParams(...), CbfScene(...)), u_nominal, solver)`, with
    solve_time_s covering the whole call.

    Feasibility: with the static rule, if every h >= 0 then u = 0 is feasible: each row reads
    grad h . 0 = 0 >= -beta(h), true because an extended class-K beta has beta(h) >= 0 for
    h >= 0, and the box contains 0. So inside the safe set the QP always has a (unique,
    strictly convex) solution. It can be infeasible only when some h < 0 (noise, delay) or
    with the moving rule (the other ellipse's motion may demand an evasion faster than the
    box allows). Then the nominal input is never used: band rows take slack first, collision
    rows (obstacle, group, field; never the box) only if they cannot hold together (status
    "relaxed", `slack` = the largest row violation of u, `slack_by_family` = which families
    gave way; docs/CBF_API.md); if that fails too, u = 0 (status "stopped").

    Fast path: if u_nominal meets every row (to 1e-12) it is returned exactly, without the
    solver. Otherwise piqp's interior-point answer is polished by an exact 2-D active-set
    step, so rows hold to 1e-7 (checked; a worse answer is treated as a solver failure).

    Raises ValueError for malformed or non-finite inputs (naming the argument), CbfError if
    piqp rejects its settings. Inputs are never mutated.
    """
    t0 = time.perf_counter()
    hx, hy = nominal(u_nominal)
    if solver is None:
        params = CbfParams(
            epsilon, (gamma_formation, gamma_obstacle, gamma_group, gamma_field), power,
            u_box, field, field_margin,
        )  # fmt: skip
    else:  # validated once while the robot passes the same parameters
        params = solver.params((
            epsilon, gamma_formation, gamma_obstacle, gamma_group, gamma_field, power, u_box,
            field, field_margin,
        ))  # fmt: skip
    # tuple.__new__: the same CbfScene without NamedTuple's Python-level __new__ (per tick)
    scene = tuple.__new__(
        CbfScene,
        (point, neighbours, obstacles, ellipses, ellipse_rates, obstacle_ellipses, None),
    )
    return solve_from(build_rows(params, scene), hx, hy, solver, t0)
