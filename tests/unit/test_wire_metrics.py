"""What the orchestrator and the recorder's report take off the wire (issue 22, case 1): a
process's metrics with a typed `extra`, the first valid account kept (never "last wins"),
and, under hypothesis, every field of every message they read replaced by arbitrary JSON:
the message is rejected with a reason or the report is built from it, never an exception.
"""

from __future__ import annotations

import contextlib
import json
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from analysis.report import Observations, Outcome, RunInfo, WallTimes, build_report
from analysis.safety import SafetyMonitor
from fleet.errors import FleetError
from fleet.net.node import screen
from fleet.scenario import load_scenario, validate_fault
from fleet.wire.checks import Bounds, TickClock, control_check, metrics_check, truth_check
from fleet.wire.keys import Keys
from fleet.wire.messages import Control, MetricsExtra, ProcessMetrics, Truth, encode
from orchestration.observer import Observer
from orchestration.supervisor import DeathLog, survival_report

SC = load_scenario("scenarios/paper_s2.toml")
B = Bounds.from_scenario(SC)
FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# the forgeries of issue 22, case 1 (each crashed the orchestrator at 65c3a39)
FORGED_EXTRAS: list[dict[str, Any]] = [
    {"trust": {"max_data_age_s": 5}},
    {"max_slack": "x"},
    {"rejected": {"k": {"r": "x"}}},
    {"trust": {"max_age_limit_s": "soon"}},
    {"faults": [{"index": "0"}]},
    {"goal": {"reached": True, "time_s": "now"}},
    {"leader_changes": [7]},
    {"max_slack_by_family": {"formation_upper": [1]}},
]


def _robot_metrics(name: str = "robot-a2", **extra: Any) -> dict[str, Any]:
    m = {"seq": 0, "stamp": 8.0, "tick": -1, "sender": name, "name": name, "role": "robot",
         "pid": 4242, "traffic": [{"direction": "received", "category": "state",
                                   "peer": "robot-a1", "messages": 160, "bytes": 16000}],
         "samples": {"qp_solve_us": [80.0, 90.0], "control_latency_ms": [1.0]},
         "counters": {"ticks": 160, "qp_solves": 160, "qp_relaxed": 0},
         "extra": {"max_slack": 0.0, "max_slack_by_family": {}, "leader": False,
                   "trust": {"max_data_age_s": {"state:a1": 0.1}, "holding_s": 0.0,
                             "hold_episodes": 0, "max_age_limit_s": 1.0},
                   "leader_changes": [{"group": "g1", "from": "a1", "to": "a2", "tick": 3,
                                       "sim_time_s": 0.15}],
                   "group": "g1", "dissemination": "direct", "rejected": {}, "faults": []}}
    m["extra"].update(extra)
    return m


def _plant_metrics() -> ProcessMetrics:
    return ProcessMetrics(seq=0, stamp=8.0, sender="plant", name="plant", role="plant", pid=2,
                          traffic=[], counters={"steps": 800},
                          extra={"sim_time_s": 8.0, "goal": {"reached": False, "time_s": None,
                                                             "final_max_error_m": 0.5}})


def _report(metrics: dict[str, ProcessMetrics]) -> None:
    """Everything the orchestrator computes from metrics: report.json and its survival."""
    survival = survival_report(SC, metrics, DeathLog().summary(), [], "never")
    seen = Observations(monitor=SafetyMonitor(SC), metrics=metrics, final=None,
                        last_truth=None, last_sample=None)
    build_report(SC, RunInfo("r", "lockstep", 1.0), seen, WallTimes(wall_time_s=1.0),
                 Outcome(survival=survival))


@pytest.mark.parametrize("extra", FORGED_EXTRAS, ids=lambda e: json.dumps(e)[:40])
def test_a_metrics_message_with_a_mistyped_extra_is_rejected_at_decode(
        extra: dict[str, Any]) -> None:
    payload = json.dumps({**_robot_metrics(), "extra": extra}).encode()
    msg, reason = screen(ProcessMetrics, payload, metrics_check(B, "robot-a2", "robot"))
    assert msg is None and reason == "schema"


def test_the_genuine_account_decodes_and_reports() -> None:
    msg, reason = screen(ProcessMetrics, json.dumps(_robot_metrics()).encode(),
                         metrics_check(B, "robot-a2", "robot"))
    assert reason == "" and msg is not None
    assert msg.extra["leader_changes"][0]["from"] == "a1"  # read back as it was sent
    _report({"robot-a2": msg, "plant": _plant_metrics()})


def _observer() -> Observer:
    return Observer(SC, Keys("t"), lambda *a: None)


def test_the_first_valid_account_is_kept_and_a_later_forgery_is_counted() -> None:
    obs = _observer()
    genuine = ProcessMetrics.model_validate(_robot_metrics())
    forged = ProcessMetrics.model_validate(_robot_metrics(max_slack=99.0))
    obs.state.stop_sent = True
    obs._on_metrics(genuine)
    obs._on_metrics(forged)
    assert obs.metrics()["robot-a2"].extra["max_slack"] == 0.0
    assert obs.state.duplicates == {"robot-a2": 1}


