"""`CbfParams`: the safety filter's parameters, validated once.

Gains and powers per family (FAMILIES), the formation tolerance, the input box and the field
box. A robot can build one per run; `safe_input` builds one per call from its keyword
arguments (which is why this is a cheap tuple and not a dataclass: it is on the per-tick
path). Every error is a ValueError naming the field and the value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

__all__ = ["FAMILIES", "CbfParams"]

# Families of class-K gains and powers, in the order of `CbfParams.gamma` / `.power`.
FAMILIES = ("formation", "obstacle", "group", "field")
Quad = tuple[float, float, float, float]
_INF = math.inf


def _positive(v: Any, name: str) -> float:
    """float(v) if it is finite and > 0 (NaN fails `0 < v < inf` too), else ValueError."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        f = math.nan
    if not 0.0 < f < _INF:
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return f


def _quad(vals: Sequence[Any], what: str) -> Quad:
    """Four per-family values (FAMILIES order) as floats, each finite and > 0, else a
    ValueError naming the family, e.g. "gamma['group'] must be a finite number > 0, got 0"
    (the name is formatted on error only: this runs on every safe_input call)."""
    try:
        a, b, c, d = float(vals[0]), float(vals[1]), float(vals[2]), float(vals[3])
        if 0.0 < a < _INF and 0.0 < b < _INF and 0.0 < c < _INF and 0.0 < d < _INF:
            return a, b, c, d
    except (TypeError, ValueError):
        pass
    for f, v in zip(FAMILIES, vals, strict=True):
        _positive(v, what.format(f))
    raise ValueError(f"{what.format('?')}: no finite positive values in {vals!r}")


def _unknown_families(m: Mapping[str, Any], what: str) -> None:
    for k in m:
        if k not in FAMILIES:
            raise ValueError(f"unknown {what} families {sorted(set(m) - set(FAMILIES))}; "
                             f"use {FAMILIES}")


def _gains(gamma: Mapping[str, float] | Sequence[float | None]) -> Quad:
    """(formation, obstacle, group, field) gains from a family mapping or a 3- or 4-sequence
    in FAMILIES order; a missing (or None) field gain is the obstacle gain."""
    if type(gamma) is tuple and len(gamma) == 4:  # safe_input's form, checked first
        gf, go, gg, gfd = gamma
        if gfd is None:
            gfd = go
        if type(gf) is float and type(go) is float and type(gg) is float \
                and type(gfd) is float and 0.0 < gf < _INF and 0.0 < go < _INF \
                and 0.0 < gg < _INF and 0.0 < gfd < _INF:
            return gf, go, gg, gfd
    vals: list[Any]
    if type(gamma) is not tuple and isinstance(gamma, Mapping):  # (ABC check: slow)
        _unknown_families(gamma, "gamma")
        missing = [f for f in FAMILIES[:3] if f not in gamma]
        if missing:
            raise ValueError(f"gamma has no gain for {missing}")
        vals = [gamma["formation"], gamma["obstacle"], gamma["group"], gamma.get("field")]
    else:
        vals = list(gamma)
        if len(vals) == 3:
            vals.append(None)
        if len(vals) != 4:
            raise ValueError(f"gamma must have 3 or 4 gains {FAMILIES}, got {gamma!r}")
    if vals[3] is None:
        vals[3] = vals[1]
    return _quad(vals, "gamma[{!r}]")


def _powers(power: float | Mapping[str, float] | Sequence[float]) -> Quad:
    """(formation, obstacle, group, field) powers from a number, a family mapping (missing
    families: 3) or a 4-sequence in FAMILIES order."""
    if type(power) is int or type(power) is float:  # the common case first
        v = _positive(power, "power")
        return v, v, v, v
    if isinstance(power, Mapping):
        _unknown_families(power, "power")
        g = power.get
        return _quad((g("formation", 3.0), g("obstacle", 3.0), g("group", 3.0),
                      g("field", 3.0)), "power for family {!r}")
    if isinstance(power, Sequence) and not isinstance(power, str) and len(power) == 4:
        return _quad(power, "power for family {!r}")
    v = _positive(power, "power")
    return v, v, v, v


