"""Ground-truth safety metrics of a run (pure numpy; no I/O).

`SafetyMonitor` is fed wheel-centre poses from `Truth` (scenario order) and evaluates, on
the TRUE look-ahead points p_i = (x + l cos phi, y + l sin phi) [m] (world frame):

- formation: every edge's distance d_ij [m], error |d_ij - a_ij| [m] and
  h = min(h_fmu, h_fml) [m^2] (paper eqs 4, 5);
- obstacle: h of every robot vs every static obstacle [m^2 for circles (eq 6), unitless for
  ellipses (eq 7)];
- group: h_avf (eq 7, unitless) of every robot vs every OTHER group's true ellipse: centre =
  true centroid of that group's look-ahead points, theta = atan2(p_leader - c) -
  leader.theta_form, a/b from the scenario;
- boundary: each robot's margin [m] to the field's edges (minus `field.margin_m`); it is a
  violation family only when `field.boundary_cbf` is on (otherwise leaving the field is
  allowed by the scenario);
- the minimum distance [m] between look-ahead points of robots in different groups, and each
  robot's goal error [m];
- bodies (analysis.bodies.BodyMonitor, on the wheel centres): obstacle, boundary,
  inter-group and intra-group clearances [m]; their episodes are violations too.

A violation is a ground-truth h < 0; consecutive negative samples of the same constraint form
one episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analysis.bodies import BodyMonitor, Episode
from fleet.errors import ConfigError
from fleet.geometry import ellipse_angles, ellipse_h, lookahead_points
from fleet.scenario import Scenario

FloatArray = NDArray[np.float64]

FAMILIES = ("formation", "obstacle", "group", "boundary")
_INITIAL_CAPACITY = 1024


@dataclass(frozen=True)
class SafetySample:
    """Everything evaluated at one instant t [s]. Arrays are new (never shared).

    edge_distance, edge_error (E,) [m]; h_formation (E,) min(h_fmu, h_fml) [m^2];
    h_obstacle (N, S); h_group (N, G) with NaN for a robot's own group; boundary_margin (N,)
    [m]; goal_error (N,) [m]; min_intergroup_distance [m] (None with one group);
    min_h: family -> min over its constraints (None when the family has none)."""

    t: float
    points: FloatArray
    edge_distance: FloatArray
    edge_error: FloatArray
    h_formation: FloatArray
    h_obstacle: FloatArray
    h_group: FloatArray
    boundary_margin: FloatArray
    goal_error: FloatArray
    min_intergroup_distance: float | None
    min_h: dict[str, float | None]


class _Growing:
    """A (T, *shape) float array that grows by doubling: amortised O(1) per row, bounded
    overhead (at most 2x the samples stored), no per-sample Python objects."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self._buf = np.full((_INITIAL_CAPACITY, *shape), np.nan)
        self.n = 0

    def extend(self, rows: ArrayLike) -> None:
        """Append rows (K, *shape) in order."""
        r = np.asarray(rows, dtype=float)
        need = self.n + len(r)
        if need > len(self._buf):
            size = len(self._buf)
            while size < need:
                size *= 2
            bigger = np.full((size, *self._buf.shape[1:]), np.nan)
            bigger[: self.n] = self._buf[: self.n]
            self._buf = bigger
        self._buf[self.n : need] = r
        self.n = need

    def view(self) -> FloatArray:
        return self._buf[: self.n].copy()



def _min_or_none(values: FloatArray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite.min()) if finite.size else None


def _row_min(values: FloatArray) -> FloatArray:
    """Per-row minimum over the finite entries of (T, K); NaN for a row with none."""
    if values.shape[1] == 0:
        return np.full(values.shape[0], np.nan)
    m = np.where(np.isfinite(values), values, np.inf).min(axis=1)
    return np.where(np.isinf(m), np.nan, m)


