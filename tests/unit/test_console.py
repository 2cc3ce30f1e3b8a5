"""Console output for people (issue 21): numbers rounded with units, never `None`, one line
per run, the worst exit code of several runs, the progress line in simulated time, and the
command line's global options (`--log-level`, `--version`) before or after the command."""

from __future__ import annotations

import io
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from analysis.fmt import num, secs, size
from analysis.report import Observations, Outcome, RunInfo, WallTimes, build_report
from analysis.report_model import Report
from analysis.safety import SafetyMonitor
from fleet.scenario import Scenario, load_scenario
from fleet.wire.messages import ProcessMetrics, Truth
from orchestration.console import EXIT_ORDER, run_line, start_line, summary, worst_exit
from orchestration.progress import BAR, Progress
from orchestration.runner import exit_status
from orchestrator import _parser

ROOT = Path(__file__).resolve().parents[2]
# a float printed with all its digits, as `0.048969168179435536` was
RAW_FLOAT = re.compile(r"\d\.\d{6,}")


@pytest.fixture(scope="module")
def s1() -> Scenario:
    return load_scenario(ROOT / "scenarios" / "paper_s1.toml")


@pytest.fixture(scope="module")
def s2() -> Scenario:
    return load_scenario(ROOT / "scenarios" / "paper_s2.toml")


def _starts(sc: Scenario) -> list[tuple[float, float, float]]:
    return [tuple(r.start) for g in sc.groups for r in g.robots]  # type: ignore[misc]


def _report(sc: Scenario, truth: bool, **outcome: Any) -> Report:
    """A report built by the real report code from the scenario's start poses (truth) or
    from nothing at all (no ground truth received)."""
    monitor = SafetyMonitor(sc)
    sample = monitor.update_many([1.0], [_starts(sc)]) if truth else None
    plant = ProcessMetrics(seq=0, stamp=1.0, sender="plant", name="plant", role="plant",
                           pid=2, traffic=[], counters={},
                           extra={"goal": {"reached": False, "time_s": None,
                                           "final_max_error_m": None}})
    seen = Observations(monitor=monitor, metrics={"plant": plant}, final=None,
                        last_truth=None, last_sample=sample)
    report = build_report(sc, RunInfo("r-1", "lockstep", 1.0), seen,
                          WallTimes(wall_time_s=1.23456789, budget_s=2.0), Outcome(**outcome))
    report.exit = exit_status(report)
    return report


def test_numbers_are_rounded_with_units() -> None:
    assert num(0.048969168179435536, "m") == "0.049 m"
    assert num(220.08, "us") == "220 us"
    assert num(2436782) == "2436782" and num(1234.5, "s") == "1234 s"
    assert num(0.0164, "m^2") == "0.0164 m^2" and num(-0.288) == "-0.288"
    assert num(3.2e-6, "m") == "3.20e-06 m"
    assert num(None, "m") == "-" and num(float("nan")) == "-"
    assert num(None, none="none") == "none"
    assert secs(33.6) == "33.6 s" and secs(31.55) == "31.55 s" and secs(120.0) == "120 s"
    assert secs(None) == "-"
    assert size(2436782) == "2.44 MB" and size(999) == "999 B" and size(1500) == "1.5 kB"


@pytest.mark.parametrize("truth", [True, False])
def test_the_summary_has_units_and_no_none(s1: Scenario, s2: Scenario, truth: bool) -> None:
    for sc in (s1, s2):
        text = "\n".join(summary(_report(sc, truth), sc, Path("/tmp/x"), figures=False))
        assert "None" not in text and "nan" not in text
        assert not RAW_FLOAT.search(text), text
        assert re.search(r"in 1\.2\d s of wall time", text), text
        assert "exit 4: goal not reached" in text
    one = "\n".join(summary(_report(s1, True), s1, Path("/tmp/x")))
    assert "other groups - (one group)" in one and "obstacle 0." in one and "m^2" in one
    two = "\n".join(summary(_report(s2, True), s2, Path("/tmp/x")))
    assert "obstacle - (no obstacles)" in two and "(no unit)" in two
    none = "\n".join(summary(_report(s1, False), s1, Path("/tmp/x")))
    assert "formation - (no ground truth)" in none


def test_one_line_per_run_says_what_became_of_it(s1: Scenario) -> None:
    line = run_line("leaders", _report(s1, True), 4)
    assert line.startswith("leaders: exit 4, goal not reached by 0 s (final max error ")
    assert "no violation" in line and "None" not in line
    failed = _report(s1, True, failure="robot-r2 died: killed by SIGKILL")
    assert run_line("x", failed, 5) == "x: exit 5, robot-r2 died: killed by SIGKILL"
    assert run_line("x", None, None) == "x: exit -, no report.json"


def test_worst_exit_follows_the_documented_order() -> None:
    assert EXIT_ORDER == (130, 5, 8, 9, 3, 4)
    assert worst_exit([]) == 0 and worst_exit([0, 0]) == 0
    assert worst_exit([0, 4, 3]) == 3
    assert worst_exit([4, 9, 3]) == 9
    assert worst_exit([9, 8]) == 8
    assert worst_exit([8, 5, 130]) == 130
    assert worst_exit([4, None]) == 5  # a run that left no code: its worker failed
    assert worst_exit([8, 2]) == 2 and worst_exit([2, 5]) == 5  # other failures after 5


