"""What the recorder records when it subscribes (`--intake callback` or `fifo`: with
`--connect`, `--external`, or where publish logs cannot be read): only what the fleet
itself would accept from the key's writer (issue 22, case 7). At 65c3a39 it recorded a
stolen identity's junk unchecked (4,279 commands instead of 2,524) and `report run.mcap`
then failed on a junk metrics record.

A sample is recorded when its key is one of the run's layout (fleet.wire.keys), its size
is within the key's limit, it decodes into the key's model (the typed checks of
fleet.wire.messages: finite numbers, typed metrics) and its `sender` is a process the
run's access policy lets write that key (fleet.net.acl.grants: the same rule the router
enforces; a metrics message must also name itself). Anything else is dropped and counted
under (key, reason) with the recorder's own rejects (report.json `rejected`), never raised.
The publish-log intake needs none of this: each log is written by its publisher itself.
"""

from __future__ import annotations

from collections.abc import Callable

from fleet.net.acl import INJECT, ROUTER, grants
from fleet.scenario import Scenario
from fleet.wire.checks import DEFAULT_MAX_BYTES, Bounds, truth_max_bytes
from fleet.wire.keys import Category, Keys, category_of
from fleet.wire.messages import ProcessMetrics, decode_or_reason
from recorder.mcap_io import MODEL_OF


class RecordScreen:
    """`screen(key, payload)` -> None (record it) or the reason it is dropped; each drop is
    passed to `book(key, reason)`."""

    def __init__(self, scenario: Scenario, keys: Keys,
                 book: Callable[[str, str], object]) -> None:
        self._keys = keys
        self._book = book
        writers: dict[str, set[str]] = {}
        for name, g in grants(scenario, keys).items():
            if name == ROUTER:  # a router forwards others' messages: it names no sender
                continue
            for k in g.put:
                writers.setdefault(k, set()).add(name)
        writers.setdefault(keys.control(), set()).add(INJECT)
        self._writers = {k: frozenset(v) for k, v in writers.items()}
        b = Bounds.from_scenario(scenario)
        self._limits = {Category.TRUTH: truth_max_bytes(b),
                        Category.METRICS: DEFAULT_MAX_BYTES + 64 * 4 * b.max_tick}

    def __call__(self, key: str, payload: bytes) -> str | None:
        reason = self._reason(key, payload)
        if reason is not None:
            self._book(key, reason)
        return reason

    def _reason(self, key: str, payload: bytes) -> str | None:
        cat = category_of(self._keys, key)
        model = MODEL_OF.get(cat) if cat is not None else None
        allowed = self._writers.get(key)
        if cat is None or model is None or allowed is None:
            return "key"  # not a key of the run's layout, or one nobody may write
        if len(payload) > self._limits.get(cat, DEFAULT_MAX_BYTES):
            return "size"
        msg, reason = decode_or_reason(model, payload)
        if msg is None:
            return reason
        if msg.sender not in allowed:
            return "sender"
        if isinstance(msg, ProcessMetrics) and msg.name != msg.sender:
            return "sender"
        return None
