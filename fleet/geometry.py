"""Plane geometry shared by every layer: the one copy of each formula.

Pure functions, numpy in, numbers out; no I/O, no Zenoh, no pydantic. Frames: world frame
[m] unless said otherwise; angles [rad]. Everything that computes a look-ahead point, an angle
wrap, the ellipse function h of eq. (7) or its gradient, the rigidity of a framework, hop
distances in a formation graph or the automatic leader calls this module.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
_ELLIPSE_BISECTIONS = 80  # float64 bisection of Eberly's root: exact to rounding

__all__ = [
    "as_positive",
    "as_vector",
    "choose_leader",
    "ellipse_angle",
    "ellipse_angles",
    "ellipse_h",
    "ellipse_terms",
    "hop_distances",
    "is_rigid",
    "lookahead_point",
    "lookahead_points",
    "point_speed_bound",
    "principal_angle",
    "rigidity_rank",
    "to_frame",
    "unwrap_angle",
    "wrap_angle",
    "wrap_angles",
]


# --- argument checks (ValueError naming the argument) -------------------------------


def as_vector(x: ArrayLike, n: int, name: str) -> FloatArray:
    """Copy `x` to a finite float (n,) array or raise ValueError naming the argument."""
    a = np.array(x, dtype=np.float64)  # np.array copies: callers' arrays are never aliased
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    # math.isfinite over n <= 3 floats: several times cheaper than np.all(np.isfinite(a)),
    # and this runs several times per robot per control tick
    if not all(map(math.isfinite, a.tolist())):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def as_positive(x: float, name: str) -> float:
    v = float(x)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite number > 0, got {x!r}")
    return v



# --- angles -------------------------------------------------------------------------------


def wrap_angle(angle: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]."""
    a = math.remainder(float(angle), 2.0 * math.pi)  # in [-pi, pi], exact
    return math.pi if a == -math.pi else a


def wrap_angles(phi: ArrayLike) -> FloatArray:
    """Vectorised `wrap_angle` for the plant's integrator: angles [rad] (any shape) wrapped
    into (-pi, pi]; returns a new array. atan2(sin, cos) is the vector form (numpy has no
    IEEE remainder); it agrees with `wrap_angle` to within one ulp."""
    w = np.arctan2(np.sin(phi), np.cos(phi))
    # arctan2 may return exactly -pi; the convention is the half-open (-pi, pi].
    return np.where(w <= -math.pi, math.pi, w)


def unwrap_angle(prev: float, new: float) -> float:
    """Return `new` + 2 pi k [rad] closest to `prev` [rad], so a sequence of angles stays
    continuous (e.g. the leader's ellipse angle theta, whose rate is then estimated)."""
    return float(prev) + math.remainder(float(new) - float(prev), 2.0 * math.pi)


# --- kinematics -------------------------------------------------------------------------


def lookahead_point(pose: ArrayLike, l: float) -> FloatArray:  # noqa: E741 (paper's symbol)
    """Look-ahead point of a unicycle, eq. (13).

    pose: (3,) [x m, y m, phi rad] wheel centre, world frame.
    l: look-ahead distance [m] (> 0).
    Returns (2,) [x m, y m] world frame: (x + l cos phi, y + l sin phi).
    Raises ValueError for a pose that is not a finite 3-vector or l that is not > 0.
    """
    p = np.array(pose, dtype=np.float64)
    if p.shape != (3,):
        raise ValueError(f"pose must have shape (3,), got {p.shape}")
    x, y, phi = p.tolist()
    ll = float(l)
    if not all(map(math.isfinite, (x, y, phi))):
        raise ValueError(f"pose must be finite, got {[x, y, phi]}")
    if not (ll > 0.0 and math.isfinite(ll)):
        raise ValueError(f"l must be a finite number > 0, got {l!r}")
    return np.array([x + ll * math.cos(phi), y + ll * math.sin(phi)])


def lookahead_points(poses: ArrayLike, l: float) -> FloatArray:  # noqa: E741 (paper's symbol)
    """Vectorised `lookahead_point`: poses (..., 3) [x m, y m, phi rad] wheel centres ->
    (..., 2) [m] look-ahead points, world frame (e.g. (N, 3) or (T, N, 3)). No validation:
    it serves per-sample loops (plant, ground-truth monitor, figures)."""
    q = np.asarray(poses, dtype=np.float64)
    return q[..., :2] + l * np.stack([np.cos(q[..., 2]), np.sin(q[..., 2])], axis=-1)