def _field(field: Sequence[float], margin: float) -> Quad:
    try:
        xmin, xmax, ymin, ymax = (float(v) for v in field)
    except (TypeError, ValueError):
        raise ValueError(f"field must be (xmin, xmax, ymin, ymax) [m], got {field!r}") from None
    if not (xmin + margin < xmax - margin and ymin + margin < ymax - margin):
        raise ValueError(f"field {tuple(field)} with margin {margin} is empty")
    return xmin, xmax, ymin, ymax


class _Fields(NamedTuple):
    epsilon: float
    gamma: Quad
    power: Quad
    u_box: float | None
    field: Quad | None
    field_margin: float
    neg_slope: float | None
    band_floor: float | None = None


class CbfParams(_Fields):
    """Validated parameters of the safety filter (immutable).

    epsilon: formation tolerance [m] (> 0; every desired distance must exceed it).
    gamma: class-K gains (> 0) per family, a mapping {"formation", "obstacle", "group",
        optional "field"} or a sequence in FAMILIES order; the field gain defaults to the
        obstacle gain. Stored as a 4-tuple (formation, obstacle, group, field).
    power: class-K powers (> 0): one number, a family mapping (missing families: 3) or a
        4-sequence. Stored as a 4-tuple. beta(h) = gamma sign(h) |h|**power.
    u_box: bound on |u_x| and |u_y| [m/s] (finite, >= 0), or None for no box.
    field: (xmin, xmax, ymin, ymax) [m] world frame -> four boundary rows, or None.
    field_margin: the field is shrunk by this [m] on every side (finite; the shrunk field
        must not be empty).
    neg_slope: None (the paper's beta everywhere) or kappa > 0 [1/s]: for h < 0 the rows
        use beta(h) = min(gamma sign(h) |h|**power, kappa h), so that recovery from h < 0 is
        at least linear (gamma h^3 is vanishingly flat near 0).
    band_floor: None (the paper: a relaxed band row may give way without limit) or the
        distance [m] (> 0) between two neighbours' points below which no relaxation takes
        the lower band row (5): where their bodies would touch. Its row, h = ||p - p_j||^2 -
        band_floor^2, has the lower band row's gradient, so it bounds that row's slack.

    Raises ValueError naming the field and the value. `_replace` validates again.
    """

    __slots__ = ()

    def __new__(
        cls,
        epsilon: float,
        gamma: Mapping[str, float] | Sequence[float | None],
        power: float | Mapping[str, float] | Sequence[float] = 3,
        u_box: float | None = None,
        field: Sequence[float] | None = None,
        field_margin: float = 0.0,
        neg_slope: float | None = None,
        band_floor: float | None = None,
    ) -> CbfParams:
        eps = _positive(epsilon, "epsilon")
        gains = _gains(gamma)
        powers = _powers(power)
        box: float | None = None
        if u_box is not None:
            box = float(u_box)
            if not 0.0 <= box < _INF:
                raise ValueError(f"u_box must be a finite number >= 0 or None, got {u_box!r}")
        mg = float(field_margin)
        if not -_INF < mg < _INF:
            raise ValueError(f"field_margin must be a finite number [m], got {field_margin!r}")
        slope = None if neg_slope is None else _positive(neg_slope, "neg_slope")
        floor = None if band_floor is None else _positive(band_floor, "band_floor")
        fields = (eps, gains, powers, box, None if field is None else _field(field, mg), mg,
                  slope, floor)
        return tuple.__new__(cls, fields)

    def _replace(self, **changes: Any) -> CbfParams:
        """A copy with `changes`, validated like a new one (NamedTuple's would skip it)."""
        return CbfParams(**{**self._asdict(), **changes})
