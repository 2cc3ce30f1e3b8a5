"""Loading a scenario: TOML file -> `--set PATH=VALUE` overrides -> `--fault SPEC` faults ->
schema validation (pydantic errors translated into one ScenarioError) -> resolution of the
derived fields (fleet.scenario.resolve). Also the JSON forms processes receive, and the
validation of a fault injected at run time."""

from __future__ import annotations

import copy
import json
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ValidationError

from fleet.errors import ScenarioError
from fleet.faults import KINDS, AnyFault, FaultKinds, parse_spec
from fleet.scenario.fail import format_loc, format_value
from fleet.scenario.finite import finite_error
from fleet.scenario.resolve import resolve
from fleet.scenario.schema import Scenario, scenario_model

# ------------------------------------------------------------------------ pydantic errors


_PYDANTIC_RULES: dict[str, str] = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "string_pattern_mismatch": "must match {pattern} (a simple key chunk)",
    "extra_forbidden": "unknown field (not in the schema)",
    "missing": "required field is missing",
    "too_short": "must have at least {min_length} item(s)",
    "literal_error": "must be one of {expected}",
    "float_type": "must be a number",
    "int_type": "must be an integer",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "model_type": "must be a table",
    "dict_type": "must be a table",
    "too_long": "must have at most {max_length} item(s)",
}


def _from_validation_error(source: str, exc: ValidationError, data: Any = None,
                           model: type[Scenario] = Scenario) -> ScenarioError:
    """One clear message from pydantic's first error (and a count of the others). `data`:
    what was validated, to show the list around a non-finite element (finite_error);
    `model`: the schema it was validated with (its fault kinds name the valid kinds)."""
    errors = exc.errors()
    # Union members (e.g. edges list | "complete") each report; prefer the most specific.
    first = errors[0]
    loc = [
        p
        for p in first["loc"]
        if not (isinstance(p, str) and p.startswith(("list[", "literal[", "tuple[")))
    ]
    more = f" (and {len(errors) - 1} more error(s))" if len(errors) > 1 else ""
    if first["type"] == "finite_number":
        return finite_error(source, model, loc, first.get("input"), data, more)
    template = _PYDANTIC_RULES.get(first["type"])
    ctx = first.get("ctx") or {}
    ctx = {k: (f"{v:g}" if isinstance(v, float) else v) for k, v in ctx.items()}
    rule = template.format(**ctx) if template else first["msg"]
    rule = rule.removeprefix("Value error, ")
    # A fault's kind tag (faults[i].random_loss.p) is not a field: drop it from the path.
    kinds = model.fault_kinds.names
    if len(loc) > 2 and loc[0] == "faults" and loc[2] in kinds:
        loc = loc[:2] + loc[3:]
    if first["type"] in ("union_tag_invalid", "union_tag_not_found"):
        loc = [*loc, "kind"]
        first = {**first, "input": ctx.get("tag")}
        rule = f"must be one of {list(kinds)}"
    path = format_loc(loc)
    if first["type"] == "missing":
        return ScenarioError(f"{source}: {path}: {rule}{more}")
    return ScenarioError(f"{source}: {path} = {format_value(first.get('input'))}: {rule}{more}")


# ------------------------------------------------------------------------------- overrides


