"""A subscribed recorder records only what the fleet accepts from each key's writer, and
`report run.mcap` counts a junk record and goes on (issue 22, case 7). At 65c3a39 the
recorder recorded a stolen identity's junk unchecked and `report` then exited 7 on a junk
metrics record."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.wire.keys import Keys
from fleet.wire.messages import Command, Control, ProcessMetrics
from recorder.mcap_io import RecordingWriter, read_recording
from tests.process.test_recorder import (  # noqa: F401 - fixtures
    ROOT,
    Feed,
    Router,
    _feed_and_stop,
    _start_recorder,
    children,
    router,
    scenario,
)

pytestmark = [pytest.mark.process, pytest.mark.timeout(30)]


def _junk(keys: Keys) -> list[tuple[str, bytes, str]]:
    """(key, payload, reason) of what a forger sends, each on a key of the run."""
    cmd = keys.command("g1", "r1")
    forged = Command(seq=7, stamp=0.0, tick=0, sender="robot-r2", robot="r1", v=9.0, omega=0.0)
    metrics = {"seq": 0, "stamp": 0.0, "tick": -1, "sender": "robot-r1", "name": "robot-r1",
               "role": "robot", "pid": 1, "traffic": [],
               "extra": {"trust": {"max_data_age_s": 5}}}
    return [
        (cmd, b"\x00junk", "json"),
        (cmd, b'{"seq": 1, "stamp": NaN, "sender": "robot-r1", "robot": "r1", "v": 0, '
              b'"omega": 0}', "json"),
        (cmd, forged.model_dump_json().encode(), "sender"),
        (keys.metrics("robot-r1"), json.dumps(metrics).encode(), "schema"),
        (keys.truth(), b'{"seq": 0}', "schema"),
        (f"{keys.root}/nowhere", b"{}", "key"),
        (keys.state("g1", "r1"), b"[" + b"0," * 40000 + b"0]", "size"),
    ]


def test_a_subscribed_recorder_records_none_of_a_forgers_junk(
        router: Router, children: list[subprocess.Popen[bytes]], tmp_path: Path,  # noqa: F811
        scenario: object) -> None:  # noqa: F811
    run = "screen1"
    keys = Keys(run)
    proc, path = _start_recorder(router, children, tmp_path, scenario, run,  # type: ignore[arg-type]
                                 ("--intake", "callback"))
    junk = _junk(keys)
    for key, payload, _ in junk:
        router.session.put(key, payload)
    sent, metrics = _feed_and_stop(router, proc, scenario, keys, 50)  # type: ignore[arg-type]

    rec = read_recording(path)
    fleet_msgs = [(t, m) for t, m in rec.iter_messages() if not isinstance(m, Control)]
    assert len(fleet_msgs) == len(sent)  # the genuine stream, nothing else
    assert all(not (isinstance(m, Command) and m.sender != f"robot-{m.robot}")
               for _, m in fleet_msgs)
    assert f"{keys.root}/nowhere" not in rec.channels
    final = json.loads(metrics[-1])
    rejected = final["extra"]["rejected"]
    for key, _, reason in junk:
        assert rejected.get(key, {}).get(reason, 0) >= 1, (key, reason, rejected)


def test_report_of_a_recording_with_a_junk_record_counts_it_and_goes_on(
        tmp_path: Path, scenario: object) -> None:  # noqa: F811 - the fixture
    sc = scenario
    keys = Keys("junk1")
    path = tmp_path / "run.mcap"
    w = RecordingWriter(path, run=keys.run, scenario_json=sc.model_dump_json())  # type: ignore[attr-defined]
    good = ProcessMetrics(seq=0, stamp=1.0, sender="plant", name="plant", role="plant",
                          pid=2, traffic=[], extra={"sim_time_s": 1.0})
    w.write_sample(keys.metrics("plant"), good.model_dump_json().encode(), 1, 1.0)
    w.write_sample(keys.metrics("robot-r1"), b'{"seq": 0, "name": ', 2, 1.0)
    w.write_sample(keys.metrics("robot-r2"), json.dumps(
        {"seq": 0, "stamp": 0, "tick": -1, "sender": "robot-r2", "name": "robot-r2",
         "role": "robot", "pid": 1, "traffic": [], "extra": {"max_slack": "x"}}).encode(),
        3, 1.0)
    w.finish()
    out = tmp_path / "again"
    proc = subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), "report", str(path),
                           "--out", str(out), "--no-figures"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr and proc.returncode in (0, 9), proc.stderr
    report = json.loads((out / "report.json").read_text())
    by = report["rejected"]["by_process"]["report"]
    assert by[keys.metrics("robot-r1")]["schema"] == 1
    assert by[keys.metrics("robot-r2")]["schema"] == 1
    assert report["metrics_from"] == ["plant"]