# --- the group ellipse (section III-C, eq. 7) ----------------------------------------------


def ellipse_angle(leader_point: ArrayLike, centroid: ArrayLike, theta_form_leader: float
                  ) -> float:
    """The paper's ellipse angle theta = atan2(y_L - y_c, x_L - x_c) - theta_form [rad], not
    wrapped (the ellipse, and h of eq. 7, are the same for theta + 2 pi).

    leader_point, centroid: (2,) [m] world frame; theta_form_leader [rad]."""
    return float(ellipse_angles(leader_point, centroid, theta_form_leader))


def ellipse_angles(leader_points: ArrayLike, centroids: ArrayLike, theta_form_leader: float
                   ) -> FloatArray:
    """Vectorised `ellipse_angle`: leader_points, centroids (..., 2) [m] -> (...) [rad]
    (e.g. one angle per instant of a (T, 2) series)."""
    p = np.asarray(leader_points, dtype=np.float64)
    c = np.asarray(centroids, dtype=np.float64)
    return np.asarray(
        np.arctan2(p[..., 1] - c[..., 1], p[..., 0] - c[..., 0]) - float(theta_form_leader)
    )


def ellipse_terms(
    px: float, py: float, cx: float, cy: float, a: float, b: float, theta: float
) -> tuple[float, float, float, float]:
    """Eq. (7) and its derivatives in plain floats (the controller's hot path).

    p = (px, py), centre c = (cx, cy) [m] world frame; semi-axes a, b [m] (a along the axis
    at angle theta [rad]). With q = R(-theta)(p - c):
    h = q1^2 / a^2 + q2^2 / b^2 - 1 (< 0 strictly inside), grad_p h = R(theta) [2 q1 / a^2,
    2 q2 / b^2] [1/m], dh/dtheta = 2 q1 q2 (1/a^2 - 1/b^2) [1/rad]; dh/dc = -grad_p h.
    Returns (h, dh/dpx, dh/dpy, dh/dtheta)."""
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = px - cx, py - cy
    q1 = c * dx + s * dy  # body-frame coordinates q = R(-theta) (p - c)
    q2 = -s * dx + c * dy
    ia2, ib2 = 1.0 / (a * a), 1.0 / (b * b)
    h = q1 * q1 * ia2 + q2 * q2 * ib2 - 1.0
    g1, g2 = 2.0 * q1 * ia2, 2.0 * q2 * ib2  # gradient in the body frame
    return h, c * g1 - s * g2, s * g1 + c * g2, 2.0 * q1 * q2 * (ia2 - ib2)


