"""Fault specifications and the filter every receiving process applies (docs/FAULTS.md).

One module per kind in fleet.faults.kinds holds the kind's model, its filter verdict, its
checks against a scenario, its kill/freeze signals and its report fields (the hooks of
fleet.faults.base.FaultSpec); fleet.faults.registry finds the kinds and derives the
`kind`-discriminated union and the SPEC syntax (fleet.faults.schema). The filter and the
delay line are fleet.faults.filter; the link sets fleet.faults.selectors. The checks run
with the scenario (fleet.scenario: check_faults, validate_fault); the report's measurements
in analysis.faults."""

from fleet.faults.base import (
    DELIVER,
    LOSE,
    ConfigModel,
    FaultSpec,
    Probe,
    ProcessSignal,
    Verdict,
    uniform_draw,
)
from fleet.faults.checks import FaultScene, GroupFacts
from fleet.faults.filter import DelayLine, FaultInjector, ScenarioLike, injector_for
from fleet.faults.kinds.random_loss import binomial_check
from fleet.faults.registry import KINDS, FaultKinds
from fleet.faults.schema import (
    CATEGORY_ALIASES,
    FAULT_KINDS,
    LINK_CATEGORIES,
    AnyFault,
    CameraDropout,
    Delay,
    Fault,
    Freeze,
    Kill,
    LinkOutage,
    RandomLoss,
    Selector,
    end_time,
    format_spec,
    outage_selector,
    parse_selector,
    parse_spec,
    selectors_of,
    split_pair,
)

__all__ = [
    "CATEGORY_ALIASES",
    "DELIVER",
    "FAULT_KINDS",
    "KINDS",
    "LINK_CATEGORIES",
    "LOSE",
    "AnyFault",
    "CameraDropout",
    "ConfigModel",
    "Delay",
    "DelayLine",
    "Fault",
    "FaultInjector",
    "FaultKinds",
    "FaultScene",
    "FaultSpec",
    "Freeze",
    "GroupFacts",
    "Kill",
    "LinkOutage",
    "Probe",
    "ProcessSignal",
    "RandomLoss",
    "ScenarioLike",
    "Selector",
    "Verdict",
    "binomial_check",
    "end_time",
    "format_spec",
    "injector_for",
    "outage_selector",
    "parse_selector",
    "parse_spec",
    "selectors_of",
    "split_pair",
    "uniform_draw",
]
