"""Transport over Zenoh: sessions (fleet.net.session), counting publishers and subscribers
with the fault filter hook (fleet.net.node), and the mailbox that control loops wait on
(fleet.net.mailbox)."""

from fleet.net.mailbox import Mailbox, Slot
from fleet.net.node import FaultFilter, Node, Publisher, wait_matching
from fleet.net.session import (
    Credentials,
    RouterAccess,
    ZenohEndpoints,
    free_loopback_port,
    identity_config,
    load_credentials,
    open_session,
    zenoh_config,
)

__all__ = [
    "Credentials",
    "FaultFilter",
    "Mailbox",
    "Node",
    "Publisher",
    "RouterAccess",
    "Slot",
    "ZenohEndpoints",
    "free_loopback_port",
    "identity_config",
    "load_credentials",
    "open_session",
    "wait_matching",
    "zenoh_config",
]