def ellipse_h(dx: ArrayLike, dy: ArrayLike, a: float, b: float,
              theta: float | ArrayLike) -> FloatArray:
    """Vectorised h of eq. (7) for offsets (dx, dy) = p - c [m] from the centre, any
    broadcasting shapes; theta [rad] a float or an array broadcasting against dx (one angle
    per instant). Returns h, dimensionless. The ground-truth monitor and the scenario checks
    use it; it equals `ellipse_terms`'s h to rounding (the order of operations differs)."""
    ddx = np.asarray(dx, dtype=np.float64)
    ddy = np.asarray(dy, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    q1 = c * ddx + s * ddy
    q2 = -s * ddx + c * ddy
    return np.asarray((q1 / a) ** 2 + (q2 / b) ** 2 - 1.0)


def enlarge_ellipse(
    centre: tuple[float, float], a: float, b: float, theta: float, margin_m: float
) -> tuple[tuple[float, float], float, float, float]:
    """An ellipse (centre [m], a [m], b [m], theta [rad]) that contains every point within
    margin_m [m] >= 0 of the given one: both semi-axes grown by kappa * margin_m with
    kappa = (a + b) / (2 sqrt(a b)) >= 1.

    Why kappa: E' contains E + disc(r) iff its support function h'(u) >= h(u) + r for every
    unit u, h(u) = sqrt(a^2 u1^2 + b^2 u2^2). Growing both axes by d adds
    2 d (a u1^2 + b u2^2) + d^2 to h^2, and h / (a u1^2 + b u2^2) <= kappa, so d = kappa r
    suffices (a + r, b + r does not: a thin ellipse's tips need more). kappa = 1.02 for the
    paper's a = 0.6, b = 0.4."""
    if margin_m < 0 or not math.isfinite(margin_m):
        raise ValueError(f"margin_m = {margin_m}: must be finite and >= 0")
    if margin_m == 0.0:
        return (centre, a, b, theta)
    d = margin_m * (a + b) / (2.0 * math.sqrt(a * b))
    return (centre, a + d, b + d, theta)


def _root_first_quadrant(z0: FloatArray, z1: FloatArray, r0: float) -> FloatArray:
    """The root s of G(s) = (r0 z0 / (s + r0))^2 + (z1 / (s + 1))^2 - 1 (Eberly, "Distance
    from a point to an ellipse"), z0, z1 > 0 (same shape), r0 = (a / b)^2 >= 1. G decreases
    on (-1, inf); the root lies in [z1 - 1, max(0, hypot(r0 z0, z1) - 1)]."""
    g = z0 * z0 + z1 * z1 - 1.0
    lo = z1 - 1.0
    hi = np.where(g < 0.0, 0.0, np.hypot(r0 * z0, z1) - 1.0)
    for _ in range(_ELLIPSE_BISECTIONS):
        mid = 0.5 * (lo + hi)
        n0 = r0 * z0 / (mid + r0)
        n1 = z1 / (mid + 1.0)
        big = n0 * n0 + n1 * n1 - 1.0 > 0.0
        lo = np.where(big, mid, lo)
        hi = np.where(big, hi, mid)
    return 0.5 * (lo + hi)


def ellipse_signed_distance(dx: ArrayLike, dy: ArrayLike, a: float, b: float,
                            theta: float) -> FloatArray:
    """Signed Euclidean distance [m] from points at offsets (dx, dy) [m] (world frame, from
    the centre; any equal shapes) to the ellipse with semi-axes a >= b > 0 [m] at angle theta
    [rad]: > 0 outside, < 0 inside (its magnitude is the penetration depth). Exact to
    1e-6 b: the closest point on the curve by Eberly's robust bisection, including the
    inside points near the major axis whose closest point is off the axis."""
    c, s = math.cos(theta), math.sin(theta)
    ddx = np.asarray(dx, dtype=float)
    ddy = np.asarray(dy, dtype=float)
    y0 = np.abs(c * ddx + s * ddy)  # |u|, |v| in the ellipse frame: first quadrant
    y1 = np.abs(-s * ddx + c * ddy)
    e0, e1 = float(a), float(b)
    r0 = float(np.square(np.float64(e0 / e1)))  # inf (not OverflowError) for absurd shapes
    # off both axes: Eberly's root (near an axis, closer than 1e-6 of its semi-axis, the
    # root is ill-conditioned and the axis formula is within that distance of exact)
    gen = (y0 > 1e-6 * e0) & (y1 > 1e-6 * e1)
    z0 = np.where(gen, y0 / e0, 1.0)
    z1 = np.where(gen, y1 / e1, 1.0)
    sbar = _root_first_quadrant(z0, z1, r0)
    d_gen = np.hypot(r0 * y0 / (sbar + r0) - y0, y1 / (sbar + 1.0) - y1)
    # on the minor axis (y0 = 0): the closest point is the co-vertex (a >= b)
    d_minor = np.abs(y1 - e1)
    # on the major axis (y1 = 0): off-axis closest point when inside near the centre
    denom0 = e0 * e0 - e1 * e1
    xde0 = np.where(e0 * y0 < denom0, e0 * y0 / denom0 if denom0 > 0.0 else 0.0, 1.0)
    xde0 = np.minimum(xde0, 1.0)
    d_major = np.where(
        e0 * y0 < denom0,
        np.hypot(e0 * xde0 - y0, e1 * np.sqrt(np.maximum(1.0 - xde0 * xde0, 0.0))),
        np.abs(y0 - e0),
    )
    d = np.where(gen, d_gen, np.where(y1 > 1e-6 * e1, d_minor, d_major))
    inside = (y0 / e0) ** 2 + (y1 / e1) ** 2 < 1.0
    return np.asarray(np.where(inside, -d, d))


def principal_angle(points: ArrayLike) -> float:
    """Major-axis angle [rad] in (-pi/2, pi/2] of points (n, 2) by PCA; 0 for one point."""
    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        return 0.0
    d = pts - pts.mean(axis=0)
    cov = d.T @ d
    w, vecs = np.linalg.eigh(cov)
    v = vecs[:, int(np.argmax(w))]
    theta = math.atan2(float(v[1]), float(v[0]))
    # The axis has no direction: fold into (-pi/2, pi/2] so the result is deterministic.
    if theta <= -math.pi / 2 + 1e-12:
        theta += math.pi
    elif theta > math.pi / 2 + 1e-12:
        theta -= math.pi
    return theta


def to_frame(points: ArrayLike, centre: ArrayLike, theta: float) -> FloatArray:
    """World points (n, 2) [m] into the frame centred at `centre`, rotated by theta [rad]."""
    c, s = math.cos(theta), math.sin(theta)
    d = np.asarray(points, dtype=float) - np.asarray(centre, dtype=float)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


# --- formation graphs ------------------------------------------------------------------------


def rigidity_rank(points: ArrayLike, edges: Iterable[tuple[int, int]]) -> int:
    """Rank of the rigidity matrix of a framework: points (n, 2) [m], edges as index pairs.
    Row of edge (i, j): (p_i - p_j) in i's columns, (p_j - p_i) in j's columns."""
    pts = np.asarray(points, dtype=float)
    rows = []
    for i, j in edges:
        row = np.zeros(2 * len(pts))
        d = pts[i] - pts[j]
        row[2 * i : 2 * i + 2] = d
        row[2 * j : 2 * j + 2] = -d
        rows.append(row)
    if not rows:
        return 0
    mat = np.array(rows)
    # Tolerance relative to the shape's size so that metres vs millimetres do not matter.
    scale = max(float(np.abs(mat).max()), 1e-12)
    return int(np.linalg.matrix_rank(mat, tol=1e-9 * scale * max(mat.shape)))


def is_rigid(points: ArrayLike, edges: Iterable[tuple[int, int]]) -> bool:
    """Infinitesimal rigidity in the plane: rank = 2n - 3 (n >= 2); a single point is rigid."""
    n = len(np.asarray(points))
    if n < 2:
        return True
    return rigidity_rank(points, edges) == 2 * n - 3


def hop_distances(ids: list[str], edges: list[tuple[str, str]], src: str) -> dict[str, int]:
    """Breadth-first hop counts from src over undirected edges (unreachable ids absent)."""
    adj: dict[str, list[str]] = {i: [] for i in ids}
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    dist = {src: 0}
    queue = deque([src])
    while queue:
        cur = queue.popleft()
        for nxt in adj[cur]:
            if nxt not in dist:
                dist[nxt] = dist[cur] + 1
                queue.append(nxt)
    return dist


def choose_leader(
    ids: list[str], edges: list[tuple[str, str]], excluded: Iterable[str] = ()
) -> str:
    """Automatic leader (docs/SCENARIO.md): among robots not in `excluded` (too close to the
    centroid), one adjacent to all others when one exists (lowest id); else highest degree,
    ties by smallest sum of hop distances to all others, then lowest id."""
    skip = set(excluded)
    cands = [i for i in ids if i not in skip] or list(ids)
    deg = {i: 0 for i in ids}
    for a, b in edges:
        deg[a] += 1
        deg[b] += 1
    n = len(ids)
    full = sorted(i for i in cands if deg[i] == n - 1)
    if full:
        return full[0]

    def key(i: str) -> tuple[int, int, str]:
        return (-deg[i], sum(hop_distances(ids, edges, i).values()), i)

    return min(cands, key=key)


def point_speed_bound(
    v_max: float, omega_max: float, lookahead_m: float, u_box: float | None
) -> float:
    """Largest speed [m/s] of a look-ahead point: |p_dot|^2 = v^2 + (l omega)^2 under the
    unicycle limits, and |u| <= sqrt(2) u_box when the QP has a box (the command is a scaled
    copy of u, agents/robot.scale_to_limits)."""
    s = math.hypot(v_max, lookahead_m * omega_max)
    if u_box is not None:
        s = min(s, math.sqrt(2.0) * u_box)
    return s
