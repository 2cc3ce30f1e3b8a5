"""Two leaders' AreaLinks (agents/area_link.py, controller.ellipse_sharing = "area") on real
Zenoh client sessions through a loopback router: an ellipse keyed on a cell reaches the
leader subscribed to it, in its group's mailbox slot with the cell booked; a leader does
not hear its own cell (remote-only publisher); re-declared cells carry on as the centre
crosses an edge, and undeclared ones no longer deliver."""

from __future__ import annotations

import time

import pytest

from agents.area_link import AreaLink
from agents.params import RobotParams
from agents.ports import ell_slot
from fleet.aoi import cell_of, neighbourhood
from fleet.net import Mailbox, Node
from fleet.net.session import ZenohEndpoints, open_session
from fleet.scenario import load_scenario
from fleet.wire.checks import Bounds, TickClock
from fleet.wire.keys import Keys
from fleet.wire.messages import Ellipse, EllipseState

pytestmark = pytest.mark.process
DT = 0.05  # paper_s2's control period [s]
WAIT_S = 5.0


def _ellipse(group: str, sender: str, tick: int, centre: tuple[float, float]) -> Ellipse:
    return Ellipse(seq=tick, stamp=tick * DT, tick=tick, sender=sender,
                   ellipse=EllipseState(group=group, centre=centre, a=0.6, b=0.4,
                                        theta=0.0, stamp=tick * DT))


def _until(cond, timeout_s: float = WAIT_S) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def test_two_leaders_hear_each_other_by_cell(loopback_router: str) -> None:
    sc = load_scenario("scenarios/paper_s2.toml", ["controller.ellipse_sharing=area"])
    keys = Keys("arealink")
    links, boxes, nodes = [], [], []
    for rid in ("a1", "b1"):
        prm = RobotParams.from_scenario(sc, rid)
        b = Bounds.from_scenario(sc, prm.limits.max_age_s)
        node = Node(f"robot-{rid}", "robot",
                    open_session(ZenohEndpoints(mode="client", connect=(loopback_router,))), keys)
        mb = Mailbox()
        links.append(AreaLink(node, keys, mb, prm, b, TickClock(b.max_tick)))
        boxes.append(mb)
        nodes.append(node)
    witness = open_session(ZenohEndpoints(mode="client", connect=(loopback_router,)))
    seen: list[str] = []
    witness.declare_subscriber(keys.ellipse_cells(), lambda smp: seen.append(str(smp.key_expr)))
    try:
        a, b = links
        grid = a.grid
        a_start, b_start = (-1.0, 1.0), (0.2, 0.8)
        a.start(a_start)
        b.start(b_start)
        assert cell_of(grid, a_start) in neighbourhood(cell_of(grid, b_start))
        time.sleep(0.3)  # the declarations reach the router
        # a's ellipses, its centre driving east across a cell edge: every one reaches b
        x_edge = grid.origin[0] + (cell_of(grid, a_start)[0] + 1) * grid.cell_m
        xs = [a_start[0] + (x_edge + 0.2 - a_start[0]) * i / 9 for i in range(10)]
        for k, x in enumerate(xs):
            a.publish(_ellipse("g1", "robot-a1", k, (x, 1.0)))
            assert _until(lambda k=k: boxes[1].get(ell_slot("g1"), k) is not None), k
            assert b.cell_of_message("g1", k) == a.tracker.cell
            time.sleep(0.05)  # a re-declared cell publisher: one tick of the run
        assert boxes[0].latest(ell_slot("g1")) is None  # a does not hear itself
        # b's ellipse reaches a
        b.publish(_ellipse("g2", "robot-b1", 0, b_start))
        assert _until(lambda: boxes[0].get(ell_slot("g2"), 0) is not None)
        # b moves far east: a's ellipses from the old west cells no longer reach it
        far = (grid.origin[0] + 5.5 * grid.cell_m, 0.8)
        for k in range(1, b.budget.hold + 3):
            b.publish(_ellipse("g2", "robot-b1", k, far))
        assert cell_of(grid, a_start) not in b.cells
        time.sleep(0.3)  # the undeclarations reach the router
        n_seen = len(seen)
        a.publish(_ellipse("g1", "robot-a1", 50, a_start))  # back in its start cell
        back = keys.ellipse_cell(*cell_of(grid, a_start), "g1")
        assert _until(lambda: back in seen[n_seen:])  # routed (the witness has it) ...
        time.sleep(0.2)
        assert boxes[1].get(ell_slot("g1"), 50) is None  # ... but not to b any more
    finally:
        for node in nodes:
            node.close()
        witness.close()
