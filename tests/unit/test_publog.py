"""Publish logs (fleet.net.publog) and the recorder's intake from them
(recorder.logs_intake): what a process wrote is read back whole, while it writes and after
it was killed, and a half-written record is never taken for a whole one."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.net.publog import MAGIC, LogReader, PublishLog, log_files, read_all
from recorder.logs_intake import LogIntake

ROOT = Path(__file__).resolve().parents[2]


def test_messages_come_back_with_key_time_stamp_and_bytes(tmp_path: Path) -> None:
    log = PublishLog(tmp_path, "robot-r1")
    log.append("fleet/x/a", b'{"stamp":1.5}', 1.5)
    log.append("fleet/x/b", b"two", None)
    log.append("fleet/x/a", b"three", 2.0)
    msgs = list(read_all(log.path))
    assert [(m.key, m.stamp, m.payload) for m in msgs] == [
        ("fleet/x/a", 1.5, b'{"stamp":1.5}'), ("fleet/x/b", None, b"two"),
        ("fleet/x/a", 2.0, b"three")]
    assert msgs[0].log_ns <= msgs[1].log_ns <= msgs[2].log_ns
    assert abs(msgs[0].log_ns / 1e9 - __import__("time").time()) < 60
    assert log.path.name == f"robot-r1-{os.getpid()}.plog"
    log.close()
    log.close()  # idempotent
    log.append("fleet/x/a", b"after close", 3.0)  # ignored, not a crash
    assert len(list(read_all(log.path))) == 3


def test_reader_follows_a_growing_file_incrementally(tmp_path: Path) -> None:
    log = PublishLog(tmp_path, "plant", initial_bytes=4096)
    reader = LogReader(log.path)
    assert reader.read_new() == []
    big = bytes(range(256)) * 40  # 10 KiB: more than the initial mapping
    for i in range(50):
        log.append("k", big + bytes([i]), float(i))
    got = reader.read_new()
    assert [m.stamp for m in got] == [float(i) for i in range(50)]
    assert all(m.payload == big + bytes([i]) for i, m in enumerate(got))
    log.append("k2", b"late", 99.0)
    assert [m.payload for m in reader.read_new()] == [b"late"]
    assert reader.read_new() == []
    assert reader.error == ""
    # a record longer than the reader's block is read on its own
    huge = b"x" * (3 << 20)
    log.append("k", huge, 100.0)
    assert [len(m.payload) for m in reader.read_new(block=1 << 16)] == [len(huge)]
    reader.close()
    log.close()


def test_a_record_whose_length_is_not_written_yet_is_not_read(tmp_path: Path) -> None:
    """The length field goes in last: a body without it (a writer stopped in between)
    reads as "nothing more", and the records before it are whole."""
    log = PublishLog(tmp_path, "camera")
    log.append("k", b"whole", 1.0)
    log.close()
    data = bytearray(log.path.read_bytes())
    end = len(MAGIC) + sum(4 + n for n in (1 + 2 + 1, 1 + 2 + 8 + 8 + 5))  # key + message
    data[end + 4:end + 30] = b"z" * 26  # a body with its length still 0
    log.path.write_bytes(bytes(data))
    r = LogReader(log.path)
    assert [m.payload for m in r.read_new()] == [b"whole"]
    assert r.error == ""


def test_a_corrupt_length_stops_reading_with_a_reason(tmp_path: Path) -> None:
    log = PublishLog(tmp_path, "camera")
    log.append("k", b"whole", 1.0)
    log.close()
    data = bytearray(log.path.read_bytes())
    end = len(MAGIC) + (4 + 4) + (4 + 24)
    data[end:end + 4] = (2**31).to_bytes(4, "little")
    log.path.write_bytes(bytes(data))
    r = LogReader(log.path)
    assert [m.payload for m in r.read_new()] == [b"whole"]
    assert "corrupt record length" in r.error


def test_not_a_log_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "x.plog"
    p.write_bytes(b"something else")
    with pytest.raises(ValueError, match="not a publish log"):
        LogReader(p)


_WRITER = """
import os, signal, sys
from fleet.net.publog import PublishLog
log = PublishLog(sys.argv[1], "robot-r2", initial_bytes=4096)
for i in range(int(sys.argv[2])):
    log.append("fleet/run/g/g1/r/r2/cmd", b'{"tick":%d}' % i, i * 0.05)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_sigkilled_writer_leaves_every_record_it_completed(tmp_path: Path) -> None:
    """No flush, no close: the shared mapping is the file (the kernel has the bytes)."""
    n = 5000
    p = subprocess.run([sys.executable, "-c", _WRITER, str(tmp_path), str(n)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == -signal.SIGKILL, p.stderr
    [path] = log_files(tmp_path)
    msgs = list(read_all(path))
    assert [m.payload for m in msgs] == [b'{"tick":%d}' % i for i in range(n)]
    assert math.isclose(msgs[-1].stamp or 0.0, (n - 1) * 0.05)


def test_intake_merges_the_files_by_put_time_and_skips_its_own(tmp_path: Path) -> None:
    a = PublishLog(tmp_path, "plant")
    b = PublishLog(tmp_path, "camera")
    own = PublishLog(tmp_path, "recorder")
    intake = LogIntake(tmp_path)
    a.append("t", b"a0", 0.0)
    b.append("p", b"b0", 0.0)
    own.append("m", b"mine", 0.0)
    a.append("t", b"a1", 0.1)
    assert [m.payload for m in intake.poll()] == [b"a0", b"b0", b"a1"]
    c = PublishLog(tmp_path, "robot-r1")  # a process that started (or restarted) later
    c.append("c", b"c0", 0.2)
    b.append("p", b"b1", 0.2)
    # the directory is listed again at most every _SCAN_S; `final` lists it at once
    assert [m.payload for m in intake.final()] == [b"c0", b"b1"]
    assert intake.poll() == []
    assert intake.errors == {}
    assert len(intake.files) == 3
    intake.close()
    for log in (a, b, c, own):
        log.close()


def test_publisher_logs_every_put_and_record_stays_off_the_network(tmp_path: Path) -> None:
    """A real router and client on loopback: `put` reaches the subscriber and the log,
    `record` (a robot's Telemetry when only the recorder reads it) only the log; the robot's
    helper (agents.telemetry) picks `record` only when Control(start) asked for it."""
    import threading
    import time as _time
    from types import SimpleNamespace

    from agents import telemetry
    from fleet.net.node import Node
    from fleet.net.session import ZenohEndpoints, free_loopback_port, open_session
    from fleet.wire.keys import Category, Keys
    from fleet.wire.messages import Telemetry

    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    client = open_session(ZenohEndpoints(mode="client", connect=(ep,)))
    keys = Keys("t")
    got: list[bytes] = []
    done = threading.Event()

    def on(sample: object) -> None:
        got.append(sample.payload.to_bytes())  # type: ignore[attr-defined]
        done.set()

    sub = router.declare_subscriber(keys.telemetry("g1", "r1"), on)
    node = Node("robot-r1", "robot", client, keys)
    node.publish_log = PublishLog(tmp_path, "robot-r1")
    try:
        pub = node.publisher(keys.telemetry("g1", "r1"), Category.TELEMETRY, "recorder")
        deadline = _time.monotonic() + 10
        while not pub.has_subscribers() and _time.monotonic() < deadline:
            _time.sleep(0.01)

        def tel(seq: int) -> Telemetry:
            return Telemetry(seq=seq, stamp=seq * 0.05, tick=seq, sender="robot-r1",
                             robot="r1", status="solved", u=(0.0, 0.0),
                             u_nominal=(0.0, 0.0), slack=0.0, h={"formation": [1.0]},
                             solve_time_us=10.0, point=(0.0, 0.0))

        telemetry.send(SimpleNamespace(start_payload={"telemetry": "log"}), pub, tel(0))
        telemetry.send(SimpleNamespace(start_payload={}), pub, tel(1))
        assert done.wait(10)
        _time.sleep(0.3)  # a put of tel(0) would have arrived by now too
        assert [Telemetry.model_validate_json(b).seq for b in got] == [1]
        logged = list(read_all(node.publish_log.path))
        assert [Telemetry.model_validate_json(m.payload).seq for m in logged] == [0, 1]
        assert [m.stamp for m in logged] == [0.0, 0.05]
        sent = [t for t in node.traffic() if t.direction == "sent"]
        assert [(t.category, t.messages) for t in sent] == [(Category.TELEMETRY, 1)]
    finally:
        sub.undeclare()
        node.close()
        node.publish_log.close()
        router.close()
