"""Ground-truth safety of robot bodies (pure numpy; no I/O).

A body is the disc of `robot.radius_m` r [m] around a robot's WHEEL CENTRE (the plant's
pose, not the look-ahead point). The rules (docs/SCENARIO.md "Placement", docs/DESIGN.md
"Liveness and ground-truth safety"):

- body_obstacle: an obstacle's size is the paper's safety radius R_s, robot size included, so
  a body is clear when its wheel centre is outside the obstacle as written. Clearance [m]: the
  signed Euclidean distance of the wheel centre to the obstacle's boundary (circle d - R;
  ellipse: exact distance to the ellipse curve, `ellipse_signed_distance`), < 0 inside;
- body_boundary: the wheel centre at least r inside the field's edges (field.x, field.y as
  written, `margin_m` not included). A violation family only when `field.boundary_cbf` is on
  (otherwise the scenario allows leaving the field);
- body_intergroup / body_intragroup: two bodies (different / the same group) overlap when
  their wheel centres are closer than 2 r. Clearance |w_i - w_j| - 2 r.

Penetration = -clearance where clearance < 0 [m]. Consecutive negative samples of the same
constraint form one episode, as in analysis.safety.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.geometry import ellipse_signed_distance
from fleet.scenario import Scenario

FloatArray = NDArray[np.float64]

BODY_FAMILIES = ("body_obstacle", "body_boundary", "body_intergroup", "body_intragroup")


@dataclass
class Episode:
    """A violation episode on ground truth: a family, whose (robot, or robot/object), its
    start and end [s] and its worst value (h, or a clearance [m])."""

    family: str
    who: str
    start_s: float
    end_s: float
    worst: float

    def as_dict(self) -> dict[str, Any]:
        return {"family": self.family, "who": self.who, "start_s": self.start_s,
                "end_s": self.end_s, "worst": self.worst}


@dataclass
class _Worst:
    """The smallest clearance [m] of a family so far, when and whose."""

    clearance: float | None = None
    time_s: float | None = None
    who: str | None = None

    def as_dict(self, counts: bool) -> dict[str, Any]:
        pen = 0.0 if self.clearance is None else max(0.0, -self.clearance)
        return {"counts": counts, "min_clearance_m": self.clearance,
                "worst_penetration_m": pen, "time_s": self.time_s, "who": self.who}


class BodyMonitor:
    """Body clearances on ground truth over a run (see the module docstring). Fed wheel-
    centre poses (T, N, 3) [x m, y m, phi rad] in scenario order by `update_many`."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.ids = scenario.robot_ids()
        self.n = len(self.ids)
        self.r = float(scenario.robot.radius_m)
        index = {rid: i for i, rid in enumerate(self.ids)}
        group_of = np.empty(self.n, dtype=int)
        for k, g in enumerate(scenario.groups):
            group_of[[index[r.id] for r in g.robots]] = k
        pi, pj = np.triu_indices(self.n, k=1)
        cross = group_of[pi] != group_of[pj]
        # constraint columns per family: names ("who") and how to evaluate them
        self.pairs = {"body_intergroup": (pi[cross], pj[cross]),
                      "body_intragroup": (pi[~cross], pj[~cross])}
        self.names: dict[str, list[str]] = {
            "body_obstacle": [f"{rid}/obstacle{s}" for rid in self.ids
                              for s in range(len(scenario.obstacles))],
            "body_boundary": list(self.ids),
            **{f: [f"{self.ids[i]}-{self.ids[j]}" for i, j in zip(*self.pairs[f], strict=True)]
               for f in ("body_intergroup", "body_intragroup")},
        }
        self.counts = {f: bool(self.names[f]) for f in BODY_FAMILIES}
        self.counts["body_boundary"] = bool(scenario.field.boundary_cbf)
        self._worst = {f: _Worst() for f in BODY_FAMILIES}
        self._open: dict[tuple[str, str], Episode] = {}
        self._closed: list[Episode] = []

    def clearances(self, poses: ArrayLike) -> dict[str, FloatArray]:
        """Per family the signed clearance [m] of every constraint, (T, K_family), for
        wheel-centre poses (T, N, 3); columns in the order of `self.names[family]`."""
        q = np.asarray(poses, dtype=float)
        w = q[..., :2]  # (T, N, 2) wheel centres
        n_t = w.shape[0]
        obs = np.empty((n_t, self.n, len(self.sc.obstacles)))
        for s, o in enumerate(self.sc.obstacles):
            dx, dy = w[..., 0] - o.centre[0], w[..., 1] - o.centre[1]
            if o.shape == "circle":
                obs[..., s] = np.hypot(dx, dy) - float(o.radius or 0.0)
            else:
                obs[..., s] = ellipse_signed_distance(dx, dy, float(o.a or 1.0),
                                                      float(o.b or 1.0), o.theta)
        f = self.sc.field
        edge = np.minimum(np.minimum(w[..., 0] - f.x[0], f.x[1] - w[..., 0]),
                          np.minimum(w[..., 1] - f.y[0], f.y[1] - w[..., 1]))
        out = {"body_obstacle": obs.reshape(n_t, -1), "body_boundary": edge - self.r}
        for fam, (i, j) in self.pairs.items():
            d = w[:, i] - w[:, j]
            out[fam] = np.hypot(d[..., 0], d[..., 1]) - 2.0 * self.r
        return out

    def update_many(self, ts: ArrayLike, poses: ArrayLike) -> None:
        """Record T samples: ts (T,) [s] non-decreasing, after those recorded; poses
        (T, N, 3). Shapes are checked by the caller (analysis.safety.SafetyMonitor)."""
        tt = np.asarray(ts, dtype=float).reshape(-1)
        for fam, c in self.clearances(poses).items():
            if c.shape[1] == 0:
                continue
            k, col = np.unravel_index(int(np.argmin(c)), c.shape)
            v, w = float(c[k, col]), self._worst[fam]
            if w.clearance is None or v < w.clearance:
                self._worst[fam] = _Worst(v, float(tt[k]), self.names[fam][col])
            if self.counts[fam]:
                self._track(fam, tt, c)

    def _track(self, fam: str, tt: FloatArray, c: FloatArray) -> None:
        """Episodes of negative clearance; only batches that touch one loop over samples."""
        mine = [key for key in self._open if key[0] == fam]
        if not mine and not (c < 0.0).any():
            return
        names = self.names[fam]
        for k in range(len(tt)):
            neg = np.flatnonzero(c[k] < 0.0)
            seen = set()
            for col in neg:
                key = (fam, names[col])
                seen.add(key)
                ep = self._open.get(key)
                if ep is None:
                    self._open[key] = Episode(fam, names[col], float(tt[k]), float(tt[k]),
                                               float(c[k, col]))
                else:
                    ep.end_s = float(tt[k])
                    ep.worst = min(ep.worst, float(c[k, col]))
            for key in [key for key in self._open if key[0] == fam and key not in seen]:
                self._closed.append(self._open.pop(key))

    def violations(self) -> list[dict[str, Any]]:
        """Episodes {family, who, start_s, end_s, worst}: worst = smallest clearance [m]."""
        return [e.as_dict() for e in self._closed + list(self._open.values())]

    def summary(self) -> dict[str, dict[str, Any]]:
        """family -> {counts (a violation family in this run), min_clearance_m (None: no
        constraint), worst_penetration_m (>= 0), time_s and who of the smallest clearance}."""
        return {f: self._worst[f].as_dict(self.counts[f]) for f in BODY_FAMILIES}
