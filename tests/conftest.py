"""Fixtures shared by every tier of the tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from fleet.net.session import ZenohEndpoints, free_loopback_port, open_session


@pytest.fixture
def loopback_router() -> Iterator[str]:
    """A Zenoh router session listening on a free loopback tcp port, for the test's
    client sessions to connect to; its endpoint ("tcp/127.0.0.1:PORT"). Closed after."""
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    session = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    try:
        yield ep
    finally:
        session.close()
