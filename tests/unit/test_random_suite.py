"""`suite --random K`: seeded random scenarios, solvable by construction. Every scenario
validates, its channels are free (checked here with this file's own geometry, not the
generator's), starts and goals lie in their discs and off the other channels, the same seed
writes the same files, and the suite refuses contradictory options."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError, ScenarioError
from fleet.geometry import lookahead_points
from fleet.scenario import load_scenario, scenario_from_data
from fleet.scenario.random_suite import (
    NOISE_LEVELS,
    Channel,
    random_scenario,
    random_suite,
    write_random_suite,
)
from orchestration.suite import SuiteConfig, _check

BODY_MARGIN = 0.17  # [m] per robot, the channel's rule


def _channel_samples(c: Channel, step: float = 0.03) -> np.ndarray:
    """Points (m, 2) [m] filling the channel: along the polyline every `step`, and at each
    such point a disc of radius half_width (rings every `step`, 48 directions)."""
    axis = []
    for a, b in itertools.pairwise(c.points):
        n = max(2, math.ceil(np.linalg.norm(b - a) / step) + 1)
        axis.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    centre = np.vstack(axis)
    ang = np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False)
    rings = [np.zeros((1, 2))] + [
        r * np.column_stack([np.cos(ang), np.sin(ang)])
        for r in np.arange(step, c.half_width + 1e-9, step)] + [
        c.half_width * np.column_stack([np.cos(ang), np.sin(ang)])]
    disc = np.vstack(rings)
    return (centre[:, None, :] + disc[None, :, :]).reshape(-1, 2)


def _inside(p: np.ndarray, ob: dict[str, Any]) -> np.ndarray:
    """Points p (m, 2) strictly inside the obstacle as written (its implicit function)."""
    d = p - np.asarray(ob["centre"])
    if ob["shape"] == "circle":
        return np.asarray((d ** 2).sum(axis=1) < ob["radius"] ** 2)
    th = ob.get("theta", 0.0)
    u = d[:, 0] * math.cos(th) + d[:, 1] * math.sin(th)
    v = -d[:, 0] * math.sin(th) + d[:, 1] * math.cos(th)
    return np.asarray((u / ob["a"]) ** 2 + (v / ob["b"]) ** 2 < 1.0)


def _seg_dist(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of points p (m, 2) to the polyline (k, 2): nearest point of each segment."""
    best = []
    for a, b in itertools.pairwise(line):
        s = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        best.append(np.linalg.norm(p - a - s[:, None] * (b - a), axis=1))
    return np.asarray(np.min(best, axis=0))


def _check_solvable(data: dict[str, Any], channels: list[Channel]) -> None:
    sc = scenario_from_data(data)  # validates: placement, rigidity, ellipses, field
    assert [c.group for c in channels] == [g.id for g in sc.groups]
    (x0, x1), (y0, y1) = sc.field.x, sc.field.y
    m = sc.field.margin_m
    for g, c in zip(sc.groups, channels, strict=True):
        pts = _channel_samples(c)
        for ob in data["obstacles"]:
            assert not _inside(pts, ob).any(), (g.id, ob)
        assert (pts[:, 0] >= x0 + m).all() and (pts[:, 0] <= x1 - m).all()
        assert (pts[:, 1] >= y0 + m).all() and (pts[:, 1] <= y1 - m).all()
        # the start and goal shapes (look-ahead points) sit in the channel's end discs
        start = lookahead_points(np.array([r.start for r in g.robots]), sc.robot.lookahead_m)
        goal = np.array([r.goal for r in g.robots])
        for shape, end in ((start, c.points[0]), (goal, c.points[-1])):
            assert np.linalg.norm(shape - end, axis=1).max() <= c.half_width - BODY_MARGIN + 1e-5
        # and off every other group's channel (so the groups can go one after the other)
        for h in channels:
            if h is not c:
                ends = c.points[[0, -1]]
                assert (_seg_dist(ends, h.points) >= c.half_width + h.half_width - 1e-6).all()


def test_written_files_load_validate_and_are_solvable(tmp_path: Path) -> None:
    seed = 7
    paths = write_random_suite(2, seed, tmp_path)
    assert [p.name for p in paths] == [f"random_{seed}_{i:03d}.toml" for i in range(2)]
    for p, (data, channels) in zip(paths, random_suite(2, seed), strict=True):
        sc = load_scenario(str(p))
        assert sc.name == p.stem and p.read_text().startswith("# Random scenario")
        sizes = [len(g.robots) for g in sc.groups]
        assert min(sizes) >= 2 and max(sizes) <= 8
        assert (sc.noise.position_std_m, sc.noise.heading_std_rad) in NOISE_LEVELS
        # the duration allows every trip twice at the speed limit
        assert sc.duration_s >= 2.0 * max(c.length() for c in channels) / 0.1
        _check_solvable(data, channels)


def test_the_same_seed_writes_the_same_files_and_another_seed_others(tmp_path: Path) -> None:
    a = write_random_suite(1, 5, tmp_path / "a")
    b = write_random_suite(2, 5, tmp_path / "b")  # a larger K starts with the same files
    c = write_random_suite(1, 6, tmp_path / "c")
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b[:1]]
    assert all(p.read_bytes() != q.read_bytes() for p, q in zip(a, c, strict=True))


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_any_seed_gives_a_solvable_scenario(seed: int) -> None:
    data, channels = random_scenario(np.random.default_rng(seed), "r")
    _check_solvable(data, channels)


def test_a_free_channel_check_that_can_fail() -> None:
    """The test's own geometry sees an obstacle put into a channel."""
    _, channels = random_scenario(np.random.default_rng(3), "r")
    c = channels[0]
    mid = c.points[1] + [0.0, 0.9 * c.half_width]
    bad = {"shape": "circle", "centre": [float(mid[0]), float(mid[1])], "radius": 0.05}
    assert _inside(_channel_samples(c), bad).any()


def test_bad_options_are_refused() -> None:
    with pytest.raises(ScenarioError, match="--random = 0"):
        random_suite(0, 1)
    with pytest.raises(ConfigError, match="--random = 0"):
        _check(SuiteConfig(random=0))
    with pytest.raises(ConfigError, match="give one or the other"):
        _check(SuiteConfig(random=3, directory="scenarios/suite"))
    with pytest.raises(ConfigError, match="--seed = -1"):
        _check(SuiteConfig(random=3, random_seed=-1))
