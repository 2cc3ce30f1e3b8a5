"""The one shape of a scenario error: `<source>: <field path> = <value>: <rule>` (or without
the value where showing it would not help). Every check of fleet.scenario builds its
ScenarioError with a `Fail`."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel

from fleet.errors import ScenarioError


def format_loc(loc: Sequence[Any]) -> str:
    """A field path as the user writes it: `groups[0].goal.centre[1]` (list indices as
    [i]); `(top level)` for an empty path."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def format_value(value: Any) -> str:
    """A value as it would be written in TOML-ish form (short)."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, BaseModel):
        value = value.model_dump()
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


class Fail:
    """Builds ScenarioErrors that name the source, the field path, the value and the rule."""

    def __init__(self, source: str) -> None:
        self.source = source

    def __call__(
        self, path: str, rule: str, value: Any = ..., *, show: bool = True
    ) -> ScenarioError:
        if value is ... or not show:
            return ScenarioError(f"{self.source}: {path}: {rule}")
        return ScenarioError(f"{self.source}: {path} = {format_value(value)}: {rule}")
