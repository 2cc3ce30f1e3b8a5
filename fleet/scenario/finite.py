"""The message of the finite-number rule (fleet.faults.ConfigModel: every float field of a
scenario and of its faults is finite). pydantic reports the rule as `finite_number` at the
element's location; this names the field as the user wrote it, the value, and the rule with
the field's own bounds and unit, e.g.

    robot.lookahead_m = inf: must be a finite number > 0 [m]
    groups[0].goal.centre = [1.4, NaN]: must be finite numbers (groups[0].goal.centre[1] is nan)

A number inside a list or a pose is shown with its whole list (what the file holds there),
the element named in the parentheses."""

from __future__ import annotations

import types
import typing
from collections.abc import Sequence
from typing import Annotated, Any, Literal, Union

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from fleet.errors import ScenarioError
from fleet.scenario.fail import format_loc, format_value

# Unit of a field from its name's suffix (the schema's naming rule), longest suffix first.
_UNITS = (("_m_s", "m/s"), ("_hz", "Hz"), ("_rad", "rad"), ("_deg", "deg"), ("_m", "m"),
          ("_s", "s"))
_BOUNDS = ((at.Gt, "gt", ">"), (at.Ge, "ge", ">="), (at.Lt, "lt", "<"), (at.Le, "le", "<="))


def finite_error(source: str, root: type[BaseModel], loc: Sequence[Any], value: Any,
                 data: Any = None, more: str = "") -> ScenarioError:
    """The ScenarioError of a non-finite `value` at pydantic's raw `loc` (union tags such as a
    fault's kind included) of the model `root`; `data` is what was validated (TOML-shaped),
    to show the whole list around an element; `more` is appended (other errors' count)."""
    meta, shown = _walk(root, loc)
    rule = _bounds(meta) + _unit(shown)
    path = format_loc(shown)
    if shown and isinstance(shown[-1], int):
        parent = _lookup(data, shown[:-1])
        if isinstance(parent, list | tuple):
            return ScenarioError(
                f"{source}: {format_loc(shown[:-1])} = {format_value(list(parent))}: must be "
                f"finite numbers{rule} ({path} is {format_value(value)}){more}"
            )
    return ScenarioError(f"{source}: {path} = {format_value(value)}: must be a finite "
                         f"number{rule}{more}")


def _walk(root: type[BaseModel], loc: Sequence[Any]) -> tuple[list[Any], list[str | int]]:
    """The constraint metadata of the field at `loc` and the loc as the user wrote it (a
    union's tag dropped: a fault's kind is not a field)."""
    tp: Any = root
    meta: list[Any] = []
    shown: list[str | int] = []
    for part in loc:
        tp, meta = _unwrap(tp, meta)
        if _is_union(tp):
            member = _member(tp, part)
            if member is not None and _kind(member) == part:
                tp = member
                continue  # the tag names the member, not a field
            tp = member
        if isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            info = tp.model_fields[part]
            tp, meta = info.annotation, list(info.metadata)
        elif isinstance(part, int) and typing.get_origin(tp) in (list, tuple):
            args = typing.get_args(tp)
            tp = args[part] if typing.get_origin(tp) is tuple and part < len(args) else args[0]
            meta = []
        else:
            tp, meta = Any, []
        shown.append(part)
    return _unwrap(tp, meta)[1], shown


def _unwrap(tp: Any, meta: list[Any]) -> tuple[Any, list[Any]]:
    """Strip Annotated (collecting its metadata, a Field(...)'s included) and Optional."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            args = typing.get_args(tp)
            extra = [x for m in args[1:] for x in (m.metadata if isinstance(m, FieldInfo) else [m])]
            tp, meta = args[0], [*meta, *extra]
        elif origin in (Union, types.UnionType):
            present = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(present) != 1:
                return tp, meta
            tp = present[0]
        else:
            return tp, meta


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (Union, types.UnionType)


def _member(tp: Any, part: Any) -> Any:
    """The model of a union (Fault) that `part` selects: by its kind tag, else by a field."""
    models = [_unwrap(a, [])[0] for a in typing.get_args(tp)]
    models = [m for m in models if isinstance(m, type) and issubclass(m, BaseModel)]
    for m in models:
        if _kind(m) == part:
            return m
    return next((m for m in models if part in m.model_fields), None)


def _kind(model: type[BaseModel]) -> Any:
    info = model.model_fields.get("kind")
    if info is None or typing.get_origin(info.annotation) is not Literal:
        return None
    return info.default


def _bounds(meta: Sequence[Any]) -> str:
    """' > 0', ' >= 0 and <= 1', ... from annotated_types constraints."""
    out = []
    for m in meta:
        for cls, attr, op in _BOUNDS:
            if isinstance(m, cls):
                out.append(f"{op} {getattr(m, attr):g}")
        if isinstance(m, at.Interval):
            out += [f"{op} {getattr(m, attr):g}" for _, attr, op in _BOUNDS
                    if getattr(m, attr) is not None]
    return " " + " and ".join(out) if out else ""


def _unit(shown: Sequence[str | int]) -> str:
    name = next((p for p in reversed(shown) if isinstance(p, str)), "")
    return next((f" [{unit}]" for suffix, unit in _UNITS if name.endswith(suffix)), "")


def _lookup(data: Any, path: Sequence[str | int]) -> Any:
    node = data
    for part in path:
        if isinstance(part, int) and isinstance(node, list | tuple) and part < len(node):
            node = node[part]
        elif isinstance(part, str) and isinstance(node, dict):
            node = node.get(part)
        else:
            return None
    return node
