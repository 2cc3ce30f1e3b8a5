"""Bounds where a number is finite but absurd, and scenario files capped in size and nesting
before they are parsed (issue 22, case 6). At 65c3a39 `duration_s = 1e300` passed `check`,
a 50 MB file was parsed, an endless one read until the kernel killed the process, and 3,000
nested brackets were a RecursionError traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.errors import ScenarioError
from fleet.scenario import load_scenario
from fleet.scenario.load import MAX_NESTING, MAX_SCENARIO_BYTES, nesting_depth

S1 = "scenarios/paper_s1.toml"


@pytest.mark.parametrize(("override", "message"), [
    ("duration_s=1e300", "duration_s = 1e+300: must be <= 86400"),
    ("duration_s=86400.5", "must be <= 86400"),
    ("rates.plant_hz=1e300", "rates.plant_hz = 1e+300: must be <= 10000"),
    ("rates.camera_hz=5000.0", "rates.camera_hz = 5000.0: must be <= 1000"),
    ("rates.control_hz=1e6", "must be <= 1000"),
])
def test_absurd_but_finite_numbers_are_refused_naming_the_bound(override: str,
                                                                message: str) -> None:
    with pytest.raises(ScenarioError, match=message.replace("+", r"\+")):
        load_scenario(S1, [override])


def test_a_day_of_simulated_time_is_allowed() -> None:
    assert load_scenario(S1, ["duration_s=86400"]).duration_s == 86400


def test_a_file_over_the_size_limit_is_refused_before_parsing(tmp_path: Path) -> None:
    big = tmp_path / "big.toml"
    big.write_bytes(b"# c\n" * (MAX_SCENARIO_BYTES // 4 + 1))
    with pytest.raises(ScenarioError, match="larger than 1048576 bytes"):
        load_scenario(big)
    with pytest.raises(ScenarioError, match="larger than 1048576 bytes"):
        load_scenario("/dev/zero")  # endless: read no further than the limit


def test_deep_nesting_is_refused_in_a_file_and_in_a_set_value(tmp_path: Path) -> None:
    deep = "[" * 3000 + "]" * 3000
    f = tmp_path / "deep.toml"
    f.write_text(f'name = "x"\nv = {deep}\n')
    want = f"nested 3000 levels deep: must be at most {MAX_NESTING}"
    with pytest.raises(ScenarioError, match=want):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="--set value"):
        load_scenario(S1, [f"duration_s={deep}"])


def test_brackets_in_strings_and_comments_do_not_count() -> None:
    text = 'a = "[[[[{{{{" # [[[[[[\nb = \'[[[[\'\nc = """\n[[[[[[\n"""\nd = [[1], [2]]\n[t]\n'
    assert nesting_depth(text) == 2
    for p in sorted(Path("scenarios").rglob("*.toml")):
        assert nesting_depth(p.read_text()) <= 2, p
