"""The ROS 2 robots' side of a secured run (`plant = "ros2"`): ready configs for the
zenoh-bridge-ros2dds on the robots, and what the console says when their poses never come.

`ros2_side_files` is written by `security.write_access` (so with `run --listen` and with
`access`), next to the identities, in `DIR/zenoh/`:

    ros2dds_bridge.json5         one zenoh-bridge-ros2dds for the whole fleet (no
                                 namespace): mode client, connect endpoint, the `ros2dds`
                                 identity, and an allow list of exactly the fleet's topics
                                 (the pose topics as ROS publishers, the command topics as
                                 ROS subscribers; nothing else is routed)
    ros2dds_bridge-<ns>.json5    the same for a bridge started on one robot under its
                                 namespace <ns> (its own topics only)
    ros2dds.json5, ros2_sim.json5  the identities (fleet.net.acl grants them: publish the
                                 pose keys, subscribe the command keys)

Mode 0600 (they hold the password). Key names as zenoh-bridge-ros2dds makes them:
fleet.scenario.ros2.ros2_key.
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

from analysis.report_model import FailedProcess
from fleet.errors import EXIT_ROBOT_INPUT_MISSING
from fleet.net import Credentials
from fleet.scenario import Scenario
from fleet.scenario.ros2 import MARKERS_TOPIC, TF_TOPIC, robot_ros2

if TYPE_CHECKING:
    from orchestration.children import Child
    from orchestration.security import RunAccess

BRIDGE_CONFIG = "ros2dds_bridge.json5"
# hosts of a listen endpoint that mean "every interface": a client cannot connect to them
_ANY_HOST = ("0.0.0.0", "[::]", "::")


def connect_endpoints(listen: Sequence[str], host: str | None = None) -> list[str]:
    """Where a client on another machine connects for router endpoints `listen`: the same
    endpoint, with a wildcard host (0.0.0.0, [::]) replaced by `host` (default: this
    machine's name)."""
    name = host or socket.gethostname()
    out = []
    for ep in listen:
        proto, _, addr = ep.partition("/")
        h, sep, port = addr.rpartition(":")
        out.append(f"{proto}/{name}{sep}{port}" if h in _ANY_HOST else ep)
    return out


def _exact(name: str) -> str:
    """A zenoh-bridge-ros2dds allow entry (a regular expression that must match the whole
    interface name) matching ROS 2 name `name` only."""
    return re.escape(name)


def bridge_config(cred: Credentials, connect: Sequence[str], publishers: Sequence[str],
                  subscribers: Sequence[str], namespace: str = "") -> dict[str, Any]:
    """A zenoh-bridge-ros2dds config (`-c FILE`): a client of the fleet's router with the
    usrpwd identity `cred`, routing only ROS publishers `publishers` (the robots' poses,
    to Zenoh) and ROS subscribers `subscribers` (their cmd_vel, from Zenoh); `namespace`:
    the bridge's ROS namespace ("" none), which it puts in front of every key."""
    ros2dds: dict[str, Any] = {
        "allow": {"publishers": [_exact(p) for p in publishers],
                  "subscribers": [_exact(s) for s in subscribers],
                  "service_servers": [], "service_clients": [],
                  "action_servers": [], "action_clients": []}}
    if namespace:
        ros2dds["namespace"] = f"/{namespace}"
    return {"mode": "client", "connect": {"endpoints": list(connect)},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": cred.user,
                                              "password": cred.password}}},
            "plugins": {"ros2dds": ros2dds}}


def fleet_topics(sc: Scenario, namespace: str = "") -> tuple[list[str], list[str]]:
    """(pose topics, command topics) as a bridge under `namespace` sees them on its own
    DDS side: every robot key under the namespace, without it, with a leading slash."""
    poses: list[str] = []
    cmds: list[str] = []
    prefix = f"{namespace}/" if namespace else ""
    for g in sc.groups:
        for r in g.robots:
            rr = robot_ros2(sc, r.id)
            cmd_key, pose_key = rr.cmd_key, rr.pose_key
            for key, into in ((pose_key, poses), (cmd_key, cmds)):
                if key.startswith(prefix):
                    into.append("/" + key[len(prefix):])
    return poses, cmds


def namespaces(sc: Scenario) -> list[str]:
    """The robots' command namespaces (one bridge per robot under its namespace)."""
    out = []
    for g in sc.groups:
        for r in g.robots:
            ns = robot_ros2(sc, r.id).namespace
            if ns and ns not in out:
                out.append(ns)
    return out


def config_name(namespace: str) -> str:
    """The file of the bridge under `namespace` ("" the whole fleet's)."""
    if not namespace:
        return BRIDGE_CONFIG
    return BRIDGE_CONFIG.replace(".json5", f"-{namespace.replace('/', '_')}.json5")


def ros2_side_files(sc: Scenario, cred: Credentials,
                    listen: Sequence[str]) -> dict[str, str]:
    """The bridge configs of `sc` for identity `cred` and router endpoints `listen`
    (none: the connect list is left empty, with a comment saying to fill it in), file
    name -> text (security.write_access writes them, mode 0600)."""
    connect = connect_endpoints(listen)
    note = ("// zenoh-bridge-ros2dds -c THIS_FILE (written by formation-fleet; it holds a "
            "password)\n")
    if not connect:
        note += "// connect.endpoints is empty: put the fleet router's endpoint in it\n"
    files = {}
    for ns in ["", *namespaces(sc)]:
        poses, cmds = fleet_topics(sc, ns)
        if not ns:  # the fleet's own view for ROS tools (ros2_bridge.viz), once
            cmds += [TF_TOPIC, MARKERS_TOPIC]
        if poses or cmds:
            conf = bridge_config(cred, connect, poses, cmds, ns)
            files[config_name(ns)] = note + json.dumps(conf, indent=1) + "\n"
    return files


def robot_input_missing(failed: Sequence[FailedProcess],
                        children: Iterable[Child]) -> str | None:
    """The whole account ros2_bridge gave when it exited "robot input missing" (exit 10)
    in start-up (which robots, the keys and types expected, what was heard of the robots'
    side): the last line of its log, untruncated; None when that is not what happened."""
    if not failed or any(f.exit_code != EXIT_ROBOT_INPUT_MISSING for f in failed):
        return None
    names = {f.name for f in failed}
    for ch in children:
        if ch.name not in names:
            continue
        try:
            lines = ch.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return None
        said = [ln for ln in lines if "robot input missing" in ln]
        if said:
            return said[-1].removeprefix("ros2_bridge: ")
    return None


def ros2_side_hint(sc: Scenario, access: RunAccess | None) -> str:
    """What the console adds for a secured run of ROS 2 robots: where the robots' side
    finds its bridge config and identities ("" otherwise)."""
    if access is None or sc.plant != "ros2":
        return ""
    d = access.dir
    return (f"; ROS 2 robots: zenoh-bridge-ros2dds -c {d / BRIDGE_CONFIG} (one per robot: "
            f"{d / 'ros2dds_bridge-<namespace>.json5'}), simulated robots: python -m ros2_sim "
            f"SCENARIO --connect ENDPOINT --identity {d / 'ros2_sim.json5'}")
