"""Transport over Zenoh: sessions, counting publishers and subscribers, the fault filter
hook, and the mailbox that control loops wait on."""

from fleet.net.node import (
    Mailbox,
    Node,
    Publisher,
    ZenohEndpoints,
    free_loopback_port,
    open_session,
    wait_matching,
)

__all__ = [
    "Mailbox",
    "Node",
    "Publisher",
    "ZenohEndpoints",
    "free_loopback_port",
    "open_session",
    "wait_matching",
]
