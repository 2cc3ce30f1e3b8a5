"""The recording made from the fleet's publish logs (recorder.logs_intake, the
orchestrator's default): the same channels and counts as the recorder that subscribes to
everything (though the robots' Telemetry then never crosses the network), and a robot
killed mid-run keeps in it every message it sent before it died."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import pytest

from recorder.mcap_io import read_recording
from tests.e2e.conftest import AFTER_THE_RUN, SCENARIOS, run_orchestrator

pytestmark = pytest.mark.e2e
S1 = str(SCENARIOS / "paper_s1.toml")


def _layout(path: Path) -> tuple[dict[str, tuple[str, str, int]], dict[str, str]]:
    """topic (run id left out) -> (schema, category, count), and the recording metadata."""
    rec = read_recording(path)
    assert rec.finalised
    out = {}
    for topic, ch in rec.channels.items():
        if ch.category not in AFTER_THE_RUN:
            out[re.sub(r"^fleet/[^/]+/", "fleet/RUN/", topic)] = (ch.schema, ch.category,
                                                                 ch.count)
    return out, rec.metadata["recording"]


def test_logs_and_subscriber_recordings_have_the_same_layout(tmp_path: Path) -> None:
    logs = run_orchestrator(tmp_path / "logs", "run", S1, "--set", "duration_s=4",
                            "--no-figures")
    sub = run_orchestrator(tmp_path / "sub", "run", S1, "--set", "duration_s=4",
                           "--no-figures", "--recorder-arg=--intake=fifo")
    assert logs.code in (0, 4) and sub.code in (0, 4), (logs.stderr, sub.stderr)
    a, meta_a = _layout(logs.out / "run.mcap")
    b, meta_b = _layout(sub.out / "run.mcap")
    assert (meta_a["intake"], meta_b["intake"]) == ("logs", "fifo")
    assert a == b
    assert any(c == "telemetry" for _s, c, _n in a.values())
    assert logs.report["recording"]["complete"]
    # recorded from the logs, Telemetry never went on the wire (agents.telemetry)
    assert "telemetry" not in logs.report["communication"]["by_category"]
    assert sub.report["communication"]["by_category"]["telemetry"]["messages"] > 0
    # the logs are gone once run.mcap holds their messages
    assert list((logs.out / "logs" / "publish").glob("*.plog")) == []


def test_a_killed_robot_keeps_what_it_sent_in_the_recording(tmp_path: Path) -> None:
    run = run_orchestrator(tmp_path, "run", S1, "--set", "duration_s=5",
                           "--fault", "kill:robot=r2,at=2", "--no-figures")
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.finalised, run.stderr
    assert rec.metadata["recording"]["intake"] == "logs"
    for kind in ("cmd", "telemetry"):
        topic = next(t for t in rec.channels if t.endswith(f"/r/r2/{kind}"))
        ticks = [int(m["tick"]) for _, m in rec.iter_json(topic)]
        # every tick up to the kill (at 2 s = tick 40), none lost, none after it
        assert ticks == list(range(len(ticks))), kind
        assert 38 <= ticks[-1] <= 45, (kind, ticks[-1])
        assert all(b == a + 1 for a, b in itertools.pairwise(ticks))
    # the others ran on to the end
    r1 = next(t for t in rec.channels if t.endswith("/r/r1/cmd"))
    assert max(int(m["tick"]) for _, m in rec.iter_json(r1)) >= 5 * 20 - 2
