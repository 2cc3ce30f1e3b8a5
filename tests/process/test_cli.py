"""The real command lines (`python -m plant_sim`, `camera_sim`, `recorder`, `agents`): a bad
argument or input is one line on stderr and its exit code, never a traceback. Each case
starts one OS process; none gets as far as opening a Zenoh session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.scenario import load_scenario

pytestmark = [pytest.mark.process, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[2]
# Never reached: every case fails before a session is opened.
CONNECT = ["--connect", "tcp/127.0.0.1:1"]


def _run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60, check=False)


def _one_line(p: subprocess.CompletedProcess[str], code: int, *names: str) -> None:
    assert p.returncode == code, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr
    for name in names:
        assert name in lines[0], lines[0]


@pytest.fixture(scope="module")
def scenario_json(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "s1.json"
    path.write_text(load_scenario(ROOT / "scenarios" / "paper_s1.toml").model_dump_json())
    return path


@pytest.mark.parametrize("module", ["plant_sim", "camera_sim"])
def test_process_clis_reject_bad_input_in_one_line(module: str, tmp_path: Path,
                                                    scenario_json: Path) -> None:
    _one_line(_run(module, "--run", "x", "--scenario-json", "/nonexistent", *CONNECT), 2,
              f"{module}: ", "/nonexistent")
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    _one_line(_run(module, "--run", "x", "--scenario-json", str(garbage), *CONNECT), 2,
              "garbage.json")
    _one_line(_run(module, "--run", "x", "--scenario-json", str(scenario_json),
                   "--rate-factor", "0", *CONNECT), 2, "--rate-factor")
    _one_line(_run(module, "--scenario-json", str(scenario_json)), 2, "--run")
    _one_line(_run(module, "--run", "x", "--scenario-json", str(scenario_json), "--bogus"),
              2, "--bogus")


def test_recorder_cli_rejects_bad_input_in_one_line(tmp_path: Path,
                                                     scenario_json: Path) -> None:
    out = str(tmp_path / "rec")
    _one_line(_run("recorder", "--run", "x", "--scenario-json", "/nonexistent", "--out", out,
                   *CONNECT), 2, "recorder: ", "/nonexistent")
    _one_line(_run("recorder", "--run", "x", "--scenario-json", str(scenario_json),
                   "--out", out, "--scene-hz", "-1", *CONNECT), 2, "--scene-hz")
    _one_line(_run("recorder", "--run", "x", "--scenario-json", str(scenario_json),
                   "--intake", "bogus"), 2, "--intake", "bogus")
    _one_line(_run("recorder", "--run", "x", "--scenario-json", str(scenario_json),
                   "--rate-factor", "0", "--out", out, *CONNECT), 2, "--rate-factor")
    assert not Path(out).exists()


def test_robot_with_an_unknown_id_is_one_line(scenario_json: Path) -> None:
    _one_line(_run("agents", "--run", "x", "--scenario-json", str(scenario_json),
                   "--id", "nope", *CONNECT), 2, "nope")
