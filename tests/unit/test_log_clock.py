"""recorder.log_clock: the recording's log time, simulated or wall, with known answers."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from recorder.log_clock import LogClock


def test_sim_log_time_is_the_stamp_and_unstamped_messages_take_the_newest_before() -> None:
    c = LogClock("sim")
    assert c.log_ns(1_700_000_000_000_000_000, None) == 0  # nothing stamped yet
    assert c.log_ns(1_700_000_000_100_000_000, 0.05) == 50_000_000
    assert c.log_ns(1_700_000_000_200_000_000, 0.10) == 100_000_000
    assert c.log_ns(1_700_000_000_300_000_000, None) == 100_000_000  # metrics, control
    assert c.log_ns(1_700_000_000_250_000_000, 0.075) == 75_000_000  # a late one keeps its own
    assert c.log_ns(1_700_000_000_400_000_000, math.nan) == 100_000_000
    assert c.log_ns(1_700_000_000_400_000_000, -1.0) == 100_000_000
    assert c.metadata() == {"log_time": "sim", "wall_start_ns": "1700000000000000000",
                            "wall_end_ns": "1700000000400000000"}


def test_wall_log_time_is_the_receive_time() -> None:
    c = LogClock("wall")
    assert c.log_ns(123, 5.0) == 123
    assert c.log_ns(99, None) == 99
    assert c.metadata() == {"log_time": "wall", "wall_start_ns": "99", "wall_end_ns": "123"}


def test_no_message_leaves_the_wall_range_empty() -> None:
    assert LogClock().metadata() == {"log_time": "sim", "wall_start_ns": "", "wall_end_ns": ""}


def test_an_unknown_kind_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"'tai'.*sim, wall"):
        LogClock("tai")  # type: ignore[arg-type]


@given(st.lists(st.tuples(st.integers(0, 2**62),
                          st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True))),
                min_size=1, max_size=50))
def test_sim_log_times_are_valid_mcap_times_and_unstamped_ones_never_go_back(
        msgs: list[tuple[int, float | None]]) -> None:
    c = LogClock("sim")
    newest = 0
    for wall, stamp in msgs:
        t = c.log_ns(wall, stamp)
        assert 0 <= t < 2**64
        if stamp is None or not math.isfinite(stamp) or not 0.0 <= stamp < 1e9:
            assert t == newest
        newest = max(newest, t)
    md = c.metadata()
    assert int(md["wall_start_ns"]) == min(w for w, _ in msgs)
    assert int(md["wall_end_ns"]) == max(w for w, _ in msgs)
