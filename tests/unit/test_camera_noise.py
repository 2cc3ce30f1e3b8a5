"""Camera noise: statistics, wrapping, determinism, schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera_sim.noise import NoiseInputError, camera_rng, noisy_pose, noisy_poses
from camera_sim.process import camera_schedule
from fleet.errors import ConfigError


def test_statistics_match_configured_std() -> None:
    rng = camera_rng(7)
    pose = np.array([1.0, -2.0, 0.3])
    samples = np.array([noisy_pose(pose, rng, 0.01, 0.05) for _ in range(20000)])
    err = samples - pose
    # Standard error of a std estimate from n samples is about std / sqrt(2n) (0.5 %).
    assert np.std(err[:, 0]) == pytest.approx(0.01, rel=0.03)
    assert np.std(err[:, 1]) == pytest.approx(0.01, rel=0.03)
    assert np.std(err[:, 2]) == pytest.approx(0.05, rel=0.03)
    assert abs(np.mean(err[:, 0])) < 4 * 0.01 / math.sqrt(20000)
    # x and y noise are independent
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.03


def test_heading_wrapped_half_open() -> None:
    rng = camera_rng(1)
    out = np.array([noisy_pose(np.array([0.0, 0.0, math.pi]), rng, 0.0, 0.3) for _ in range(500)])
    assert (out[:, 2] > -math.pi).all() and (out[:, 2] <= math.pi).all()
    assert (out[:, 2] < 0).any()  # some crossed the seam and were wrapped
    exact = noisy_pose(np.array([0.0, 0.0, -math.pi]), rng, 0.0, 0.0)
    assert exact[2] == math.pi


def test_deterministic_and_seed_dependent() -> None:
    pose = np.array([0.5, 0.5, 0.0])
    a = noisy_pose(pose, camera_rng(3), 0.1, 0.1)
    b = noisy_pose(pose, camera_rng(3), 0.1, 0.1)
    c = noisy_pose(pose, camera_rng(4), 0.1, 0.1)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_batch_draws_equal_per_robot_draws_in_order() -> None:
    poses = np.arange(12, dtype=float).reshape(4, 3) / 10
    r1, r2 = camera_rng(9), camera_rng(9)
    batch = noisy_poses(poses, r1, 0.02, 0.04)
    single = np.array([noisy_pose(p, r2, 0.02, 0.04) for p in poses])
    np.testing.assert_allclose(batch, single, atol=1e-15)


def test_zero_noise_still_consumes_the_stream() -> None:
    r1, r2 = camera_rng(5), camera_rng(5)
    noisy_pose(np.zeros(3), r1, 0.0, 0.0)
    r2.standard_normal(3)
    assert r1.standard_normal() == r2.standard_normal()


def test_input_not_mutated_and_validation() -> None:
    pose = np.array([1.0, 2.0, 3.0])
    noisy_pose(pose, camera_rng(0), 0.1, 0.1)
    np.testing.assert_array_equal(pose, [1.0, 2.0, 3.0])
    with pytest.raises(NoiseInputError):
        noisy_pose(pose, camera_rng(0), -1.0, 0.1)
    with pytest.raises(NoiseInputError):
        noisy_pose(np.zeros(2), camera_rng(0), 0.1, 0.1)


def test_camera_schedule() -> None:
    assert camera_schedule(100.0, 20.0, 0.0) == (5, 0)
    assert camera_schedule(100.0, 20.0, 0.12) == (5, 2)  # 2.4 images -> 2
    with pytest.raises(ConfigError):
        camera_schedule(100.0, 30.0, 0.0)
