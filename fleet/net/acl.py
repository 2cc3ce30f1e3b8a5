"""The formation graph as an access policy: what each process of a run may do on the
network, and the Zenoh `access_control` section that enforces it in the router.

`grants(scenario, keys)` lists, for every identity of a run (robot-<id>, plant, camera,
or ros2_bridge in their place, recorder, orchestrator, inject, observer, router), the keys
it may publish, the key expressions it may subscribe to, the liveliness tokens it may
declare and the tokens it may watch, from the same scenario facts the processes use to
declare their publishers and subscribers (graph neighbours, leader scheme or all_pairs
baseline, dissemination path).
`access_control(grants)` turns them into Zenoh 1.x rules, subjects (by usrpwd username)
and policies under `default_permission: "deny"`: a message that no rule allows is dropped
by the router, silently (docs/SECURITY.md).

Rules of one identity, as Zenoh applies them on the router's face towards that process:
ingress `put` on its own keys; egress `declare_subscriber` on its keys and on the wildcard
subscriptions that cover them (a client publisher sends nothing until the router tells it
of a matching subscriber); ingress `declare_subscriber` and egress `put` on what it may
read; ingress `liveliness_token` on its own token; ingress `declare_liveliness_subscriber`
/ `liveliness_query` and egress `liveliness_token` / `reply` on the tokens it watches.

A new key in `fleet.wire.keys` that a process publishes or subscribes to needs its place
here: the e2e runs (same report with and without the policy) fail otherwise.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from fleet.scenario import Scenario
from fleet.wire.keys import ORCHESTRATOR, Keys

# Identities that are not fleet processes: `orchestrator.py inject` (puts Control(fault)),
# an independent reader of the whole run (the traffic check, a user's viewer), and the
# identity a router uses towards another router of the same run (several hosts).
INJECT = "inject"
OBSERVER = "observer"
ROUTER = "router"
# the process that replaces plant and camera for ROS 2 robots (fleet.wire.keys.ROS2_BRIDGE)
ROS2_BRIDGE = "ros2_bridge"
# every robot's liveliness token (robot_process names them; agents/peers.py watches these)
ROBOT_TOKENS = "robot-$*"
# the ROS 2 robots' side of plant = "ros2", outside the fleet: zenoh-bridge-ros2dds on the
# robots (or the motion-capture PC), and ros2_sim, the simulated robots
ROS2DDS = "ros2dds"
ROS2_SIM = "ros2_sim"


@dataclass(frozen=True)
class Grants:
    """What one identity may do. put: keys it publishes; sub: key expressions it
    subscribes to; token: liveliness tokens it declares; watch: liveliness key expressions
    it subscribes to or queries. All are Zenoh key expressions of the run."""

    put: tuple[str, ...] = ()
    sub: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()


def robot_process(robot: str) -> str:
    """The process (and identity) name of robot `robot`."""
    return f"robot-{robot}"


def _robot_grants(sc: Scenario, keys: Keys, rid: str) -> Grants:
    """A robot: its own keys and group's ellipse/dissemination; reads its pose, its graph
    neighbours' state/consensus, its group's dissemination and the other groups' ellipses.
    Wildcard grants for what it reads of every other group (issue 24: one rule per robot
    and kind, not one key per other group or robot): the policy grows as O(N), not O(N^2).

    Every member of a group may write the group's ellipse and dissemination keys and read
    the other groups' ellipses: any member can be elected leader when the leader dies
    (docs/FAILURES.md), and receivers accept an ellipse only from a member of its group
    (fleet.wire.checks.ellipse_check)."""
    g = sc.group_of(rid)
    ctl = sc.controller
    others = [o for o in sc.groups if o.id != g.id]
    all_pairs = ctl.inter_group == "all_pairs"
    name = robot_process(rid)
    put = [keys.state(g.id, rid), keys.consensus(g.id, rid), keys.command(g.id, rid),
           keys.telemetry(g.id, rid), keys.metrics(name)]
    sub = [keys.pose(g.id, rid), keys.control(), keys.ack()]
    for nid, _ in g.neighbours(rid):
        sub += [keys.state(g.id, nid), keys.consensus(g.id, nid)]
    if all_pairs:
        put.append(keys.all_pairs(g.id, rid))
        if others:  # every robot's point (its own group's too: no use, no harm)
            sub.append(keys.all_pairs("*", "*"))
    elif others:
        put.append(keys.ellipse(g.id))
        # one grant per group, not one per pair (issue 24): every leader's ellipse
        sub.append(keys.ellipse("*"))
        if getattr(ctl, "ellipse_sharing", "all") == "area":
            put.append(keys.ellipse_cells_of(g.id))
            sub.append(keys.ellipse_cells())
        if g.dissemination_path(ctl) == "direct":
            put.append(keys.dissemination(g.id))
            sub.append(keys.dissemination(g.id))
    # every robot's liveliness (agents/peers.py watches them with one wildcard subscriber)
    return Grants(put=tuple(put), sub=tuple(sub), token=(keys.alive(name),),
                  watch=(keys.alive(ROBOT_TOKENS), keys.orchestrator_alive()))


def grants(sc: Scenario, keys: Keys) -> dict[str, Grants]:
    """Every identity of a run of `sc` under `keys`, name -> Grants (robots in scenario
    order, then plant, camera, recorder, orchestrator, inject, observer, router)."""
    everything = keys.everything()
    control = (keys.control(), keys.ack())
    own_alive = keys.orchestrator_alive()
    out = {robot_process(r): _robot_grants(sc, keys, r) for r in sc.robot_ids()}
    robots = [(g.id, r.id) for g in sc.groups for r in g.robots]

    def service(name: str, put: Iterable[str], sub: Iterable[str],
                watch: tuple[str, ...] = (own_alive,)) -> Grants:
        return Grants(put=(*put, keys.metrics(name)), sub=(*sub, *control),
                      token=(keys.alive(name),), watch=watch)

    out["plant"] = service("plant", [keys.truth()],
                           [keys.command(g, r) for g, r in robots],
                           watch=(keys.alive_all(),))
    out["camera"] = service("camera", [keys.pose(g, r) for g, r in robots], [keys.truth()])
    out["recorder"] = service("recorder", [], [everything])
    if getattr(sc, "plant", "sim") == "ros2":
        out[ROS2_BRIDGE] = _bridge_grants(sc, keys, out.pop("plant"), out.pop("camera"))
        out[ROS2DDS] = out[ROS2_SIM] = _ros_side_grants(sc)
    # the orchestrator's own client sessions (the kill/freeze fault clock; the whole
    # orchestrator with --connect): inside the embedded router its session needs no rule
    out[ORCHESTRATOR] = Grants(put=control, sub=(keys.truth(), f"{keys.root}/metrics/*",
                                                 keys.control()),
                               token=(own_alive,), watch=(keys.alive_all(),))
    out[INJECT] = Grants(put=(keys.control(),), sub=(keys.truth(),), watch=(own_alive,))
    out[OBSERVER] = Grants(sub=(everything,), watch=(keys.alive_all(),))
    # another router of the run forwards its own clients' traffic (it applies this same
    # policy to them): everything of the run, in both directions
    out[ROUTER] = Grants(put=(everything,), sub=(everything,),
                         token=(keys.alive_all(),), watch=(keys.alive_all(),))
    return out


def _bridge_grants(sc: Scenario, keys: Keys, plant: Grants, camera: Grants) -> Grants:
    """The ROS 2 bridge (scenario plant = "ros2") replaces the plant and the camera: their
    rights under its own name, and its robots' ROS 2 keys (commands out, poses in) that
    zenoh-bridge-ros2dds maps to ROS 2 topics."""
    from fleet.scenario.ros2 import robot_keys  # only scenarios with ROS 2 robots

    ros = [robot_keys(r.id, r.ros2, sc.ros2) for g in sc.groups for r in g.robots]
    mine = (keys.metrics("plant"), keys.metrics("camera"), keys.alive("plant"),
            keys.alive("camera"))

    def keep(ks: tuple[str, ...]) -> list[str]:
        return [k for k in dict.fromkeys(ks) if k not in mine]

    from fleet.scenario.ros2 import viz_keys

    return Grants(
        put=(*keep(plant.put + camera.put), keys.metrics(ROS2_BRIDGE), *(c for c, _ in ros),
             *viz_keys(sc)),
        sub=(*keep(plant.sub + camera.sub), *(p for _, p in ros)),
        token=(keys.alive(ROS2_BRIDGE), *_ros_graph(sc)),
        watch=tuple(dict.fromkeys(plant.watch + camera.watch)))


def _wild(key: str) -> bool:
    """Whether a key expression has a wildcard chunk or sub-chunk (`*`, `**`, `$*`)."""
    return "*" in key
def _ros_side_grants(sc: Scenario) -> Grants:
    """The robots' side (an outside zenoh-bridge-ros2dds, or ros2_sim): publish every
    robot's pose key, subscribe to every robot's command key and the fleet's tf and
    markers (ros2_bridge.viz), nothing of the fleet's own
    keys. With rmw_zenoh also the ROS graph's tokens of its domain (declare and watch);
    with zenoh-bridge-ros2dds no liveliness: what such a bridge declares of its own
    (`@ros2/...` tokens) is dropped by the router and nobody in the fleet needs it."""
    # only scenarios with ROS 2 robots
    from fleet.scenario.ros2 import robot_keys, viz_keys

    ros = [robot_keys(r.id, r.ros2, sc.ros2) for g in sc.groups for r in g.robots]
    graph = _ros_graph(sc)
    return Grants(put=tuple(p for _, p in ros),
                  sub=(*(c for c, _ in ros), *viz_keys(sc)), token=graph, watch=graph)


def _ros_graph(sc: Scenario) -> tuple[str, ...]:
    """rmw_zenoh's liveliness tokens of the run's ROS domain (the ROS graph: nodes,
    publishers, subscriptions; fleet.rmw_zenoh), or none with zenoh-bridge-ros2dds."""
    if sc.ros2.transport != "rmw_zenoh":
        return ()
    return (f"@ros2_lv/{sc.ros2.domain_id}/**",)


def _covering_subscriptions(put: Iterable[str], subs: Iterable[str]) -> list[str]:
    """The subscriptions (of anyone) whose key expressions intersect one of `put`, other
    than `put` itself: a publisher must hear of them to send anything."""
    own = set(put)
    out: list[str] = []
    # two keys without wildcards intersect only when equal, and an equal one is in `own`:
    # unless `put` has a wildcard, only wildcard subscriptions can cover it (at 32x4 this
    # skips all but a handful of the ~1000 distinct subscriptions of a run)
    exact = not any(_wild(p) for p in own)
    for s in dict.fromkeys(subs):
        if s in own or (exact and not _wild(s)):
            continue
        ks = zenoh.KeyExpr(s)
        if any(ks.intersects(zenoh.KeyExpr(p)) for p in own):
            out.append(s)
    return out


def _rule(rid: str, flow: str, messages: list[str], key_exprs: Iterable[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": list(dict.fromkeys(key_exprs))}


def identity_rules(name: str, g: Grants, all_subs: Iterable[str]) -> list[dict[str, Any]]:
    """The allow rules of identity `name` (ids prefixed with it); empty groups omitted."""
    parts: list[tuple[str, str, list[str], list[str]]] = [
        ("put", "ingress", ["put"], list(g.put)),
        ("matching", "egress", ["declare_subscriber"],
         [*g.put, *_covering_subscriptions(g.put, all_subs)]),
        ("subscribe", "ingress", ["declare_subscriber"], list(g.sub)),
        ("receive", "egress", ["put"], list(g.sub)),
        ("token", "ingress", ["liveliness_token"], list(g.token)),
        ("watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
         list(g.watch)),
        ("watched", "egress", ["liveliness_token", "reply"], list(g.watch)),
    ]
    return [_rule(f"{name}/{part}", flow, msgs, ks) for part, flow, msgs, ks in parts if ks]


def access_control(by_name: dict[str, Grants],
                   router_zids: tuple[str, ...] = ()) -> dict[str, Any]:
    """The Zenoh `access_control` config section for `by_name` (name -> Grants): default
    deny, one subject per identity (matched by usrpwd username), one policy each.

    router_zids: the Zenoh ids of the run's routers when there are several. usrpwd
    authenticates the side that connects only: a router that accepted another's link
    knows it as user ROUTER, but the connecting router sees its peer without a user name
    and would deny it everything; a subject by zid gives that link ROUTER's rights
    (docs/SECURITY.md says what this does not protect against)."""
    all_subs = [s for g in by_name.values() for s in g.sub]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name, g in by_name.items():
        mine = identity_rules(name, g, all_subs)
        rules += mine
        subjects.append({"id": name, "usernames": [name]})
        who = [name]
        if name == ROUTER and router_zids:
            subjects.append({"id": f"{ROUTER}-zids", "zids": list(router_zids)})
            who.append(f"{ROUTER}-zids")
        policies.append({"id": name, "rules": [r["id"] for r in mine], "subjects": who})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
