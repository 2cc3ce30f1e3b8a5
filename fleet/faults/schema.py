"""Fault specifications: the union of the registered kinds (`Fault`, discriminated on
`kind`), their windows and link sets, and the compact command-line syntax (docs/FAULTS.md).
Nothing here knows a scenario: the checks of faults against one are the kinds' `check`,
run by fleet.scenario.fault_checks.

The kinds are one module each in fleet.faults.kinds (link_outage, random_loss, delay,
camera_dropout, kill, freeze); fleet.faults.registry finds them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fleet.errors import ScenarioError
from fleet.faults.base import ConfigModel, FaultSpec
from fleet.faults.kinds.camera_dropout import CameraDropout
from fleet.faults.kinds.delay import Delay
from fleet.faults.kinds.freeze import Freeze
from fleet.faults.kinds.kill import Kill
from fleet.faults.kinds.link_outage import LinkOutage, outage_selector
from fleet.faults.kinds.random_loss import RandomLoss
from fleet.faults.registry import KINDS, FaultKinds
from fleet.faults.selectors import (
    CATEGORY_ALIASES,
    LINK_CATEGORIES,
    Selector,
    parse_selector,
    split_pair,
)

__all__ = [
    "CATEGORY_ALIASES", "FAULT_KINDS", "LINK_CATEGORIES", "AnyFault", "CameraDropout",
    "ConfigModel", "Delay", "Fault", "Freeze", "Kill", "LinkOutage", "RandomLoss", "Selector",
    "end_time", "format_spec", "outage_selector", "parse_selector", "parse_spec",
    "selectors_of", "split_pair",
]

FAULT_KINDS = KINDS.names

# One fault of a run, whatever its kind (every kind's model is a FaultSpec).
AnyFault = FaultSpec
if TYPE_CHECKING:
    Fault = FaultSpec
else:
    # the type of a `[[faults]]` entry: the registered kinds' models, discriminated on `kind`
    Fault = KINDS.union()


def end_time(f: FaultSpec) -> float:
    """End of a fault's window [s] (inf when it lasts to the end of the run; a kill lasts)."""
    return f.end_s()


def selectors_of(f: FaultSpec) -> list[Selector]:
    """The link sets a transport-level fault acts on ([] for kill/freeze)."""
    return f.selectors()


# ------------------------------------------------------------------ compact command syntax


def parse_spec(text: str, kinds: FaultKinds = KINDS) -> dict[str, Any]:
    """A compact fault SPEC -> the same table a `[[faults]]` entry holds (not yet validated).

    `KIND:KEY=VALUE,KEY=VALUE...`, e.g. `link_outage:edge=r1-r2,at=15,for=5,dir=both`,
    `random_loss:p=0.2,links=all`, `delay:s=0.1,links=group:g1+category:command`,
    `camera_dropout:robot=r3,at=12,for=2`, `kill:robot=r2,at=15`,
    `freeze:robot=r2,at=15,for=3`. Aliases: at=at_s, for=duration_s and the kinds' own
    (dir=direction, s=delay_s); a value is read by the type its field has in the kinds of
    `kinds` (a number, an integer, links joined with '+', pairs A-B or A~B when ids contain
    '-')."""
    spec = text.strip()
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    if kind not in kinds.names:
        raise ScenarioError(f"--fault {text!r}: kind {kind!r} must be one of {list(kinds.names)}")
    out: dict[str, Any] = {"kind": kind}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not eq or not key or not raw:
            raise ScenarioError(f"--fault {text!r}: {item!r} must be KEY=VALUE")
        key = kinds.aliases.get(key, key)
        if key in out:
            raise ScenarioError(f"--fault {text!r}: {key} given twice")
        out[key] = _spec_value(text, key, raw, kinds)
    return out


def _spec_value(text: str, key: str, raw: str, kinds: FaultKinds) -> Any:
    """One SPEC value, read by the type of field `key` (as text when no kind has it)."""
    how = kinds.value_types.get(key, "text")
    if how == "pair":
        pair = split_pair(raw)
        if pair is None:
            raise ScenarioError(
                f"--fault {text!r}: {key} = {raw!r}: must be A-B (A~B when ids contain '-')"
            )
        return list(pair)
    if how == "list":
        return [s for s in raw.split("+") if s]
    if how == "int":
        try:
            return int(raw)
        except ValueError:
            raise ScenarioError(f"--fault {text!r}: {key} = {raw!r}: must be an integer"
                                ) from None
    if how == "float":
        try:
            return float(raw)
        except ValueError:
            raise ScenarioError(f"--fault {text!r}: {key} = {raw!r}: must be a number"
                                ) from None
    return raw


def format_spec(f: FaultSpec) -> str:
    """The compact SPEC of a fault (inverse of parse_spec up to aliases and defaults)."""
    parts: list[str] = []
    for key, value in f.model_dump(exclude_defaults=True).items():
        if key == "kind" or value is None:
            continue
        if isinstance(value, list | tuple):
            # lists (links) are joined with '+', pairs (tuples) with '-'
            value = ("+" if isinstance(value, list) else "-").join(str(v) for v in value)
        parts.append(f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}")
    return f"{f.kind}:" + ",".join(parts)
