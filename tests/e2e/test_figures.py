"""Figures and report.md of a real short run, and the same numbers and figures rebuilt from
its run.mcap alone (`orchestrator.py report`)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from analysis.report_md import write_outputs
from fleet.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e
FIGURES = ("trajectories.png", "distances.png", "h.png", "communication.png")


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    w, h = struct.unpack(">II", data[16:24])
    return int(w), int(h)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), *args],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fig") / "run"
    p = _cli("run", str(ROOT / "scenarios" / "paper_s2.toml"), "--set", "duration_s=3",
             "--out", str(out), "--no-progress")
    assert p.returncode in (0, 4), p.stdout + p.stderr
    return out


def test_every_run_gets_figures_and_report_md(run_dir: Path) -> None:
    for name in FIGURES:
        w, h = _png_size(run_dir / name)
        assert 400 < w < 2000 and 250 < h < 2000, (name, w, h)
    md = (run_dir / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in md
    report = json.loads((run_dir / "report.json").read_text())
    assert f"{report['communication']['inter_group']['per_control_step']:.2f}" in md
    assert "min h group" in md


def test_report_rebuilt_from_the_recording_alone(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "rebuilt"
    p = _cli("report", str(run_dir / "run.mcap"), "--out", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    orig = json.loads((run_dir / "report.json").read_text())
    new = json.loads((out / "report.json").read_text())
    assert new["safety"] == orig["safety"]  # same truth, same substeps, same monitor
    assert new["goal"] == orig["goal"]
    assert new["sim_time_s"] == orig["sim_time_s"]
    # publications are all in the recording; the orchestrator's own receptions are not
    for cat, c in orig["communication"]["by_category"].items():
        if cat == "shutdown":
            # the orchestrator's acknowledgements of final metrics (fleet/runtime.py) follow
            # the recorder's finalisation, so the recording may hold fewer of them
            rebuilt = new["communication"]["by_category"].get(cat, {}).get("messages", 0)
            assert rebuilt <= c["messages"], (rebuilt, c)
            continue
        if "messages" in c:
            assert new["communication"]["by_category"][cat]["messages"] == c["messages"], cat
            assert new["communication"]["by_category"][cat]["bytes"] == c["bytes"], cat
    assert new["communication"]["inter_group"] == orig["communication"]["inter_group"]
    assert new["qp"]["solves"] == orig["qp"]["solves"]
    for name in FIGURES:
        _png_size(out / name)
    assert (out / "report.md").exists()
    # refusing to overwrite the run's own report
    again = _cli("report", str(run_dir / "run.mcap"), "--out", str(run_dir))
    assert again.returncode == 2 and again.stderr.startswith("error: --out")


def test_inspect_summarises_the_recording(run_dir: Path) -> None:
    p = _cli("inspect", str(run_dir / "run.mcap"))
    assert p.returncode == 0, p.stderr
    assert "finalised:  yes" in p.stdout and "leader_ellipse" in p.stdout


def test_fault_windows_are_shaded_and_a_broken_figure_keeps_the_report(
    run_dir: Path, tmp_path: Path
) -> None:
    sc = load_scenario(str(ROOT / "scenarios" / "paper_s2.toml"), ["duration_s=3"])
    report: dict[str, Any] = json.loads((run_dir / "report.json").read_text())
    report["faults"] = {"windows": [{"kind": "link_outage", "start_s": 1.0, "end_s": 2.0}]}
    t = np.linspace(0.0, 3.0, 31)
    n = len(sc.robot_ids())
    series = {
        "t": t, "edge_names": ["a1-a2", "b1-b2"], "edge_distance": np.full((31, 2), 0.5),
        "robot_h": {"formation": np.full((31, n), 0.04), "group": np.full((31, n), 1.0),
                    "obstacle": np.full((31, n), np.nan), "boundary": np.full((31, n), 0.5)},
    }
    poses = np.zeros((31, n, 3))
    written = write_outputs(tmp_path, sc, report, series, (t, poses))
    assert {p.name for p in written} == {*FIGURES, "report.md"}
    assert "link_outage" in (tmp_path / "report.md").read_text()
    # a series that cannot be drawn: a warning in report.md, nothing raised
    broken = dict(series, edge_distance=np.zeros((3, 7)))
    out2 = tmp_path / "broken"
    out2.mkdir()
    written2 = write_outputs(out2, sc, report, broken, (t, poses))
    assert [p.name for p in written2] == ["report.md"]
    assert "figures could not be drawn" in (out2 / "report.md").read_text()
