"""The registry of fault kinds: `FaultKinds`, an immutable set of FaultSpec subclasses, and
`KINDS`, the kinds of fleet.faults.kinds (one module each, found by their module names).

From its kinds a registry derives what is about all of them at once: their names, the
pydantic union discriminated on `kind` (the `faults` list of a scenario), and the command-line
SPEC syntax (which keys take a number, an integer, a pair or a list, and the short aliases).
Everything else about a fault is asked of the fault itself (fleet.faults.base.FaultSpec).
`with_kind` gives a registry with one more kind (fleet.scenario.scenario_model makes a
scenario schema of it), for a kind that lives outside this package, e.g. in a test.
"""

from __future__ import annotations

import importlib
import pkgutil
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, Union

from pydantic import Discriminator, Tag

from fleet.errors import ConfigError
from fleet.faults import kinds as _kinds_package
from fleet.faults.base import FaultSpec

# Short keys of the SPEC syntax every kind shares (a kind adds its own: spec_aliases).
COMMON_ALIASES: Mapping[str, str] = types.MappingProxyType(
    {"at": "at_s", "for": "duration_s", "duration": "duration_s"})

SpecValue = Literal["float", "int", "pair", "list", "text"]


def _kind_of(value: Any) -> str | None:
    kind = value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)
    return kind if isinstance(kind, str) else None


def kind_name(model: type[FaultSpec]) -> str:
    """The `kind` tag of a kind's model (the default of its Literal `kind` field)."""
    info = model.model_fields.get("kind")
    if info is None or typing.get_origin(info.annotation) is not Literal \
            or not isinstance(info.default, str):
        raise ConfigError(f"fault kind {model.__name__}: needs kind: Literal['name'] = 'name'")
    return info.default


def _value_type(annotation: Any) -> SpecValue:
    """How a SPEC value of a field of this type is read: a number, an integer, a pair
    (A-B), a list (joined with '+') or the text as it is."""
    tp = annotation
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (Union, types.UnionType):
            present = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(present) != 1:
                return "text"
            tp = present[0]
        else:
            break
    if typing.get_origin(tp) is tuple:
        return "pair"
    if typing.get_origin(tp) is list:
        return "list"
    if tp is float:
        return "float"
    if tp is int:
        return "int"
    return "text"


@dataclass(frozen=True)
class FaultKinds:
    """An immutable registry of fault kinds (FaultSpec subclasses with distinct `kind`s)."""

    models: tuple[type[FaultSpec], ...]
    names: tuple[str, ...] = field(init=False)
    aliases: Mapping[str, str] = field(init=False)
    value_types: Mapping[str, SpecValue] = field(init=False)

    def __post_init__(self) -> None:
        names = tuple(kind_name(m) for m in self.models)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"fault kinds {dup} are registered twice")
        aliases = dict(COMMON_ALIASES)
        value_types: dict[str, SpecValue] = {}
        for m in self.models:
            for key, target in m.spec_aliases.items():
                if aliases.setdefault(key, target) != target:
                    raise ConfigError(f"fault kind {kind_name(m)}: SPEC alias {key!r} -> "
                                      f"{target!r} clashes with {key!r} -> {aliases[key]!r}")
            for key, info in m.model_fields.items():
                vt = _value_type(info.annotation)
                if key != "kind" and value_types.setdefault(key, vt) != vt:
                    raise ConfigError(f"fault kind {kind_name(m)}: field {key!r} is read as "
                                      f"{vt} here and as {value_types[key]} by another kind")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "aliases", types.MappingProxyType(aliases))
        object.__setattr__(self, "value_types", types.MappingProxyType(value_types))

    def model(self, name: str) -> type[FaultSpec] | None:
        """The model of kind `name` (None if it is not registered)."""
        return next((m for m, n in zip(self.models, self.names, strict=True) if n == name),
                    None)

    def with_kind(self, model: type[FaultSpec]) -> FaultKinds:
        """This registry and one more kind (ConfigError if its name is taken)."""
        return FaultKinds((*self.models, model))

    def union(self) -> Any:
        """The pydantic type of one fault: the kinds' models discriminated on `kind`."""
        members = tuple(Annotated[m, Tag(n)] for m, n in zip(self.models, self.names,
                                                             strict=True))
        return Annotated[Union.__getitem__(members), Discriminator(_kind_of)]


def discover(package: types.ModuleType = _kinds_package) -> FaultKinds:
    """The kinds of a package (fleet.faults.kinds unless given): every module in it that
    defines `KIND`, a FaultSpec subclass, in the order of the module names."""
    found = []
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        kind = getattr(module, "KIND", None)
        if isinstance(kind, type) and issubclass(kind, FaultSpec):
            found.append(kind)
    return FaultKinds(tuple(found))


KINDS = discover()