@dataclass(frozen=True)
class _Batch:
    """`SafetySample` fields for T instants, each with a leading T axis (see `sample`)."""

    t: FloatArray
    points: FloatArray
    edge_distance: FloatArray
    edge_error: FloatArray
    h_formation: FloatArray
    h_obstacle: FloatArray
    h_group: FloatArray
    boundary_margin: FloatArray
    goal_error: FloatArray
    min_intergroup_distance: FloatArray
    has_inter: bool
    family_min: FloatArray  # (T, len(FAMILIES)), NaN where a family has no constraint

    def sample(self, k: int) -> SafetySample:
        """Instant k as a SafetySample (copies, never views)."""
        fm = self.family_min[k]
        return SafetySample(
            t=float(self.t[k]),
            points=self.points[k].copy(),
            edge_distance=self.edge_distance[k].copy(),
            edge_error=self.edge_error[k].copy(),
            h_formation=self.h_formation[k].copy(),
            h_obstacle=self.h_obstacle[k].copy(),
            h_group=self.h_group[k].copy(),
            boundary_margin=self.boundary_margin[k].copy(),
            goal_error=self.goal_error[k].copy(),
            min_intergroup_distance=float(self.min_intergroup_distance[k])
            if self.has_inter else None,
            min_h={f: None if math.isnan(fm[i]) else float(fm[i])
                   for i, f in enumerate(FAMILIES)},
        )


