"""What every fault kind is: `FaultSpec`, the base of the kinds' pydantic models, with the
hooks each kind fills in (docs/FAULTS.md, "Adding a kind"), and the small values they trade
in: the message a filter verdict is about (`Probe`), the verdict itself (`Verdict`) and a
signal to a robot process (`ProcessSignal`).

Every consumer asks the fault itself: the filter (`selectors`, `verdict`, `filter_seed`),
the checks against a scenario (`check`), the runner's kill/freeze schedule (`signals`) and
the report (`end_s`, `report`). The kinds live one per module in fleet.faults.kinds; the
registry (fleet.faults.registry) builds the `kind`-discriminated union and the spec syntax
from them.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict

if TYPE_CHECKING:
    from fleet.faults.checks import FaultScene
    from fleet.faults.selectors import Selector

SFloat = Annotated[float, Strict()]
SInt = Annotated[int, Strict()]
Id = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]
Pair = tuple[Id, Id]


class ConfigModel(BaseModel):
    """The base of every model of a run's configuration (the faults here, every part of a
    scenario in fleet.scenario.schema): the one place of two rules. An unknown key is an
    error (no silent default for a typo), and every float field, wherever it sits (a scalar,
    an element of a pose, a list or an optional), must be a finite number: TOML and JSON spell
    inf and nan, and no quantity of a run (a time, a rate, a gain, a position) has a meaning
    for them (pydantic error type `finite_number`)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def uniform_draw(seed: int, index: int, category: str, sender: str, receiver: str,
                 seq: int, tick: int, rnd: int) -> float:
    """A uniform number in [0, 1) that depends only on its arguments (BLAKE2b), so a drop
    decision never depends on arrival order or on any other link."""
    key = f"{seed}|{index}|{category}|{sender}|{receiver}|{seq}|{tick}|{rnd}".encode()
    digest = hashlib.blake2b(key, digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


@dataclass(frozen=True, slots=True)
class Probe:
    """One message on one of a fault's links, as the filter hands it to `verdict`: its
    category, sender (peer label), receiver (process name), seq, tick and consensus round;
    `index` (the fault's position in the run's faults) and `seed` (its filter_seed) make
    `uniform()` a draw of its own for each fault."""

    category: str
    sender: str
    receiver: str
    seq: int
    tick: int
    rnd: int
    index: int
    seed: int

    def uniform(self) -> float:
        """The message's uniform number in [0, 1) for this fault (uniform_draw)."""
        return uniform_draw(self.seed, self.index, self.category, self.sender, self.receiver,
                            self.seq, self.tick, self.rnd)


@dataclass(frozen=True, slots=True)
class Verdict:
    """What a fault does with one message on its links inside its window: lose it, or
    deliver it `delay_s` [s of simulated time] late (0: on time). The filter counts a message
    as dropped when lost, as delayed when delay_s > 0; overlapping faults' delays add and a
    loss wins."""

    lost: bool = False
    delay_s: float = 0.0


DELIVER = Verdict()
LOSE = Verdict(lost=True)


@dataclass(frozen=True)
class ProcessSignal:
    """Signal robot `robot`'s process with `action` when simulated time reaches at_s [s]
    (executed by the runner, orchestration.supervisor)."""

    at_s: float
    action: Literal["kill", "stop", "cont"]
    robot: str


class FaultSpec(ConfigModel):
    """The base of every fault kind's model: the start `at_s` [s of simulated time] and the
    `kind` tag (each kind narrows it to its own literal name). The hooks' defaults describe a
    fault that acts nowhere; a kind overrides the ones it needs.

    spec_aliases: extra short keys of the `--fault` syntax for this kind (key -> field)."""

    model_config = ConfigDict(frozen=True)  # merged with ConfigModel's rules

    at_s: SFloat = Field(default=0.0, ge=0)
    kind: str

    spec_aliases: ClassVar[Mapping[str, str]] = {}

    # ----------------------------------------------------------------- the transport filter

    def selectors(self) -> list[Selector]:
        """The link sets the filter applies this fault to ([]: inert in the filter)."""
        return []

    def verdict(self, probe: Probe) -> Verdict:
        """What the fault does with a message on its links inside its window."""
        return DELIVER

    def filter_seed(self, scenario_seed: int) -> int:
        """The seed of this fault's draws (Probe.seed): the scenario's unless it has its own."""
        return scenario_seed

    # ---------------------------------------------------------------------------- windows

    def end_s(self) -> float:
        """End of the fault's window [s] (inf: it lasts to the end of the run)."""
        return math.inf

    # ------------------------------------------------------------------- scenario, runner

    def check(self, scene: FaultScene, path: str) -> None:
        """The cross-field rules against the scenario (the robots, edges, groups and links it
        names exist); raise scene.fail(field path, rule, value). `path`: 'faults[i]'."""

    def signals(self) -> list[ProcessSignal]:
        """The signals the runner sends to robot processes for this fault."""
        return []

    # ---------------------------------------------------------------------------- report

    def report(self, considered: int, dropped: int, delayed: int) -> dict[str, Any]:
        """Extra fields of the fault's report.json `faults.per_fault` entry, from its counts
        summed over processes (messages considered, dropped, delayed)."""
        return {}
