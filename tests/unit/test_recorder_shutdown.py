"""What keeps a recording whole at the end of a run (issue 12): chunks that reach the file
within flush_s, cut-off files read back up to their last complete chunk (by read_recording
and by mcap's own StreamReader), the progress file, the priority the shutdown runs at, and
the orchestrator's wait on the recorder's progress."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from fleet.errors import ConfigError, RecordingError
from fleet.wire.keys import Keys
from orchestration.children import Child, Children
from recorder.mcap_io import RecordingWriter, part_path, read_recording
from recorder.process import check_settings
from recorder.progress import ProgressFile, RecorderProgress, read_progress

ROOT = Path(__file__).resolve().parents[2]
RUN = "cut"
KEYS = Keys(RUN)


def _truth(i: int) -> bytes:
    """A truth-shaped payload with stamp i/100 s (the reader only needs `stamp`)."""
    return json.dumps({"seq": i, "stamp": i / 100, "sender": "plant",
                       "pad": "x" * (i % 37)}).encode()


def _write_chunks(path: Path, n: int, per_chunk: int) -> list[tuple[int, int]]:
    """n truth messages, a chunk flushed after every `per_chunk` (the rest never reaches the
    file); returns (start, end) of each chunk in the file [bytes]: the chunk record starts
    at `start`, its message indexes end at `end`."""
    w = RecordingWriter(path, run=RUN, scenario_json=None, chunk_size=1 << 30, flush_s=3600)
    spans = []
    end = 0
    for i in range(n):
        w.write_sample(KEYS.truth(), _truth(i), 1_000 + i, i / 100)
        if (i + 1) % per_chunk == 0:
            # the first flush also writes the header and metadata before its chunk
            start = end
            w.flush()
            end = w.part.stat().st_size  # the file in progress (renamed at finish)
            spans.append((start, end))
    w.close_unfinished()
    return spans


def _stream_count(data: bytes) -> int:
    """Messages mcap's StreamReader yields before the cut stops it."""
    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            n += isinstance(rec, McapMessage)
    except Exception:  # the cut: any of several exception types, by design of the reader
        pass
    return n


@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[tuple[int, int]]]:
    path = tmp_path_factory.mktemp("cut") / "run.mcap"
    spans = _write_chunks(path, n=60, per_chunk=7)
    return part_path(path).read_bytes(), spans


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(min_value=0.0, max_value=1.0))
def test_a_cut_file_reads_back_every_complete_chunk(
    chunked: tuple[bytes, list[tuple[int, int]]], tmp_path: Path, frac: float
) -> None:
    """Wherever the file is cut, both readers give every message of every chunk that is
    whole (a chunk whose message indexes are cut off is still whole), in order."""
    data, spans = chunked
    cut = spans[0][1] + round(frac * (len(data) - spans[0][1]))
    whole = sum(1 for _, end in spans if end <= cut)  # chunk and its indexes in the file
    started = sum(1 for start, _ in spans if start < cut)
    part = tmp_path / "part.mcap"
    part.write_bytes(data[:cut])
    rec = read_recording(part)
    assert not rec.finalised and "not finalised" in rec.note
    n = rec.message_count
    assert n % 7 == 0 and whole * 7 <= n <= started * 7
    assert _stream_count(data[:cut]) == n
    assert [json.loads(m.data)["seq"] for m in rec.iter_raw()] == list(range(n))
    assert rec.sim_end_s == pytest.approx((n - 1) / 100)


def test_a_cut_inside_a_chunk_loses_that_chunk_only(
    chunked: tuple[bytes, list[tuple[int, int]]], tmp_path: Path
) -> None:
    data, spans = chunked
    for k, (start, end) in enumerate(spans):
        for cut, want in ((start + 1, k * 7), (end, (k + 1) * 7))[k == 0:]:
            part = tmp_path / f"part{k}-{cut}.mcap"
            part.write_bytes(data[:cut])
            assert read_recording(part).message_count == want, (k, cut)
            assert _stream_count(data[:cut]) == want


def test_messages_reach_the_file_within_flush_s(tmp_path: Path) -> None:
    """A writer that is idle (nothing arrives) still flushes when asked (maybe_flush), and
    a chunk never holds a message older than flush_s."""
    path = tmp_path / "run.mcap"
    w = RecordingWriter(path, run=RUN, chunk_size=1 << 30, flush_s=0.05)
    w.write_sample(KEYS.truth(), _truth(0), 1, 0.0)
    assert not w.maybe_flush()  # younger than flush_s
    assert _stream_count(w.part.read_bytes()) == 0
    deadline = time.monotonic() + 5.0
    while not w.maybe_flush():
        assert time.monotonic() < deadline, "maybe_flush never flushed"
        time.sleep(0.01)
    assert _stream_count(w.part.read_bytes()) == 1
    assert not w.maybe_flush()  # nothing pending
    w.close_unfinished()

    every = tmp_path / "every.mcap"
    w0 = RecordingWriter(every, run=RUN, chunk_size=1 << 30, flush_s=0.0)
    for i in range(5):
        w0.write_sample(KEYS.truth(), _truth(i), 1 + i, i / 100)
        assert _stream_count(w0.part.read_bytes()) == i + 1
    w0.finish()
    assert read_recording(every).finalised


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_flush_s_must_be_finite_and_non_negative(tmp_path: Path, bad: float) -> None:
    with pytest.raises(RecordingError, match="flush_s"):
        RecordingWriter(tmp_path / "x.mcap", run=RUN, flush_s=bad)
    with pytest.raises(ConfigError, match="--flush"):
        check_settings(flush=bad)