class SafetyMonitor:
    """Ground-truth safety bookkeeping over a run (see the module docstring)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.ids = scenario.robot_ids()
        self.n = len(self.ids)
        index = {rid: i for i, rid in enumerate(self.ids)}
        self.ell = scenario.robot.lookahead_m

        # Formation edges (E): robot indices, desired distance a [m], tolerance eps [m].
        ei, ej, ea, eeps, names = [], [], [], [], []
        for g in scenario.groups:
            dists = g.distances
            edges = g.edge_list()
            if edges and (dists is None or len(dists) != len(edges)):
                raise ConfigError(
                    f"group {g.id}: scenario not resolved (distances missing for its edges)"
                )
            for (a, b), d in zip(edges, dists or [], strict=False):
                ei.append(index[a])
                ej.append(index[b])
                ea.append(float(d))
                eeps.append(float(g.epsilon))
                names.append(f"{a}-{b}")
        self.edge_i = np.array(ei, dtype=int)
        self.edge_j = np.array(ej, dtype=int)
        self.edge_a = np.array(ea, dtype=float)
        self.edge_eps = np.array(eeps, dtype=float)
        self.edge_names = names

        # Groups: member indices, leader index and theta_form, semi-axes.
        self.group_ids = [g.id for g in scenario.groups]
        self.group_of = np.empty(self.n, dtype=int)
        self.members: list[NDArray[np.int_]] = []
        self.leader_idx: list[int] = []
        self.leader_form: list[float] = []
        self.axes: list[tuple[float, float]] = []
        for k, g in enumerate(scenario.groups):
            idx = np.array([index[r.id] for r in g.robots], dtype=int)
            self.members.append(idx)
            self.group_of[idx] = k
            leader = g.leader or g.robots[0].id
            self.leader_idx.append(index[leader])
            self.leader_form.append(float(scenario.robot_by_id(leader).theta_form or 0.0))
            if g.ellipse.a is None or g.ellipse.b is None:
                raise ConfigError(f"group {g.id}: scenario not resolved (ellipse a/b missing)")
            self.axes.append((float(g.ellipse.a), float(g.ellipse.b)))
        self.n_groups = len(self.group_ids)
        # Pairs of robots in different groups (i < j), for the inter-group distance.
        pi, pj = np.triu_indices(self.n, k=1)
        cross = self.group_of[pi] != self.group_of[pj]
        self.cross_i, self.cross_j = pi[cross], pj[cross]

        goals = []
        for rid in self.ids:
            goal = scenario.robot_by_id(rid).goal
            goals.append(goal if goal is not None else (math.nan, math.nan))
        self.goals = np.array(goals, dtype=float).reshape(self.n, 2)
        self.n_obstacles = len(scenario.obstacles)
        self.boundary_is_constraint = scenario.field.boundary_cbf

        e = len(self.edge_a)
        self._t = _Growing(())
        self._edge_d = _Growing((e,))
        self._family_min = _Growing((len(FAMILIES),))
        self._robot_h = {f: _Growing((self.n,)) for f in FAMILIES}
        self._goal_err = _Growing((self.n,))
        self._inter = _Growing(())
        self._open: dict[tuple[str, str], Episode] = {}
        self._closed: list[Episode] = []
        self._max_err: float | None = None
        self._min_h: dict[str, float | None] = dict.fromkeys(FAMILIES)
        self._min_inter: float | None = None
        self.bodies = BodyMonitor(scenario)

    # -- evaluation (pure functions of pose sets) ------------------------------------------
    def evaluate(self, t: float, poses: ArrayLike) -> SafetySample:
        """All ground-truth quantities at time t [s] for wheel-centre poses (N, 3)
        [x m, y m, phi rad] in scenario order. Does not record anything."""
        q = np.asarray(poses, dtype=float)
        if q.shape != (self.n, 3):
            raise ConfigError(f"poses must have shape ({self.n}, 3), got {q.shape}")
        return self._evaluate_many(np.array([float(t)]), q[None]).sample(0)

    def _evaluate_many(self, ts: FloatArray, q: FloatArray) -> _Batch:
        """Every quantity of `evaluate` for T instants at once: ts (T,) [s], q (T, N, 3).
        One vectorised pass, so the orchestrator's cost per plant step stays small."""
        p = lookahead_points(q, self.ell)  # (T, N, 2)
        n_t = len(ts)

        diff = p[:, self.edge_i] - p[:, self.edge_j]
        d2 = np.einsum("tij,tij->ti", diff, diff)
        d = np.sqrt(d2)
        h_fmu = (self.edge_a + self.edge_eps) ** 2 - d2
        h_fml = d2 - (self.edge_a - self.edge_eps) ** 2
        h_form = np.minimum(h_fmu, h_fml)

        h_obs = np.empty((n_t, self.n, self.n_obstacles))
        for s, obs in enumerate(self.sc.obstacles):
            dx = p[..., 0] - obs.centre[0]
            dy = p[..., 1] - obs.centre[1]
            if obs.shape == "circle":
                r = float(obs.radius or 0.0)
                h_obs[..., s] = dx * dx + dy * dy - r * r
            else:
                h_obs[..., s] = ellipse_h(
                    dx, dy, float(obs.a or 1.0), float(obs.b or 1.0), obs.theta
                )

        h_grp = np.full((n_t, self.n, self.n_groups), np.nan)
        if self.n_groups > 1:
            for m in range(self.n_groups):
                c = p[:, self.members[m]].mean(axis=1)  # (T, 2)
                lead = p[:, self.leader_idx[m]]
                theta = ellipse_angles(lead, c, self.leader_form[m])  # (T,)
                a, b = self.axes[m]
                others = self.group_of != m
                h_grp[:, others, m] = ellipse_h(
                    p[:, others, 0] - c[:, 0:1], p[:, others, 1] - c[:, 1:2], a, b,
                    theta[:, None],
                )

        f = self.sc.field
        mg = f.margin_m
        boundary = np.minimum(
            np.minimum(p[..., 0] - f.x[0] - mg, f.x[1] - mg - p[..., 0]),
            np.minimum(p[..., 1] - f.y[0] - mg, f.y[1] - mg - p[..., 1]),
        )
        inter = np.full(n_t, np.nan)
        if self.cross_i.size:
            cd = p[:, self.cross_i] - p[:, self.cross_j]
            inter = np.sqrt(np.einsum("tij,tij->ti", cd, cd).min(axis=1))
        goal_err = np.hypot(p[..., 0] - self.goals[:, 0], p[..., 1] - self.goals[:, 1])
        return _Batch(
            t=ts.astype(float), points=p, edge_distance=d, edge_error=np.abs(d - self.edge_a),
            h_formation=h_form, h_obstacle=h_obs, h_group=h_grp, boundary_margin=boundary,
            goal_error=goal_err, min_intergroup_distance=inter, has_inter=bool(self.cross_i.size),
            family_min=np.stack([
                _row_min(h_form), _row_min(h_obs.reshape(n_t, -1)),
                _row_min(h_grp.reshape(n_t, -1)), _row_min(boundary),
            ], axis=1),
        )

    # -- recording -------------------------------------------------------------------------
    def update(self, t: float, poses: ArrayLike) -> SafetySample:
        """Evaluate at time t [s] (poses (N, 3), scenario order), record the sample for the
        summary and time series, and track violation episodes. Times must not decrease."""
        q = np.asarray(poses, dtype=float)
        if q.shape != (self.n, 3):
            raise ConfigError(f"poses must have shape ({self.n}, 3), got {q.shape}")
        return self.update_many([t], q[None])

    def update_many(self, ts: ArrayLike, poses: ArrayLike) -> SafetySample:
        """Record T samples at once, exactly as T calls of `update` would (tested): ts (T,)
        [s], non-decreasing and after the samples already recorded; poses (T, N, 3)
        [x m, y m, phi rad]. Returns the last sample. T >= 1."""
        tt = np.asarray(ts, dtype=float).reshape(-1)
        q = np.asarray(poses, dtype=float)
        if tt.size == 0 or q.shape != (tt.size, self.n, 3):
            raise ConfigError(
                f"poses must have shape ({tt.size}, {self.n}, 3) for {tt.size} times "
                f"(at least one), got {q.shape}"
            )
        b = self._evaluate_many(tt, q)
        self.bodies.update_many(tt, q)
        self._t.extend(b.t)
        self._edge_d.extend(b.edge_distance)
        self._family_min.extend(b.family_min)
        for fam, arr in self._per_robot(b).items():
            self._robot_h[fam].extend(arr)
        self._goal_err.extend(b.goal_error)
        self._inter.extend(b.min_intergroup_distance)

        if b.edge_error.size:
            m = float(b.edge_error.max())
            self._max_err = m if self._max_err is None else max(self._max_err, m)
        for k, fam in enumerate(FAMILIES):
            v = _min_or_none(b.family_min[:, k])
            if v is not None:
                cur = self._min_h[fam]
                self._min_h[fam] = v if cur is None else min(cur, v)
        if b.has_inter:
            v_i = float(np.min(b.min_intergroup_distance))
            cur_i = self._min_inter
            self._min_inter = v_i if cur_i is None else min(cur_i, v_i)
        fm = b.family_min.copy()
        if not self.boundary_is_constraint:
            fm[:, FAMILIES.index("boundary")] = np.nan
        with np.errstate(invalid="ignore"):
            any_negative = bool((fm < 0).any())
        if any_negative or self._open:
            # episodes need the sample order: only batches touching a violation loop
            for k in range(len(tt)):
                self._track(b.sample(k))
        return b.sample(len(tt) - 1)

    def _per_robot(self, b: _Batch) -> dict[str, FloatArray]:
        """Each robot's smallest h per family (T, N), NaN where it has no constraint."""
        n_t = len(b.t)
        by_robot = np.full((self.n, n_t), np.inf)  # robot-major for ufunc.at over edges
        np.minimum.at(by_robot, self.edge_i, b.h_formation.T)
        np.minimum.at(by_robot, self.edge_j, b.h_formation.T)
        form = by_robot.T.copy()
        form[~np.isfinite(form)] = np.nan
        obs = (b.h_obstacle.min(axis=2) if self.n_obstacles
               else np.full((n_t, self.n), np.nan))
        if self.n_groups > 1:
            g = np.where(np.isnan(b.h_group), np.inf, b.h_group).min(axis=2)
            grp = np.where(np.isinf(g), np.nan, g)
        else:
            grp = np.full((n_t, self.n), np.nan)
        return {
            "formation": form,
            "obstacle": obs,
            "group": grp,
            "boundary": b.boundary_margin.copy(),
        }

    def _negatives(self, s: SafetySample) -> list[tuple[str, str, float]]:
        out: list[tuple[str, str, float]] = []
        for k in np.flatnonzero(s.h_formation < 0):
            out.append(("formation", self.edge_names[k], float(s.h_formation[k])))
        for i, j in zip(*np.nonzero(s.h_obstacle < 0), strict=True):
            out.append(("obstacle", f"{self.ids[i]}/obstacle{j}", float(s.h_obstacle[i, j])))
        with np.errstate(invalid="ignore"):
            neg_g = s.h_group < 0  # NaN (own group) compares False
        for i, m in zip(*np.nonzero(neg_g), strict=True):
            out.append(("group", f"{self.ids[i]}/{self.group_ids[m]}", float(s.h_group[i, m])))
        if self.boundary_is_constraint:
            for i in np.flatnonzero(s.boundary_margin < 0):
                out.append(("boundary", self.ids[i], float(s.boundary_margin[i])))
        return out

    def _track(self, s: SafetySample) -> None:
        seen: set[tuple[str, str]] = set()
        for fam, who, h in self._negatives(s):
            key = (fam, who)
            seen.add(key)
            ep = self._open.get(key)
            if ep is None:
                self._open[key] = Episode(fam, who, s.t, s.t, h)
            else:
                ep.end_s = s.t
                ep.worst = min(ep.worst, h)
        for key in [k for k in self._open if k not in seen]:
            self._closed.append(self._open.pop(key))

    # -- results ---------------------------------------------------------------------------
    @property
    def samples(self) -> int:
        return self._t.n

    def violations(self) -> list[dict[str, Any]]:
        """Episodes {family, who, start_s, end_s, worst} (closed and still open), by start.
        end_s is the time of the episode's last negative sample; worst its smallest h."""
        eps = [e.as_dict() for e in self._closed + list(self._open.values())]
        eps += self.bodies.violations()
        eps.sort(key=lambda e: (e["start_s"], e["family"], e["who"]))
        return eps

    def summary(self) -> dict[str, Any]:
        """The report's safety keys (None where the quantity does not exist)."""
        return {
            "formation_max_abs_error_m": self._max_err,
            "min_h_formation": self._min_h["formation"],
            "min_h_obstacle": self._min_h["obstacle"] if self.n_obstacles else None,
            "min_h_group": self._min_h["group"] if self.n_groups > 1 else None,
            "min_intergroup_distance_m": self._min_inter if self.n_groups > 1 else None,
            "violations": self.violations(),
            "bodies": self.bodies.summary(),
        }

    def time_series(self) -> dict[str, Any]:
        """Copies of the recorded series (T = samples):

        t (T,) [s]; edge_distance (T, E) [m] with edge_names (E,); min_h: family -> (T,)
        (NaN where the family has no constraint); robot_h: family -> (T, N) per-robot min h;
        goal_error (T, N) [m]; min_intergroup_distance (T,) [m] (NaN with one group);
        robots (N,) ids."""
        fam = self._family_min.view()
        return {
            "t": self._t.view(),
            "robots": list(self.ids),
            "edge_names": list(self.edge_names),
            "edge_distance": self._edge_d.view(),
            "min_h": {f: fam[:, k].copy() for k, f in enumerate(FAMILIES)},
            "robot_h": {f: self._robot_h[f].view() for f in FAMILIES},
            "goal_error": self._goal_err.view(),
            "min_intergroup_distance": self._inter.view(),
        }


