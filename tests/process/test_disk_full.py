"""Writes that survive a full disk (issue 22, case 3), on a real small tmpfs (root only;
skipped otherwise, with the reason): the publish log allocates its blocks before it maps
them (an error, never SIGBUS), files are written whole or not at all, and a run whose
--out has no space ends with one line and exit 7, nothing left running.

At 65c3a39 a run on a 2 MiB tmpfs had every fleet process killed by SIGBUS, then an ENOSPC
traceback, exit 1 and a 0-byte report.json."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fleet.errors import OutputError
from fleet.files import write_atomic
from fleet.net.publog import LogReader, PublishLog
from recorder.mcap_io import read_recording

ROOT = Path(__file__).resolve().parents[2]


def _tmpfs(path: Path, size: str) -> Iterator[Path]:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


@pytest.fixture
def tiny(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs."""
    yield from _tmpfs(tmp_path / "tiny", "1m")


def _fill(d: Path) -> None:
    """Leave no space on `d`'s file system."""
    fd = os.open(d / "filler", os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        while True:
            os.write(fd, bytes(4096))
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)


def test_a_publish_log_that_cannot_grow_stops_without_sigbus(tiny: Path) -> None:
    log = PublishLog(tiny, "plant", initial_bytes=64 * 1024)
    _fill(tiny)
    for i in range(2000):  # ~ 2 MB: far past the file's first 64 KiB and the disk
        log.append("fleet/r/plant/truth", b"x" * 1000, float(i))
    assert "No space left" in log.error and log.lost > 0
    kept = log.records
    log.close()
    r = LogReader(log.path)
    got = r.read_new()
    r.close()
    assert len(got) == kept > 0 and not r.error  # what it logged is whole and readable


def test_a_publish_log_with_no_space_to_start_is_an_output_error(tiny: Path) -> None:
    _fill(tiny)
    with pytest.raises(OutputError, match="No space left on device"):
        PublishLog(tiny, "robot-a1", initial_bytes=64 * 1024)


def test_an_atomic_write_keeps_the_old_file_when_the_disk_is_full(tiny: Path) -> None:
    target = write_atomic(tiny / "report.json", '{"old": true}')
    _fill(tiny)
    with pytest.raises(OutputError, match=r"report.json: cannot be written: No space left"):
        write_atomic(target, json.dumps({"big": "x" * 200_000}))
    assert json.loads(target.read_text()) == {"old": True}
    assert sorted(p.name for p in tiny.iterdir()) == ["filler", "report.json"]


def test_a_run_with_no_space_for_its_outputs_ends_with_one_line_and_exit_7(
        tmp_path: Path) -> None:
    for d in _tmpfs(tmp_path / "small", "2m"):
        out = d / "run"
        proc = subprocess.run(
            [sys.executable, str(ROOT / "orchestrator.py"), "run",
             str(ROOT / "scenarios/paper_s2.toml"), "--set", "duration_s=20", "--out", str(out),
             "--no-figures", "--no-progress"],
            cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 7, proc.stderr
        assert "Traceback" not in proc.stderr and "SIGBUS" not in proc.stderr
        errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error: ")]
        assert len(errors) == 1 and "No space left on device" in errors[0], proc.stderr
        report = out / "report.json"
        if report.exists():  # whole or absent, never cut
            data = json.loads(report.read_text())
            assert "SIGBUS" not in json.dumps(data["failed_processes"])
        left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
        assert left.stdout.strip() == "", "fleet processes left running"


def test_a_disk_that_fills_mid_run_ends_with_one_line_exit_7_and_the_report_kept(
        tmp_path: Path) -> None:
    """9 MiB: room for the start (7 publish logs of 1 MiB, the scenario, the report's
    reserve) but not for 30 s of paper_s2 (its recording alone passes 2 MiB at ~20 s), so
    the recorder (or a publish log) meets ENOSPC mid-run. Before this test the recorder's
    OutputError was lost: its one line could not be written to its log on the same disk,
    the traceback that followed escaped the zygote's child into the intermediate's
    `finally: os._exit(0)`, and the run printed 'recorder died: exit code 0' and exited 5
    without report.json."""
    for d in _tmpfs(tmp_path / "small", "9m"):
        out = d / "run"
        proc = subprocess.run(
            [sys.executable, str(ROOT / "orchestrator.py"), "run",
             str(ROOT / "scenarios/paper_s2.toml"), "--set", "duration_s=30", "--out",
             str(out), "--no-figures", "--no-progress"],
            cwd=ROOT, capture_output=True, text=True, timeout=400)
        assert proc.returncode == 7, proc.stderr
        assert "Traceback" not in proc.stderr and "SIGBUS" not in proc.stderr
        errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error")]
        assert len(errors) == 1, proc.stderr
        assert "no space left" in errors[0].lower(), errors
        # what could be kept: the report (its room was held from the start), whole
        data = json.loads((out / "report.json").read_text())
        assert data["exit"]["code"] == 7
        assert data["sim_time_s"] > 5.0  # the run went on until the disk filled
        assert data["recording"] is not None and not data["recording"]["complete"]
        assert not (out / ".report.reserve").exists()
        # the recording: finalised under its name, or left as run.mcap.part and said so
        if (out / "run.mcap").exists():
            assert read_recording(out / "run.mcap").finalised
        else:
            assert (out / "run.mcap.part").exists()
            assert data["recording"]["file"].endswith("run.mcap.part")
        left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
        assert left.stdout.strip() == "", "fleet processes left running"
