"""`orchestrator.py inject` against a fleet that is already running (realtime), from
another process, as a user would do it from a second terminal."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.net import free_loopback_port
from tests.e2e.conftest import ROOT, SCENARIOS
from tests.e2e.test_orchestrator import _wait_sim_time

pytestmark = pytest.mark.e2e


def test_inject_applies_a_fault_to_a_running_fleet(tmp_path: Path) -> None:
    port = free_loopback_port()
    out = tmp_path / "run"
    run = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run",
         str(SCENARIOS / "paper_s1.toml"), "--mode", "realtime", "--set", "duration_s=8",
         "--listen", f"tcp/127.0.0.1:{port}", "--run-id", "inject-e2e", "--out", str(out),
         "--no-progress", "--no-figures", "--no-record"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        _wait_sim_time(port, 2.0, out)
        inj = subprocess.run(
            [sys.executable, str(ROOT / "orchestrator.py"), "inject", "--connect",
             f"tcp/127.0.0.1:{port}", "--run", "inject-e2e", "--scenario",
             str(SCENARIOS / "paper_s1.toml"), "--identity", str(out / "zenoh" / "inject.json5"),
             "random_loss:p=0.5,links=all,for=2"],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )
        assert inj.returncode == 0, inj.stderr
        _, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    assert "Traceback" not in stderr
    report = json.loads((out / "report.json").read_text())
    (fault,) = report["faults"]["per_fault"]
    assert fault["kind"] == "random_loss"
    assert fault["considered"] > 100 and fault["loss"]["within_tolerance"] is True
    (window,) = report["faults"]["windows"]
    # the window counts from the moment of injection (>= 2 s), for 2 s
    assert window["start_s"] >= 2.0 and window["end_s"] <= window["start_s"] + 2.0 + 1e-9


def test_inject_without_a_run_is_one_clear_error() -> None:
    port = free_loopback_port()
    p = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "inject", "--connect",
         f"tcp/127.0.0.1:{port}", "--run", "nobody", "random_loss:p=0.5"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert p.returncode != 0 and "Traceback" not in p.stderr and "error" in p.stderr
