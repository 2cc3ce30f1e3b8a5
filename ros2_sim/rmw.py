"""The simulated robots as rmw_zenoh ROS nodes (`ros2.transport = "rmw_zenoh"`): one node
`turtlebot3_node` per robot in the robot's namespace, with a subscription on its command
topic and a publisher on its pose topic (liveliness tokens), poses sent with the 33-byte
attachment, and every command's attachment checked the way an rmw_zenoh subscriber
reads it: the layout, a rising sequence number, and a source GID that is the GID of a
publisher token seen on the graph for that very topic and type (fleet.rmw_zenoh)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from fleet.rmw_zenoh import (
    ADMIN_SPACE,
    PUBLISHER,
    SUBSCRIPTION,
    AttachmentError,
    Node,
    dds_type,
    decode_attachment,
    encode_attachment,
    gid_of,
    mangle,
)
from fleet.scenario.ros2 import RobotRos2

NODE_NAME = "turtlebot3_node"


@dataclass
class RobotGraph:
    """One simulated robot's rmw_zenoh side: its tokens, its pose publisher's GID and
    sequence number, and what the attachments of its commands looked like."""

    tokens: list[str]
    pose_gid: bytes
    cmd_topic: str
    cmd_type: str
    seq: int = 1
    last_cmd_seq: int = 0
    attachments_ok: int = 0
    bad_attachments: int = 0
    seq_not_rising: int = 0
    gid_unmatched: int = 0
    problems: list[str] = field(default_factory=list)


class SimGraph:
    """The graph as the simulated robots see it: their own tokens and everyone's."""

    def __init__(self, zid: str, domain: int, robots: list[tuple[str, RobotRos2]]) -> None:
        self.domain = domain
        self.lock = threading.Lock()
        self.seen: dict[str, bytes] = {}  # liveliness keys alive on the graph -> GID
        self.ever: set[str] = set()  # every key seen (the account at exit)
        self.robots: dict[str, RobotGraph] = {}
        for k, (rid, rr) in enumerate(robots):
            ns = "/" + rr.namespace if rr.namespace else "/"
            node = Node(domain, zid, 3 * k + 1, ns, NODE_NAME)
            cmd_topic, pose_topic = rr.ros_topics()
            sub = node.endpoint_token(3 * k + 2, SUBSCRIPTION, cmd_topic, rr.cmd_type)
            pub = node.endpoint_token(3 * k + 3, PUBLISHER, pose_topic, rr.pose_type)
            self.robots[rid] = RobotGraph([node.token(), sub, pub], gid_of(pub), cmd_topic,
                                          rr.cmd_type)

    def declare(self, session: Any) -> list[Any]:
        """Declare every robot's tokens and watch the domain's; the Zenoh objects."""
        out = [session.liveliness().declare_token(t)
               for g in self.robots.values() for t in g.tokens]
        out.append(session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{self.domain}/**", self._on_token, history=True))
        return out

    def _on_token(self, sample: Any) -> None:
        key = str(sample.key_expr)
        with self.lock:
            if str(sample.kind).endswith("PUT"):
                self.seen[key] = gid_of(key)
                self.ever.add(key)
            else:
                self.seen.pop(key, None)

    def publishers_of(self, topic: str, ros_type: str) -> set[bytes]:
        """GIDs of the publisher tokens alive on `topic` with type `ros_type`."""
        tail = f"/{mangle(topic)}/{dds_type(ros_type)}/"
        with self.lock:
            return {gid for k, gid in self.seen.items()
                    if f"/{PUBLISHER}/" in k and tail in k}

    def attachment(self, rid: str) -> bytes:
        """The attachment of robot `rid`'s next pose."""
        g = self.robots[rid]
        with self.lock:
            seq, g.seq = g.seq, g.seq + 1
        return encode_attachment(seq, time.time_ns(), g.pose_gid)

    def check_command(self, rid: str, sample: Any) -> None:
        """Count what the attachment of a command to robot `rid` is worth."""
        g = self.robots[rid]
        att = sample.attachment
        try:
            if att is None:
                raise AttachmentError("no attachment")
            seq, _stamp, gid = decode_attachment(att.to_bytes())
        except AttachmentError as exc:
            with self.lock:
                g.bad_attachments += 1
                g.problems = [*g.problems, str(exc)][-3:]
            return
        known = self.publishers_of(g.cmd_topic, g.cmd_type)
        with self.lock:
            g.attachments_ok += 1
            g.seq_not_rising += int(seq <= g.last_cmd_seq)
            g.last_cmd_seq = seq
            g.gid_unmatched += int(gid not in known)

    def summary(self, rid: str) -> dict[str, Any]:
        g = self.robots[rid]
        with self.lock:
            return {"tokens": g.tokens, "attachments_ok": g.attachments_ok,
                    "bad_attachments": g.bad_attachments, "seq_not_rising": g.seq_not_rising,
                    "gid_unmatched": g.gid_unmatched, "last_cmd_seq": g.last_cmd_seq,
                    "attachment_problems": g.problems,
                    "graph": sorted(k for k in self.ever if k not in g.tokens)}
