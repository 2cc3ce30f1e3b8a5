"""fleet.runtime.run_cli: every bad argument is one line on stderr and exit 2 (never a
traceback), a FleetError from main is one line and its exit code, good arguments reach
main as a ProcessConfig. In process, with a stand-in main (no Zenoh)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.errors import ConfigError, FleetError, ScenarioError, TransportError
from fleet.net import ZenohEndpoints
from fleet.runtime import ProcessConfig, run_cli
from fleet.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
BASE = ["--run", "x", "--scenario-json", "/nonexistent/s.json"]


class Recorded:
    """A stand-in `main` that records the config it was given and returns `code`."""

    def __init__(self, code: int = 0, error: FleetError | None = None) -> None:
        self.code = code
        self.error = error
        self.configs: list[ProcessConfig] = []

    def __call__(self, config: ProcessConfig) -> int:
        self.configs.append(config)
        if self.error is not None:
            raise self.error
        return self.code


def _one_error_line(err: str, prog: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: ")
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        ([], ("--run", "--scenario-json")),
        (["--run", "x"], ("--scenario-json",)),
        ([*BASE, "--no-such-option"], ("--no-such-option",)),
        ([*BASE, "--mode", "fast"], ("--mode", "fast")),
        ([*BASE, "--rate-factor", "quick"], ("--rate-factor", "quick")),
        ([*BASE, "--rate-factor", "0"], ("--rate-factor", "> 0")),
        ([*BASE, "--rate-factor", "-2"], ("--rate-factor", "-2")),
        ([*BASE, "--rate-factor", "nan"], ("--rate-factor", "nan")),
        ([*BASE, "--lockstep-timeout", "0"], ("--lockstep-timeout", "> 0")),
        ([*BASE, "--lockstep-timeout", "inf"], ("--lockstep-timeout", "inf")),
        ([*BASE, "--zenoh-mode", "mesh"], ("--zenoh-mode", "mesh")),
        ([*BASE, "--log-level", "loud"], ("--log-level", "LOUD")),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(
    argv: list[str], names: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    main = Recorded()
    assert run_cli("proc", main, argv) == 2
    line = _one_error_line(capsys.readouterr().err, "proc")
    for name in names:
        assert name in line
    assert main.configs == []


def test_with_ident_requires_id(capsys: pytest.CaptureFixture[str]) -> None:
    main = Recorded()
    assert run_cli("agents", main, BASE, with_ident=True) == 2
    assert "--id" in _one_error_line(capsys.readouterr().err, "agents")


def test_good_arguments_reach_main_as_a_process_config(
    capsys: pytest.CaptureFixture[str],
) -> None:
    main = Recorded(code=7)
    argv = [*BASE, "--id", "r2", "--mode", "realtime", "--rate-factor", "2.5",
            "--lockstep-timeout", "3", "--connect", "tcp/127.0.0.1:1", "--connect",
            "tcp/127.0.0.1:2", "--log-level", "error"]
    assert run_cli("agents", main, argv, with_ident=True) == 7
    (cfg,) = main.configs
    assert (cfg.run, cfg.scenario_json, cfg.ident) == ("x", "/nonexistent/s.json", "r2")
    assert (cfg.mode, cfg.rate_factor, cfg.lockstep_timeout_s) == ("realtime", 2.5, 3.0)
    assert cfg.endpoints.mode == "client"
    assert cfg.endpoints.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    ("error", "code"),
    [
        (ConfigError("bad value"), 2),
        (ScenarioError("field x: rule y\n  second line of the validation error"), 2),
        (TransportError("cannot open a Zenoh client session"), 5),
    ],
)
def test_a_fleet_error_from_main_is_one_line_and_its_exit_code(
    error: FleetError, code: int, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_cli("proc", Recorded(error=error), BASE) == code
    line = _one_error_line(capsys.readouterr().err, "proc")
    assert str(error).splitlines()[0] in line


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert run_cli("proc", Recorded(), ["--help"]) == 0
    out = capsys.readouterr().out
    assert "--log-level" in out and "--scenario-json" in out


def _config(path: Path, ident: str | None = None) -> ProcessConfig:
    return ProcessConfig(run="x", scenario_json=str(path), endpoints=ZenohEndpoints(),
                         ident=ident)


def test_load_scenario_errors_name_the_file_and_the_robot(tmp_path: Path) -> None:
    missing = tmp_path / "missing.json"
    with pytest.raises(ConfigError, match=r"missing\.json"):
        _config(missing).load_scenario()
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    with pytest.raises(FleetError, match=r"garbage\.json") as exc:
        _config(garbage).load_scenario()
    assert exc.value.exit_code == 2
    good = tmp_path / "s1.json"
    good.write_text(load_scenario(ROOT / "scenarios" / "paper_s1.toml").model_dump_json())
    assert _config(good, "r1").load_scenario().robot_ids() == ["r1", "r2", "r3", "r4"]
    with pytest.raises(ConfigError, match=r"--id nope: no such robot .*r1, r2, r3, r4"):
        _config(good, "nope").load_scenario()