def _unwrap(tp: Any, node: Any = None, part: str = "") -> Any:
    """Strip Optional/Annotated/Union-with-Literal down to the structural type. Of a union of
    models (a fault), the member `node` (the data there) names by its kind, else the first
    with the field `part`."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        if origin in (Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            structural = [a for a in args if typing.get_origin(a) is not Literal]
            tp = _member(structural, node, part) or (structural[0] if structural else args[0])
            continue
        return tp


def _member(options: Sequence[Any], node: Any, part: str) -> Any:
    models = [m for m in (_unwrap(a) for a in options)
              if isinstance(m, type) and issubclass(m, BaseModel)]
    kind = node.get("kind") if isinstance(node, dict) else None
    for m in models:
        info = m.model_fields.get("kind")
        if kind is not None and info is not None and info.default == kind:
            return m
    return next((m for m in models if part in m.model_fields), None)


def _check_path(parts: list[str], data: Any) -> list[str | int]:
    """Validate a dotted override path against the schema (and list lengths in data).
    Returns the parts with list indices as ints; raises KeyError(prefix, why) if unknown."""
    tp: Any = Scenario
    node = data
    out: list[str | int] = []
    for k, part in enumerate(parts):
        prefix = ".".join(parts[: k + 1])
        tp = _unwrap(tp, node, part)
        origin = typing.get_origin(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            extra = tp.model_config.get("extra") == "allow"
            if part not in tp.model_fields and not extra:
                raise KeyError(prefix, f"unknown field {part!r}")
            tp = tp.model_fields[part].annotation if part in tp.model_fields else Any
            out.append(part)
            node = node.get(part) if isinstance(node, dict) else None
        elif origin in (list, tuple):
            if not part.isdigit():
                raise KeyError(prefix, f"{part!r} is not a list index")
            idx = int(part)
            length = len(node) if isinstance(node, list) else 0
            if origin is list and idx >= length:
                raise KeyError(prefix, f"index {idx} out of range (the file has {length})")
            if origin is tuple and idx >= len(typing.get_args(tp)):
                raise KeyError(prefix, f"index {idx} out of range")
            tp = typing.get_args(tp)[0]
            out.append(idx)
            node = node[idx] if isinstance(node, list) and idx < len(node) else None
        elif tp is Any:
            out.append(part)
            node = node.get(part) if isinstance(node, dict) else None
        else:
            raise KeyError(prefix, "is a value, not a table or list")
    return out


# A scenario file is a page of TOML (a generated 64 x 8 = 512-robot one is 62 KiB, nesting
# 2 levels deep):
# past these it is no scenario but a mistake or an attack, refused before it is parsed
# (tomllib reads the whole text, and recurses once per nesting level: 1,000 levels were
# a RecursionError traceback, an endless file read until the kernel killed the process).
MAX_SCENARIO_BYTES = 1 << 20
MAX_NESTING = 32


def nesting_depth(text: str) -> int:
    """The deepest nesting of arrays and inline tables ([ and {) in TOML or JSON `text`,
    outside strings and comments (a table header's brackets count too: 1 or 2)."""
    depth = deepest = 0
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c in "\"'":
            q3 = text[i:i + 3]
            if q3 in ('"""', "'''"):
                end = text.find(q3, i + 3)
                i = n if end < 0 else end + 3
                continue
            j = i + 1
            while j < n and text[j] != c and text[j] != "\n":
                j += 2 if c == '"' and text[j] == "\\" else 1
            i = j + 1
            continue
        if c == "#":
            end = text.find("\n", i)
            i = n if end < 0 else end + 1
            continue
        if c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth = max(0, depth - 1)
        i += 1
    return deepest


def check_nesting(text: str, where: str) -> None:
    """ScenarioError when `text` nests deeper than MAX_NESTING."""
    d = nesting_depth(text)
    if d > MAX_NESTING:
        raise ScenarioError(f"{where}: nested {d} levels deep: must be at most {MAX_NESTING}")


def read_scenario_bytes(path: str | Path, source: str) -> bytes:
    """The file's bytes, at most MAX_SCENARIO_BYTES (read no further: a FIFO or /dev/zero
    must not fill memory); ScenarioError naming the file and the limit."""
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_SCENARIO_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{source}: larger than {MAX_SCENARIO_BYTES} bytes (1 MiB): not "
                            "a scenario file")
    return raw


def _parse_value(text: str) -> Any:
    """An override VALUE: a TOML value when it parses as one, else the plain string."""
    check_nesting(text, f"--set value {text[:40]!r}")
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: Iterable[str], source: str) -> dict[str, Any]:
    """A copy of TOML data with `PATH=VALUE` overrides applied (dotted path, list indices as
    numbers, e.g. `groups.0.epsilon=0.04`). The caller's data is not modified."""
    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"{source}: --set {item!r}: must be PATH=VALUE")
        path, _, raw = item.partition("=")
        path = path.strip()
        parts = path.split(".") if path else []
        if not parts or any(not p for p in parts):
            raise ScenarioError(f"{source}: --set {item!r}: empty path")
        try:
            keys = _check_path(parts, out)
        except KeyError as exc:
            prefix, why = exc.args
            raise ScenarioError(
                f"{source}: --set {item!r}: unknown path {prefix!r}: {why}"
            ) from None
        node: Any = out
        for key in keys[:-1]:
            if isinstance(key, int):
                node = node[key]
            else:
                if not isinstance(node.get(key), dict | list):
                    node[key] = {}
                node = node[key]
        last = keys[-1]
        value = _parse_value(raw.strip())
        if isinstance(last, int):
            if isinstance(node, dict):  # a tuple (e.g. centre) not present in the file
                raise ScenarioError(f"{source}: --set {item!r}: {path} is not in the file")
            if last < len(node):
                node[last] = value
            else:
                raise ScenarioError(f"{source}: --set {item!r}: index out of range")
        else:
            node[last] = value
    return out


