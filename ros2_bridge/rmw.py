"""The bridge as a ROS 2 node on rmw_zenoh (`ros2.transport = "rmw_zenoh"`): the
liveliness tokens that make it a node with a publisher on every robot's command topic and
a subscription on every robot's pose topic (what `ros2 node list` / `ros2 topic list`
of an rmw_zenoh robot show, and what its graph cache needs to match them), and each
command publisher's GID for the attachments (layout: fleet.rmw_zenoh)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fleet.rmw_zenoh import PUBLISHER, SUBSCRIPTION, Node, decode_attachment, gid_of
from ros2_bridge.links import RobotLink

NODE_NAME = "formation_fleet_bridge"


def graph_tokens(zid: str, domain: int, links: Sequence[RobotLink]) -> list[str]:
    """The node's token, then per robot its command publisher's (MP) and pose
    subscription's (MS); sets every link's `source_gid` to its publisher's."""
    node = Node(domain, zid, 0, "/", NODE_NAME)
    out = [node.token()]
    eid = 1
    for ln in links:
        cmd_topic, pose_topic = ln.cfg.ros_topics()
        pub = node.endpoint_token(eid, PUBLISHER, cmd_topic, ln.cfg.cmd_type)
        sub = node.endpoint_token(eid + 1, SUBSCRIPTION, pose_topic, ln.cfg.pose_type)
        ln.source_gid = gid_of(pub)
        out += [pub, sub]
        eid += 2
    return out


def declare_graph(session: Any, domain: int, links: Sequence[RobotLink]) -> list[Any]:
    """Declare the tokens of `graph_tokens` on `session`; the token objects (kept alive
    as long as the node should be seen)."""
    zid = str(session.info.zid())
    return [session.liveliness().declare_token(t) for t in graph_tokens(zid, domain, links)]


def attachment_problem(sample: Any) -> str | None:
    """Why a sample from an rmw_zenoh publisher is not one (no attachment, or not the
    33-byte layout); None if it is."""
    att = sample.attachment
    if att is None:
        return "no attachment (an rmw_zenoh publisher sends one with every sample)"
    try:
        decode_attachment(att.to_bytes())
    except ValueError as exc:
        return str(exc)
    return None
