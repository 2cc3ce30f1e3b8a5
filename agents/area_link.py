"""The leader's ellipse traffic under `controller.ellipse_sharing = "area"` (issue 24): it
moves messages and declarations only; the cell maths are fleet/aoi.py's
(`AreaTracker`), the waits and what is kept agents/area.py's (pure).

- Publishes its ellipse on `Keys.ellipse_cell(*cell, gid)` of the sticky cell of the
  centre it publishes (one publisher, re-declared when the cell changes).
- Subscribes one `Keys.ellipse_cell_any(*c)` per cell the tracker wants (its 3 x 3
  neighbourhood, dropped cells held `hold` ticks: make-before-break), declaring new cells
  and undeclaring gone ones at the tick the tracker says; `Keys.ellipse_cells_of(B)` for
  every group B the right of way yields to, wherever B is.
- Every message goes to the mailbox slot of its own group (`ell_slot(msg.ellipse.group)`);
  the cell it came on is kept for `agents.area.heard`.

Threads: the callbacks run on Zenoh's threads and only touch the mailbox and `_seen`
(under a lock); everything else runs on the control thread.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from agents.area import Whereabouts, heard, start_whereabouts
from agents.params import RobotParams
from fleet.aoi import AreaTracker, AreaUpdate, Cell
from fleet.geometry import lookahead_point
from fleet.net import Mailbox, Slot
from fleet.net.mailbox import round_of
from fleet.wire.checks import AreaEllipseCheck, Bounds, TickClock, ellipse_check
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import Ellipse, Message

# ticks of received cells kept per group (the control thread reads tick k - 1's at k)
_SEEN_TICKS = 8


def _slot(group: str) -> Slot[Ellipse]:
    return Slot(Ellipse, "ell", group)  # = agents.ports.ell_slot (no import cycle)


class AreaLink:
    """One leader's area-of-interest declarations and intake (module docstring). `node`,
    `keys`, `mailbox`: the robot's runtime parts; `bounds`, `clock`: its wire checks."""

    def __init__(self, node: Any, keys: Keys, mailbox: Mailbox, params: RobotParams,
                 bounds: Bounds, clock: TickClock) -> None:
        if params.area is None or params.area_grid is None:
            raise ValueError("AreaLink needs controller.ellipse_sharing = \"area\"")
        self.node, self.keys, self.mb, self.params = node, keys, mailbox, params
        self.budget, self.grid = params.area, params.area_grid
        self.tracker = AreaTracker(self.grid, self.budget.hold)
        self.gid = params.group.id
        self.yields = frozenset(y.other for y in params.yields)
        self._check = AreaEllipseCheck(bounds, clock, self.gid)
        self._bounds, self._clock = bounds, clock
        self._pub: Any = None
        self._pub_cell: Cell | None = None
        self._subs: dict[Cell, Any] = {}
        self._lock = threading.Lock()
        self._seen: dict[str, dict[int, Cell]] = {}  # group -> tick -> cell (callbacks)
        # the tracker's cell sets after the last two updates: in force = their intersection
        self._history: deque[frozenset[Cell]] = deque(maxlen=2)
        self.started = False
        self.own_centre: tuple[float, float] | None = None
        est = params.est_err_m
        self.where: dict[str, Whereabouts] = {
            g.id: start_whereabouts(
                [_point(lookahead_point(r.start, params.lookahead_m)) for r in g.robots],
                est)
            for g in params.others}
        self._seq = 0

    # -- declarations ---------------------------------------------------------------------
    def start(self, centre: tuple[float, float], before_run: bool = True) -> None:
        """Declare the cells around `centre` (2,) [m] and the yields' subscriptions; once.
        before_run: the group's start centroid, declared before the run starts (in force
        from tick 0); else a leader elected later, at its first ellipse (in force two
        ticks on, like any new cell; its waits are off for longer: Leadership.settled)."""
        if self.started:
            return
        self.started = True
        for g in sorted(self.yields):
            self.node.subscribe(self.keys.ellipse_cells_of(g), Ellipse, Category.ELLIPSE,
                                f"leader:{g}", self._on_message(None),
                                on_drop=self._on_drop,
                                check=ellipse_check(self._bounds, self._clock, g))
        up = self.tracker.update(centre)
        if not before_run:
            self._history.append(frozenset())
        self._apply(up)
        if before_run:
            self._history.append(up.cells)  # declared before the run: in force from tick 0

    def _apply(self, up: AreaUpdate) -> None:
        for c in up.subscribe:
            self._subs[c] = self.node.subscribe(
                self.keys.ellipse_cell_any(*c), Ellipse, Category.ELLIPSE, _peer,
                self._on_message(c), on_drop=self._on_drop, check=self._check)
        for c in up.unsubscribe:
            sub = self._subs.pop(c, None)
            if sub is not None:
                self.node.undeclare(sub)
        if up.cell != self._pub_cell:
            old = self._pub
            # remote only: not to its own subscription of that cell
            self._pub = self.node.publisher(self.keys.ellipse_cell(*up.cell, self.gid),
                                            Category.ELLIPSE, "leaders", remote_only=True)
            self._pub_cell = up.cell
            if old is not None:
                self.node.undeclare(old)
        self._history.append(up.cells)

    @property
    def cells(self) -> frozenset[Cell]:
        """The cells subscribed now."""
        return frozenset(self._subs)

    def in_force(self) -> frozenset[Cell]:
        """The cells surely in force for the other leaders' ellipses of the previous tick
        (agents/area.py, "Waits"): subscribed after both of the last two updates."""
        if not self._history:
            return frozenset()
        return frozenset.intersection(*self._history)

    # -- traffic --------------------------------------------------------------------------
    def publish(self, msg: Ellipse) -> None:
        """Key the tick's own ellipse with the sticky cell of its centre (re-declaring as
        the tracker says), then put it."""
        centre = (float(msg.ellipse.centre[0]), float(msg.ellipse.centre[1]))
        if not self.started:
            self.start(centre, before_run=False)
        else:
            self._apply(self.tracker.update(centre))
        self.own_centre = centre
        self._pub.put(msg)

    def next_seq(self) -> int:
        """The seq of the next own ellipse (one counter across the cell publishers)."""
        s = self._seq
        self._seq += 1
        return s

    def _on_message(self, cell: Cell | None) -> Callable[[Ellipse], None]:
        mb, yields = self.mb, self.yields

        def on_msg(msg: Ellipse) -> None:
            g = msg.ellipse.group
            if cell is not None and g in yields:
                return  # its own subscription delivers it (wherever it is)
            if cell is not None:
                with self._lock:
                    ticks = self._seen.setdefault(g, {})
                    ticks[msg.tick] = cell
                    if len(ticks) > _SEEN_TICKS:
                        del ticks[min(ticks)]
            mb.put(_slot(g), msg, round_of(msg))

        return on_msg

    def _on_drop(self, msg: Message) -> None:
        if isinstance(msg, Ellipse):
            self.mb.settle(_slot(msg.ellipse.group), msg.tick, round_of(msg))

    def cell_of_message(self, group: str, tick: int) -> Cell | None:
        """The cell `group`'s ellipse of `tick` came on (None: not on a cell subscription,
        or forgotten)."""
        with self._lock:
            return self._seen.get(group, {}).get(tick)

    def heard_groups(self) -> frozenset[str]:
        """Every group whose ellipse has come on any subscription of this link."""
        with self._lock:
            seen = set(self._seen)
        return frozenset(seen | self.yields)

    def note(self, group: str, msg: Ellipse) -> None:
        """Book where `group`'s ellipse `msg` (read this tick) was keyed."""
        cell = self.cell_of_message(group, msg.tick)
        c = msg.ellipse.centre
        if cell is None:  # a yield's: keyed on a cell we did not record, box = its centre
            x, y = float(c[0]), float(c[1])
            self.where[group] = Whereabouts(msg.tick, None, (x, x, y, y))
        else:
            self.where[group] = heard(cell, (float(c[0]), float(c[1])), msg.tick)


def _point(p: Any) -> tuple[float, float]:
    return float(p[0]), float(p[1])


def _peer(msg: Ellipse) -> str:
    """The fault filter's and the counters' peer of a cell message: its group's leader."""
    return f"leader:{msg.ellipse.group}"


