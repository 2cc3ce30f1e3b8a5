"""Data ages and the trust/hold policy of one robot (docs/FAILURES.md). Pure: no I/O.

Every control tick a robot knows, for each *source* of data it acts on, the simulated time
the data refers to (its `stamp`): its own camera pose ("pose"), each formation neighbour's
look-ahead point ("neighbour:<id>") and each other group's ellipse ("ellipse:<g>"). The age
of a source at tick time `now` is `now - stamp` [s]; a source never heard counts as heard at
t = 0 (start-up is not a fault, but a source that never arrives becomes stale).

Policy (why: docs/FAILURES.md):
- age <= max_age_s: trusted. An ellipse older than the scheme's own delay (one control
  period plus camera latency, the ellipse of tick k-1 used at tick k) is enlarged by
  speed_bound * excess age (times a shape factor, `enlarge_ellipse`): a robot of that group
  moved at most that far.
- any source older than max_age_s: the robot holds (the filter is asked for u = 0, so
  it stands still unless standing still is unsafe: agents/robot.py). u = 0 is feasible
  inside the safe set (agents/cbf/), and it keeps every edge whose data is stale at either
  end rigid: both ends of a stale edge hold, or the end that holds is seen fresh by the other,
  whose CBF then works on exact data.
- it resumes on the first tick at which every source is trusted again.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

# enlarge_ellipse lives in fleet.geometry (the scenario rules use it too); re-exported
from fleet.geometry import enlarge_ellipse as enlarge_ellipse
from fleet.geometry import is_rigid
from fleet.geometry import point_speed_bound as point_speed_bound  # re-exported

POSE = "pose"


def neighbour_source(robot: str) -> str:
    return f"neighbour:{robot}"


def ellipse_source(group: str) -> str:
    return f"ellipse:{group}"


def default_max_age(control_hz: float, latency_s: float) -> float:
    """Default trust limit [s]: camera latency plus two control periods (one lost message
    on any link is tolerated without holding, two in a row are not)."""
    return latency_s + 2.0 / control_hz


@dataclass(frozen=True)
class TrustLimits:
    """max_age_s: data older than this [s] is not trusted; expected_ellipse_age_s: the age
    [s] an ellipse has by design (no enlargement up to it); speed_bound_m_s: largest point
    speed [m/s] of any robot."""

    max_age_s: float
    expected_ellipse_age_s: float
    speed_bound_m_s: float

    def __post_init__(self) -> None:
        for name in ("max_age_s", "expected_ellipse_age_s", "speed_bound_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"TrustLimits.{name} = {v}: must be finite and >= 0")


@dataclass(frozen=True)
class TrustDecision:
    """What a robot does this tick: hold (u = 0) or not, the sources that made it hold, and
    the enlargement [m] of each other group's ellipse semi-axes (keyed by group id)."""

    hold: bool
    stale: tuple[str, ...]
    ellipse_margin_m: Mapping[str, float]


def decide(ages: Mapping[str, float], limits: TrustLimits) -> TrustDecision:
    """The policy for the ages [s] of this tick's sources (see the module docstring)."""
    stale = tuple(sorted(s for s, a in ages.items() if a > limits.max_age_s + 1e-9))
    margins: dict[str, float] = {}
    for s, a in ages.items():
        if s.startswith("ellipse:"):
            excess = max(0.0, a - limits.expected_ellipse_age_s)
            margins[s.removeprefix("ellipse:")] = limits.speed_bound_m_s * excess
    return TrustDecision(hold=bool(stale), stale=stale, ellipse_margin_m=margins)


def rigid_without(
    ids: Sequence[str], edges: Iterable[tuple[str, str]], shape: ArrayLike,
    removed: Iterable[tuple[str, str]],
) -> bool:
    """True when the formation graph (ids, edges) stays infinitesimally rigid at `shape`
    ((n, 2) [m], the desired positions, rows aligned with ids) without the `removed` edges:
    the remaining edges then still fix the shape, so a robot may drop the constraints of
    edges whose data is stale instead of holding (docs/FAILURES.md)."""
    gone = {frozenset(e) for e in removed}
    index = {r: k for k, r in enumerate(ids)}
    kept = [(index[a], index[b]) for a, b in edges if frozenset((a, b)) not in gone]
    return is_rigid(np.asarray(shape, dtype=float), kept)


@dataclass
class DataAges:
    """Bookkeeping of a robot's sources: the newest stamp of each, the longest age seen and
    the time spent holding. `sources`: every source the robot needs each tick."""

    sources: Iterable[str]
    newest: dict[str, float] = field(default_factory=dict)
    max_age: dict[str, float] = field(default_factory=dict)
    holding_s: float = 0.0
    hold_episodes: int = 0
    _holding: bool = False

    def __post_init__(self) -> None:
        self.sources = tuple(self.sources)
        for s in self.sources:
            self.newest.setdefault(s, 0.0)
            self.max_age.setdefault(s, 0.0)

    def seen(self, source: str, stamp: float) -> None:
        """Data of `source` referring to time `stamp` [s] was used; keeps the newest."""
        if stamp > self.newest.get(source, -math.inf):
            self.newest[source] = stamp

    def ages(self, now: float, extra: Iterable[str] = ()) -> dict[str, float]:
        """Age [s] of every source at `now` [s], and of the `extra` sources needed this
        tick only (area of interest: the ellipses of the groups near; a source never seen
        counts as seen at t = 0). No bookkeeping: see `record`."""
        out = {s: max(0.0, now - self.newest.get(s, 0.0)) for s in self.sources}
        for s in extra:
            out[s] = max(0.0, now - self.newest.get(s, 0.0))
        return out

    def record(self, ages: Mapping[str, float], holding: bool, dt: float) -> None:
        """Book one control tick of dt [s]: the ages it saw (longest ages) and whether the
        robot held. (The robot books a tick when the next one starts: whether it acts on a
        run's final tick races with the stop, and reports must not depend on that.)"""
        for s, a in ages.items():
            if a > self.max_age.get(s, 0.0):
                self.max_age[s] = a
        if holding:
            self.holding_s += dt
            if not self._holding:
                self.hold_episodes += 1
        self._holding = holding

    def summary(self) -> dict[str, object]:
        return {
            "max_data_age_s": {s: round(a, 6) for s, a in sorted(self.max_age.items())},
            "holding_s": round(self.holding_s, 6),
            "hold_episodes": self.hold_episodes,
        }