@given(st.lists(st.sampled_from([0, 2, 3, 4, 5, 6, 8, 9, 130]), min_size=1))
def test_worst_exit_is_one_of_the_codes_and_ignores_order(codes: list[int]) -> None:
    got = worst_exit(codes)
    assert got in codes
    assert worst_exit(list(reversed(codes))) == got
    listed = [c for c in EXIT_ORDER if c in codes]
    if listed and listed[0] in (130, 5):
        assert got == listed[0]
    elif any(c not in (0, *EXIT_ORDER) for c in codes):
        assert got not in (0, *EXIT_ORDER)
    elif listed:
        assert got == listed[0]
    else:
        assert got == 0


def test_start_line_says_what_is_starting(s2: Scenario) -> None:
    line = start_line("s2-abc", s2, "lockstep", 7, Path("runs/s2"))
    assert line == ("run s2-abc: paper_s2, lockstep, 4 robots in 2 groups, 7 fleet "
                    "processes, at most 120 s simulated; files in runs/s2")


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _truth(sc: Scenario, t: float, final: bool = False, reached: bool = False) -> Truth:
    poses = _starts(sc)
    return Truth(seq=1, stamp=t, sender="plant", tick=1, robots=sc.robot_ids(), poses=poses,
                 commands=[(0.0, 0.0)] * len(poses), final=final, goal_reached=reached)


def test_progress_in_a_log_is_a_line_every_period_and_ends_full(s2: Scenario) -> None:
    out, clock = io.StringIO(), _Clock()
    p = Progress(s2, True, stream=out, clock=clock, every_s=10.0)
    sample = SafetyMonitor(s2).update_many([1.0], [_starts(s2)])
    for k in range(100):  # 30 s of wall time, a redraw asked for every 0.3 s
        clock.t = 0.3 * k
        p.show(_truth(s2, 0.5 * k), sample)
    lines = out.getvalue().splitlines()
    assert len(lines) == 3  # at 0, 10.2 and 20.1 s of wall time
    assert lines[0].startswith(f"[{' ' * BAR}]   0.0 of 120 s  at goal: none")
    p.show(_truth(s2, 33.6, final=True, reached=True), sample, force=True)
    p.done()
    last = out.getvalue().splitlines()[-1]
    assert last.startswith(f"[{'#' * BAR}]  33.6 s, goal reached  at goal: g1, g2"), last
    assert "\r" not in out.getvalue()


def test_progress_on_a_terminal_rewrites_one_line(s1: Scenario) -> None:
    out, clock = _Tty(), _Clock()
    p = Progress(s1, True, stream=out, clock=clock)
    sample = SafetyMonitor(s1).update_many([1.0], [_starts(s1)])
    for k in range(5):
        clock.t = 0.25 * k
        p.show(_truth(s1, 30.0 * k), sample)
    p.show(_truth(s1, 120.0, final=True), sample, force=True)
    p.done()
    text = out.getvalue()
    assert text.count("\r") == 6 and text.endswith("\n") and text.count("\n") == 1
    assert "120.0 s, time is up  at goal: none" in text
    assert f"[{'#' * (BAR // 4)}{' ' * (BAR - BAR // 4)}]  30.0 of 120 s" in text


@pytest.mark.parametrize("argv", [
    ["--log-level", "info", "check", "s.toml"],
    ["check", "s.toml", "--log-level", "info"],
    ["check", "--log-level", "INFO", "s.toml"],
])
def test_global_options_go_before_or_after_the_command(argv: list[str]) -> None:
    args = _parser().parse_args(argv)
    assert args.command == "check" and args.scenario == "s.toml"
    assert args.log_level == "INFO"


def test_log_level_defaults_to_warning_wherever_it_is_not_given() -> None:
    assert _parser().parse_args(["run", "s.toml"]).log_level == "WARNING"
    assert _parser().parse_args(["--log-level", "error", "run", "s.toml"]).log_level == "ERROR"


@pytest.mark.parametrize("where", [["--version"], ["run", "--version"]])
def test_version_is_printed(where: list[str]) -> None:
    from importlib.metadata import version

    p = subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), *where],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"formation-fleet {version('formation-fleet')}"


def test_docs_cli_lists_every_command_and_option() -> None:
    """docs/CLI.md's reference has a section per command naming each of its options (a new
    option without documentation fails here)."""
    import argparse

    text = (ROOT / "docs" / "CLI.md").read_text(encoding="utf-8")
    sub = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in sub.choices.items():
        head = f"#### `formation-fleet {name}`"
        assert head in text, head
        section = text.split(head, 1)[1].split("\n#### ", 1)[0]
        for action in command._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt not in ("--help", "--log-level", "--version"):
                    assert f"`{opt}" in section, (name, opt)
    assert "--log-level" in text and "--version" in text
