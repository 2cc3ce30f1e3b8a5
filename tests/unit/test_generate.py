"""Generated grid scenarios validate with the scenario validator."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fleet.geometry import is_rigid
from fleet.scenario import load_scenario, scenario_from_data
from fleet.scenario.generate import formation, generate_grid_scenario, to_toml, write_scenario_toml


@pytest.mark.parametrize(("c", "n"), [(2, 2), (4, 4), (8, 4), (16, 4)])
def test_family_validates(c: int, n: int) -> None:
    data = generate_grid_scenario(c, n, seed=0)
    before = copy.deepcopy(data)
    s = scenario_from_data(data, f"grid_{c}x{n}")
    assert data == before
    assert len(s.groups) == c and all(len(g.robots) == n for g in s.groups)
    assert len(set(s.robot_ids())) == c * n
    if n == 4:
        assert all(len(g.edges) == 6 for g in s.groups)  # complete rectangle


@pytest.mark.parametrize(("c", "n"), [(1, 1), (3, 3), (3, 5), (2, 6), (5, 7)])
def test_other_sizes_validate(c: int, n: int) -> None:
    scenario_from_data(generate_grid_scenario(c, n, seed=3))


@pytest.mark.parametrize("n", range(2, 12))
def test_formation_rigid(n: int) -> None:
    offsets, edges = formation(n)
    assert len(offsets) == n
    assert np.allclose(np.mean(offsets, axis=0), 0.0)
    assert is_rigid(np.array(offsets), edges)
    if n >= 5:
        assert len(edges) == 2 * n - 3


def test_groups_cross() -> None:
    """Paired groups swap places: each goal centre is (near) the partner's start centre."""
    s = scenario_from_data(generate_grid_scenario(4, 4, seed=1))
    cents = []
    goals = []
    for g in s.groups:
        pts = np.array([s.lookahead_point(r.start) for r in g.robots])
        cents.append(pts.mean(axis=0))
        goals.append(np.mean([r.goal for r in g.robots], axis=0))
    assert np.linalg.norm(goals[0] - cents[1]) < 0.1
    assert np.linalg.norm(goals[1] - cents[0]) < 0.1


def test_seed_changes_jitter_only() -> None:
    a = generate_grid_scenario(4, 4, seed=1)
    b = generate_grid_scenario(4, 4, seed=2)
    assert a["groups"][0]["robots"] == b["groups"][0]["robots"]
    assert a["groups"][0]["goal"] != b["groups"][0]["goal"]
    assert generate_grid_scenario(4, 4, seed=1) == a


def test_toml_writer_round_trip(tmp_path: Path) -> None:
    data = generate_grid_scenario(8, 4, seed=5)
    assert tomllib.loads(to_toml(data)) == data
    p = write_scenario_toml(data, tmp_path / "grid.toml")
    s = load_scenario(p)
    assert s == scenario_from_data(data)
