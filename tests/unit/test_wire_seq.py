"""Sequence and tick checks that one message cannot poison (issue 22, case 2): a peer's
message far ahead of the receiver's own clock is refused, and one accepted from the near
future (a stolen identity's seq 10^9) never locks the genuine sender out."""

from __future__ import annotations

import json

import pytest

from fleet.net.node import screen
from fleet.scenario import load_scenario
from fleet.wire.checks import PEER_FUTURE_S, Bounds, TickClock, command_check, state_check
from fleet.wire.messages import Command, State, encode

SC = load_scenario("scenarios/paper_s2.toml", ("duration_s=120",))
B = Bounds.from_scenario(SC)
DT = B.dt


def _state(tick: int, seq: int) -> bytes:
    return encode(State(seq=seq, stamp=tick * DT, tick=tick, sender="robot-a2", robot="a2",
                        point=(0.0, 0.0)))


def _clocked(now: int) -> TickClock:
    c = TickClock(B.max_tick)
    c.set(now)
    return c


def test_the_state_of_issue_22_is_refused_as_far_future() -> None:
    """seq 10^9, tick 2400 (the run's 120 s), on a2's state key at tick 60 of the run."""
    chk = state_check(B, _clocked(60), "a2")
    forged = json.dumps({"seq": 1000000000, "stamp": 120, "tick": 2400, "sender": "robot-a2",
                         "robot": "a2", "point": [0, 0]}).encode()
    assert B.max_tick >= 2400  # within the run: only the receiver's clock bounds it
    assert screen(State, forged, chk)[1] == "tick_future"
    for k in range(61, 80):  # the genuine sender goes on
        assert screen(State, _state(k, k), chk)[1] == ""


@pytest.mark.parametrize("ahead", [1, 2, 10, B.future_ticks])
def test_an_accepted_future_message_does_not_lock_the_genuine_sender_out(ahead: int) -> None:
    clock = _clocked(60)
    chk = state_check(B, clock, "a2")
    assert screen(State, _state(60 + ahead, 10**9), chk)[1] == ""  # within the window
    for k in range(60, 60 + ahead + 5):
        clock.set(k)
        assert screen(State, _state(k, k), chk)[1] == "", k


def test_before_the_receivers_clock_starts_a_future_message_poisons_nothing() -> None:
    clock = TickClock(B.max_tick)
    chk = state_check(B, clock, "a2")
    assert screen(State, _state(2000, 10**9), chk)[1] == ""  # any tick of the run
    clock.set(0)
    assert screen(State, _state(0, 0), chk)[1] == ""
    assert screen(State, _state(1, 1), chk)[1] == ""
    assert screen(State, _state(0, 0), chk)[1] == "seq"  # a replay of the present still is


def test_the_future_window_is_relative_to_the_receivers_clock_and_bounded() -> None:
    assert B.future_ticks == round(PEER_FUTURE_S / DT)
    chk = state_check(B, _clocked(100), "a2")
    assert screen(State, _state(100 + B.future_ticks, 1), chk)[1] == ""
    assert screen(State, _state(101 + B.future_ticks, 2), chk)[1] == "tick_future"


def test_a_freeze_fault_widens_the_window_by_its_duration() -> None:
    sc = load_scenario("scenarios/paper_s2.toml", ("duration_s=120",),
                       ("freeze:robot=a2,at=5,for=30",))
    b = Bounds.from_scenario(sc)
    assert b.future_ticks == round((30 + PEER_FUTURE_S) / DT)


def test_a_command_from_the_future_is_refused_and_the_next_genuine_one_accepted() -> None:
    clock = _clocked(60)
    chk = command_check(B, clock, "a2")

    def cmd(tick: int, seq: int) -> bytes:
        return encode(Command(seq=seq, stamp=tick * DT, tick=tick, sender="robot-a2",
                              robot="a2", v=0.0, omega=0.0))

    assert screen(Command, cmd(61, 10**9), chk)[1] == "tick_future"
    assert screen(Command, cmd(60, 60), chk)[1] == ""


def test_a_forgery_of_the_present_tick_costs_at_most_that_tick() -> None:
    clock = _clocked(60)
    chk = state_check(B, clock, "a2")
    assert screen(State, _state(60, 10**9), chk)[1] == ""
    assert screen(State, _state(60, 60), chk)[1] == "seq"  # indistinguishable from a replay
    clock.set(61)
    assert screen(State, _state(61, 61), chk)[1] == ""
