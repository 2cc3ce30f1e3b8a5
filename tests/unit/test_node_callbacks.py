"""Where a Node's callbacks run (fleet.net.node.Node, `direct_callbacks`): on Zenoh's own
receiving thread for fleet processes, without a Python thread per subscriber; a callback
may publish from there, and the node closes while samples keep arriving. Real Zenoh
sessions on loopback."""

from __future__ import annotations

import os
import threading
import time

import pytest
import zenoh

from fleet.net import Node
from fleet.net.session import ZenohEndpoints, open_session
from fleet.wire.keys import Keys


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _client(ep: str) -> zenoh.Session:
    return open_session(ZenohEndpoints(mode="client", connect=(ep,)))


def test_direct_by_role() -> None:
    keys = Keys("cb")
    session = zenoh.open(zenoh.Config())
    try:
        assert Node("robot-a", "robot", session, keys).direct_callbacks
        assert Node("plant", "plant", session, keys).direct_callbacks
        assert not Node("orchestrator", "orchestrator", session, keys).direct_callbacks
        assert not Node("recorder", "recorder", session, keys).direct_callbacks
        assert not Node("robot-a", "robot", session, keys,
                        direct_callbacks=False).direct_callbacks
    finally:
        session.close()


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="needs /proc")
@pytest.mark.parametrize("direct", [True, False])
def test_subscribers_and_threads(loopback_router: str, direct: bool) -> None:
    """60 subscribers and 60 liveliness watches: no thread each when direct (zenoh-python
    starts one Python thread per indirect callback, which this also shows)."""
    keys = Keys("cb")
    node = Node("robot-a", "robot", _client(loopback_router), keys, direct_callbacks=direct)
    got: list[str] = []
    try:
        before = _threads()
        for i in range(60):
            node.subscribe_raw(f"cb/k{i}", lambda s: got.append(str(s.key_expr)))
            node.watch_liveliness(f"cb/alive/p{i}", lambda s: None)
        grown = _threads() - before
        if direct:
            assert grown < 10
        else:
            assert grown >= 60
    finally:
        node.close()


def test_a_callback_publishes_and_the_node_closes_under_traffic(loopback_router: str) -> None:
    """An echo: A's callback (on Zenoh's rx thread) publishes each sample back; B sends
    500 and hears 500. Then B keeps sending while A closes: close returns."""
    keys = Keys("cb")
    a = Node("robot-a", "robot", _client(loopback_router), keys)
    b = Node("robot-b", "robot", _client(loopback_router), keys)
    echo = a.session.declare_publisher("cb/back")
    heard: list[bytes] = []
    all_heard = threading.Event()
    n = 500

    def on_back(sample: zenoh.Sample) -> None:
        heard.append(sample.payload.to_bytes())
        if len(heard) == n:
            all_heard.set()

    a.subscribe_raw("cb/out", lambda s: echo.put(s.payload.to_bytes()))
    b.subscribe_raw("cb/back", on_back)
    out = b.session.declare_publisher("cb/out")
    stop = threading.Event()
    try:
        deadline = time.monotonic() + 10.0
        while not out.matching_status.matching and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.01)
        for i in range(n):
            out.put(b"%d" % i)
        assert all_heard.wait(20.0), f"heard {len(heard)} of {n}"
        assert heard == [b"%d" % i for i in range(n)]  # one rx thread: in order

        def flood() -> None:
            while not stop.is_set():
                out.put(b"x")

        t = threading.Thread(target=flood, daemon=True)
        t.start()
        time.sleep(0.2)
        closer = threading.Thread(target=a.close, daemon=True)
        closer.start()
        closer.join(15.0)
        assert not closer.is_alive(), "Node.close hung while its callbacks ran"
    finally:
        stop.set()
        b.close()
        a.close()