# ------------------------------------------------------------------------------- loading


def load_scenario(
    path: str | Path, overrides: Iterable[str] = (), faults: Iterable[str] = (),
    kinds: FaultKinds = KINDS,
) -> Scenario:
    """Read a TOML scenario file, apply `--set PATH=VALUE` overrides, append `--fault SPEC`
    faults (fleet.faults.parse_spec), validate, derive. `kinds`: the fault kinds (the
    registry of fleet.faults.kinds unless given).
    Every problem is a ScenarioError naming the file, the field, the value and the rule."""
    source = str(path)
    raw = read_scenario_bytes(path, source)
    try:
        text = raw.decode("utf-8")
        check_nesting(text, source)
        data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{source}: not UTF-8 text: {exc.reason}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    data = apply_overrides(data, overrides, source)
    specs = list(faults)
    if specs:
        data["faults"] = [*data.get("faults", []), *(parse_spec(s, kinds) for s in specs)]
    return scenario_from_data(data, source, kinds)


def scenario_from_data(data: dict[str, Any], source: str = "<scenario>",
                       kinds: FaultKinds = KINDS) -> Scenario:
    """Validate TOML-shaped data and fill in every derived value (see the module docstring).
    `kinds`: the fault kinds `faults` may hold."""
    model = scenario_model(kinds)
    try:
        scn = model.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(source, exc, data, model) from None
    return resolve(scn, source)


def scenario_from_json(text: str | bytes, source: str = "<scenario json>") -> Scenario:
    """Inverse of `Scenario.model_dump_json()` for a resolved scenario (validates again; the
    derived values must then be consistent, and the result equals the original)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ScenarioError(f"{source}: not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: must be a JSON object")
    return scenario_from_data(data, source)


def scenario_from_resolved_json(text: str | bytes, source: str = "<resolved scenario>") -> Scenario:
    """Load a scenario the orchestrator already resolved (fleet processes do this at start).

    The schema is validated again (pydantic), but the derivations are not redone: they were
    checked when the orchestrator loaded the file, and redoing them in every one of 100+
    processes costs tens of MB of peak memory (the margin-ellipse search) and start-up time.
    A file without its derived values is refused."""
    try:
        scn = Scenario.model_validate_json(text)
    except ValidationError as exc:
        raise _from_validation_error(source, exc, _json_or_none(text)) from None
    for k, g in enumerate(scn.groups):
        missing = [
            name for name, v in (("edges", None if g.edges == "complete" else g.edges),
                                 ("distances", g.distances), ("leader", g.leader),
                                 ("ellipse.a", g.ellipse.a), ("ellipse.b", g.ellipse.b))
            if v is None
        ] + [f"robots.{r.id}.goal" for r in g.robots if r.goal is None]
        if missing:
            raise ScenarioError(
                f"{source}: groups[{k}] ({g.id}) lacks derived values {missing}: "
                "not a resolved scenario (write it with the orchestrator)"
            )
    return scn


def _json_or_none(text: str | bytes) -> Any:
    """The parsed JSON (Python's reader spells NaN and Infinity too), None if it is not."""
    try:
        return json.loads(text)
    except ValueError:
        return None


def validate_fault(scn: Scenario, payload: Mapping[str, Any], source: str = "injected fault"
                   ) -> AnyFault:
    """A fault injected at run time: payload {"spec": SPEC} or {"fault": {table}}, validated
    with exactly the rules of a `[[faults]]` entry of `scn` (and its fault kinds).
    ScenarioError when invalid."""
    kinds = type(scn).fault_kinds
    if isinstance(payload.get("spec"), str):
        data = parse_spec(payload["spec"], kinds)
    elif isinstance(payload.get("fault"), dict):
        data = dict(payload["fault"])
    else:
        raise ScenarioError(f"{source}: payload needs 'spec' (a string) or 'fault' (a table)")
    whole = scn.model_dump(mode="json")
    whole["faults"] = [*whole.get("faults", []), data]
    checked = scenario_from_data(whole, source, kinds)
    return checked.faults[-1]
