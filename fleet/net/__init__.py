"""Transport over Zenoh: sessions (fleet.net.session), counting publishers and subscribers
with the fault filter hook (fleet.net.node), and the mailbox that control loops wait on
(fleet.net.mailbox)."""

from fleet.net.mailbox import Mailbox, Slot
from fleet.net.node import FaultFilter, Node, Publisher, wait_matching
from fleet.net.session import ZenohEndpoints, free_loopback_port, open_session, zenoh_config

__all__ = [
    "FaultFilter",
    "Mailbox",
    "Node",
    "Publisher",
    "Slot",
    "ZenohEndpoints",
    "free_loopback_port",
    "open_session",
    "wait_matching",
    "zenoh_config",
]
