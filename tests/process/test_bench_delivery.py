"""bench/bench_delivery.py with tiny numbers on real Zenoh sessions (a publisher and a
subscriber process on loopback): in each variant (callbacks, FIFO and ring channels)
every published message arrives and every tick is read complete. No timing asserts."""

from __future__ import annotations

import pytest

from bench.bench_delivery import VARIANTS, one_pass, specs, table
from fleet.wire.messages import Ellipse, State

pytestmark = [pytest.mark.process, pytest.mark.timeout(180)]


def test_the_keys_are_neighbour_states_then_ellipses() -> None:
    ss = specs(5)
    assert [s.model for s in ss] == [State, State, State, Ellipse, Ellipse]
    assert len({s.key for s in ss}) == len({s.slot for s in ss}) == 5


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_message_arrives(variant: str) -> None:
    r = one_pass(variant, 2, ticks=20, warmup=2, hz=50.0, capacity=16)
    assert r["expected"] == (2 + 1) * 22
    assert r["arrived"] == r["expected"]
    assert r["complete"]
    assert r["threads"] >= 1 and r["uss_mib"] > 0
    assert f"| {variant} |" in table({2: {variant: [r]}})