def test_an_account_sent_before_the_stop_gives_way_to_the_final_one() -> None:
    """A forgery sent during the run (or the account of an incarnation that failed) does
    not hide the final account sent in answer to Control(stop)."""
    obs = _observer()
    obs._on_metrics(ProcessMetrics.model_validate(_robot_metrics(max_slack=99.0)))
    assert obs.metrics()["robot-a2"].extra["max_slack"] == 99.0  # a failed run keeps it
    assert obs.metrics(final_only=True) == {}
    obs.state.stop_sent = True
    obs._on_metrics(ProcessMetrics.model_validate(_robot_metrics()))
    assert obs.metrics()["robot-a2"].extra["max_slack"] == 0.0


def test_an_account_naming_another_pid_than_the_launched_process_is_refused() -> None:
    obs = _observer()
    obs._pid_of = lambda name: 4242 if name == "robot-a2" else None
    obs.state.stop_sent = True
    forged = _robot_metrics(max_slack=99.0)
    forged["pid"] = 1
    obs._on_metrics(ProcessMetrics.model_validate(forged))
    assert obs.metrics() == {} and obs.state.wrong_pid == {"robot-a2": 1}
    obs._on_metrics(ProcessMetrics.model_validate(_robot_metrics()))
    assert obs.metrics()["robot-a2"].pid == 4242


# -- every field of every message the orchestrator reads, replaced by arbitrary JSON -----
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20)
    | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12)


def _paths(d: Any, pre: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path (keys and indices) to a value in nested JSON `d`."""
    out = [pre] if pre else []
    if isinstance(d, dict):
        for k, v in d.items():
            out += _paths(v, (*pre, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out += _paths(v, (*pre, i))
    return out


def _replace(d: Any, path: tuple[Any, ...], value: Any) -> Any:
    d = json.loads(json.dumps(d))
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return d


METRICS = _robot_metrics()
METRIC_PATHS = _paths(METRICS)


@FUZZ
@given(st.sampled_from(METRIC_PATHS), JSON)
def test_any_field_of_a_metrics_message_is_rejected_or_reported(path: tuple[Any, ...],
                                                                value: Any) -> None:
    payload = json.dumps(_replace(METRICS, path, value)).encode()
    msg, reason = screen(ProcessMetrics, payload, metrics_check(B, "robot-a2", "robot"))
    if msg is None:
        assert reason
        return
    _report({"robot-a2": msg, "plant": _plant_metrics()})


@FUZZ
@given(st.sampled_from(sorted(MetricsExtra.model_fields)), JSON)
def test_any_value_of_a_read_extra_key_of_the_plant_is_rejected_or_reported(
        key: str, value: Any) -> None:
    plant = json.loads(encode(_plant_metrics()))
    plant["extra"][key] = value
    msg, reason = screen(ProcessMetrics, json.dumps(plant).encode(),
                         metrics_check(B, "plant", "plant"))
    if msg is None:
        assert reason
        return
    _report({"plant": msg})


def _truth() -> dict[str, Any]:
    ids = SC.robot_ids()
    return json.loads(encode(Truth(
        seq=5, stamp=0.25, tick=5, sender="plant", robots=ids,
        poses=[(float(i), 0.0, 0.0) for i in range(len(ids))],
        commands=[(0.0, 0.0)] * len(ids), substeps=[[(float(i), 0.0, 0.0)
                                                     for i in range(len(ids))]],
        plant_dt=0.01, control_tick=True)))


TRUTH = _truth()


@FUZZ
@given(st.sampled_from(_paths(TRUTH)), JSON)
def test_any_field_of_a_truth_is_rejected_or_monitored(path: tuple[Any, ...],
                                                       value: Any) -> None:
    clock = TickClock(B.max_tick)
    clock.set(4)
    payload = json.dumps(_replace(TRUTH, path, value)).encode()
    msg, reason = screen(Truth, payload, truth_check(B, clock))
    if msg is None:
        assert reason
        return
    ts, poses = msg.samples()
    SafetyMonitor(SC).update_many(ts, poses)


CONTROL = json.loads(encode(Control(seq=0, stamp=0.0, sender="inject", command="fault",
                                    payload={"kind": "link_outage", "edge": "a1-a2",
                                             "at": 2.0, "for": 1.0})))


@FUZZ
@given(st.sampled_from(_paths(CONTROL)), JSON)
def test_any_field_of_an_injected_fault_is_rejected_or_validated(path: tuple[Any, ...],
                                                                 value: Any) -> None:
    payload = json.dumps(_replace(CONTROL, path, value)).encode()
    msg, reason = screen(Control, payload, control_check(("orchestrator", "inject")))
    if msg is None:
        assert reason
        return
    if msg.command == "fault":
        with contextlib.suppress(FleetError):  # a bad fault is an error, nothing else
            validate_fault(SC, msg.payload)