def test_progress_file_round_trip_and_order(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    assert read_progress(path) is None
    pf = ProgressFile(path, period_s=3600.0)
    pf.update("recording", 10, 1.5)
    p1 = read_progress(path)
    assert p1 is not None and (p1.state, p1.written, p1.stamp_s, p1.pid) == (
        "recording", 10, 1.5, os.getpid())
    pf.update("recording", 20, 2.0)  # throttled: same state within the period
    assert read_progress(path) == p1
    pf.update("stopping", 20, float("nan"))  # a new state is written at once
    p2 = read_progress(path)
    assert p2 is not None and p2.state == "stopping" and p2.stamp_s is None
    assert p2.advanced_since(p1) and p1.advanced_since(None) and not p1.advanced_since(p2)
    assert not list(tmp_path.glob("*.tmp"))
    path.write_text('{"state": "bogus", "pid": 1, "written": 0, "wall_s": 0}')
    assert read_progress(path) is None
    path.write_text("{not json")
    assert read_progress(path) is None


def test_only_the_lowering_thread_is_idle_and_raise_restores_it() -> None:
    """In a fresh process (the test process keeps its own): a thread that lowers itself
    (the writer) is SCHED_IDLE, the main thread stays SCHED_OTHER, and raise_priority puts
    every thread back (or says it was refused)."""
    code = (
        "import os, threading\n"
        "from recorder.priority import lower_priority, raise_priority\n"
        "go, done, got = threading.Event(), threading.Event(), []\n"
        "def writer():\n"
        "    got.append(lower_priority('idle', 0)); go.set(); done.wait(30)\n"
        "    got.append(os.sched_getscheduler(0) == os.SCHED_OTHER)\n"
        "t = threading.Thread(target=writer); t.start(); go.wait(30)\n"
        "print(got[0], os.sched_getscheduler(0) == os.SCHED_OTHER)\n"
        "print(raise_priority().split()[0]); done.set(); t.join(); print(got[1])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True, cwd=ROOT).stdout.split()
    assert out[:2] == ["idle", "True"]
    if out[2] == "normal":  # privileged (or RLIMIT_NICE allows it)
        assert out[3] == "True"
    else:  # unprivileged: refused, and said so
        assert out[2] == "refused"


def _fake_recorder(tmp_path: Path, script: str) -> tuple[Children, Child]:
    """A Children with one 'recorder' child running `script` (python -c), which writes the
    progress file given as argv[1]."""
    ch = Children(tmp_path / "logs")
    ch.logs.mkdir(parents=True)
    child = Child("recorder", "recorder", [sys.executable, "-c", script,
                                           str(ch.progress_path)], ch.logs / "recorder.log")
    ch._by_name["recorder"] = child
    ch.launch()
    deadline = time.monotonic() + 30.0
    while read_progress(ch.progress_path) is None:  # the interpreter starts slowly on 2 cores
        assert time.monotonic() < deadline and child.running(), "no progress file"
        time.sleep(0.02)
    return ch, child


_PROGRESS = (
    "import sys, time\n"
    "from recorder.progress import ProgressFile\n"
    "pf = ProgressFile(sys.argv[1], period_s=0.0)\n"
)


def test_reap_waits_for_a_recorder_that_keeps_writing(tmp_path: Path) -> None:
    """A recorder whose progress advances for longer than the stall limit is not cut off;
    it is reaped once its file is finalised, with exit code 0."""
    script = _PROGRESS + (
        "import signal; signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "for i in range(30): pf.update('stopping', i, i / 10); time.sleep(0.1)\n"
        "pf.update('finalised', 30, 3.0)\n"
    )
    ch, child = _fake_recorder(tmp_path, script)
    t0 = time.monotonic()
    assert ch.wait_recorder(child, stall_s=1.0) == "finished"
    assert time.monotonic() - t0 > 2.0  # longer than the stall limit: it kept advancing
    ch.reap()
    assert child.exit_code == 0


def test_reap_gives_up_on_a_recorder_that_stalls(tmp_path: Path) -> None:
    script = _PROGRESS + "pf.update('stopping', 5, 0.5)\ntime.sleep(120)\n"
    ch, child = _fake_recorder(tmp_path, script)
    t0 = time.monotonic()
    assert ch.wait_recorder(child, stall_s=0.5) == "stalled"
    assert time.monotonic() - t0 < 10.0
    got = read_progress(ch.progress_path)
    assert isinstance(got, RecorderProgress) and got.written == 5
    ch.reap()  # SIGTERM ends the sleeping script
    assert child.exit_code is not None and child.exit_code != 0
