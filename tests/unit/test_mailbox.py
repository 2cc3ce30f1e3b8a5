"""The Mailbox's waits: complete, timed out, settled by a drop, and woken only when done."""

from __future__ import annotations

import threading
from typing import Any

from fleet.net import Mailbox, Slot
from fleet.net.mailbox import round_of
from fleet.wire.messages import Consensus, State


class CountingCondition(threading.Condition):
    """A Condition that counts how often a waiter woke up (returned from wait)."""

    def __init__(self) -> None:
        super().__init__()
        self.entered = threading.Event()
        self.returns = 0

    def wait(self, timeout: float | None = None) -> bool:
        self.entered.set()  # set with the lock held: puts after this reach a sleeping waiter
        woke = super().wait(timeout)
        self.returns += 1
        return woke


def _state(tick: int, robot: str = "r") -> State:
    return State(seq=0, stamp=0.0, tick=tick, sender="t", robot=robot, point=(0.0, 0.0))


def _waiting(mb: Mailbox, slots: list[str], tick: int, out: dict[str, Any]) -> threading.Thread:
    def run() -> None:
        out["missing"] = mb.wait_settled(slots, tick, timeout_s=10.0)

    th = threading.Thread(target=run)
    th.start()
    return th


def test_waiter_wakes_once_when_its_set_is_complete() -> None:
    cond = CountingCondition()
    mb = Mailbox(_cond=cond)
    out: dict[str, Any] = {}
    th = _waiting(mb, ["a", "b"], 1, out)
    assert cond.entered.wait(5.0)
    mb.put("c", _state(1))  # not awaited
    mb.put("a", _state(2))  # awaited slot, other tick
    mb.put("a", _state(1))  # half of the set
    assert cond.returns == 0
    mb.put("b", _state(1))
    th.join(5.0)
    assert not th.is_alive()
    assert out["missing"] == []
    assert cond.returns == 1  # the old mailbox woke on every one of the four puts


def test_settle_completes_and_timeout_reports_missing() -> None:
    mb = Mailbox()
    mb.put("a", _state(3))
    out: dict[str, Any] = {}
    th = _waiting(mb, ["a", "b"], 3, out)
    mb.settle("b", 3)  # dropped by a fault: settled without a message
    th.join(5.0)
    assert out["missing"] == []
    assert mb.wait_settled(["a", "z"], 3, timeout_s=0.05) == ["z"]


def test_a_waiter_leaving_does_not_unregister_another_with_an_equal_set() -> None:
    cond = CountingCondition()
    mb = Mailbox(_cond=cond)
    out: dict[str, Any] = {}
    th = _waiting(mb, ["a"], 5, out)  # registers first
    assert cond.entered.wait(5.0)
    # a second wait for the same entry times out and leaves; it must remove its own set,
    # not the (equal) one of the thread still waiting
    assert mb.wait_settled(["a"], 5, timeout_s=0.05) == ["a"]
    mb.put("a", _state(5))
    th.join(5.0)
    assert not th.is_alive()
    assert out["missing"] == []


def test_notify_wakes_a_waiter_for_its_abort_check() -> None:
    mb = Mailbox()
    stop = threading.Event()
    out: dict[str, Any] = {}

    def run() -> None:
        out["missing"] = mb.wait_settled(["a"], 1, timeout_s=10.0, abort=stop.is_set)

    th = threading.Thread(target=run)
    th.start()
    stop.set()
    mb.notify()
    th.join(5.0)
    assert not th.is_alive()
    assert out["missing"] == ["a"]


def test_typed_slots_keep_their_messages_apart_and_order_by_tick_and_round() -> None:
    mb = Mailbox()
    r2 = Slot(State, "state", "r2")
    r3 = Slot(State, "state", "r3")
    assert mb.latest(r2) is None
    mb.put(r2, _state(4, "r2"))
    mb.put(r2, _state(2, "r2"))  # late: not the latest, but kept for its tick
    mb.put(r3, _state(1, "r3"))
    latest = mb.latest(r2)
    assert latest is not None and latest.tick == 4 and latest.point == (0.0, 0.0)
    got = mb.get(r2, 2)
    assert got is not None and got.tick == 2
    assert mb.get(r2, 3) is None
    at_most = mb.latest_at_most(r2, 3)
    assert at_most is not None and at_most.tick == 2
    assert mb.latest_at_most(r3, 0) is None
    # a Slot is a tuple: equal slots built apart are the same slot
    assert mb.latest(Slot(State, "state", "r3")) is mb.latest(r3)
    assert mb.wait_settled([r2, r3], 1, timeout_s=0.01) == [r2]


def test_events_are_queued_in_order_and_popped_once() -> None:
    mb = Mailbox()
    mb.push_event("a")
    mb.push_event(("b", 1.0))
    assert mb.wait_event(1.0) == ["a", ("b", 1.0)]
    assert mb.wait_event(0.01) == []
    assert mb.wait_event(10.0, abort=lambda: True) == []


def test_forget_before_drops_old_ticks_but_keeps_the_latest() -> None:
    mb = Mailbox()
    slot = Slot(State, "state", "r1")
    for k in range(5):
        mb.put(slot, _state(k, "r1"))
    mb.forget_before(3)
    assert mb.get(slot, 2) is None
    assert mb.get(slot, 3) is not None
    latest = mb.latest(slot)
    assert latest is not None and latest.tick == 4
    # an entry forgotten is no longer settled: a wait for it times out
    assert mb.wait_settled([slot], 1, timeout_s=0.01) == [slot]


def test_round_of_reads_the_round_of_a_consensus_and_zero_otherwise() -> None:
    """round_of gives what getattr(msg, "round", 0) gave (the mailbox's order and the
    robots' (tick, round) entries), without pydantic's raising __getattr__."""
    cons = Consensus(seq=1, stamp=0.0, tick=3, sender="r1", robot="r1", round=2,
                     centroid=(0.0, 0.0))
    state = _state(3, "r1")
    assert round_of(cons) == getattr(cons, "round", 0) == 2
    assert round_of(state) == getattr(state, "round", 0) == 0
    mb = Mailbox()
    slot = Slot(Consensus, "cons", "r1")
    mb.put(slot, cons, round_of(cons))
    mb.put(slot, cons.model_copy(update={"round": 1}), 1)  # an earlier round: not latest
    latest = mb.latest(slot)
    assert latest is not None and latest.round == 2


def test_latest_at_most_after_forgetting_does_not_depend_on_a_faster_peer() -> None:
    # tick 4 arrived, 5-7 were lost, the entries before 5 were forgotten; whether the
    # peer's tick-8 message is already in must not change what a read of tick 7 gives
    slot = Slot(State, "state", "r")
    for faster in (False, True):
        mb = Mailbox()
        mb.put(slot, _state(4))
        mb.forget_before(5)
        if faster:
            mb.put(slot, _state(8))
        got = mb.latest_at_most(slot, 7)
        assert got is not None and got.tick == 4, faster
    assert mb.latest(slot) is not None and mb.latest(slot).tick == 8  # type: ignore[union-attr]
