"""Camera measurement noise (pure numpy).

A measurement of a wheel-centre pose [x m, y m, phi rad] (world frame) adds independent
zero-mean Gaussian noise to x, y (std position_std_m) and phi (std heading_std_rad).
Arguments it cannot use raise NoiseInputError (a ValueError; the camera process maps it to
its exit code).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.geometry import wrap_angles

# Stream id mixed with the scenario seed for the camera's RNG, so that the camera's draws are
# independent of any other seeded stream of a run (e.g. faults) and fixed across versions.
CAMERA_STREAM_ID = 0xCA3E


class NoiseInputError(ValueError):
    """A noise standard deviation is negative or a pose array has the wrong shape; the
    message names the argument and the value."""


def camera_rng(seed: int) -> np.random.Generator:
    """The camera's deterministic generator for scenario seed `seed`."""
    return np.random.default_rng([seed, CAMERA_STREAM_ID])


def _check_stds(position_std_m: float, heading_std_rad: float) -> None:
    if position_std_m < 0 or heading_std_rad < 0:
        raise NoiseInputError(
            f"noise std must be >= 0: position {position_std_m} m, heading {heading_std_rad} rad"
        )


def noisy_pose(
    pose: ArrayLike,
    rng: np.random.Generator,
    position_std_m: float,
    heading_std_rad: float,
) -> NDArray[np.float64]:
    """One noisy measurement (3,) [x m, y m, phi rad] of `pose` (3,), heading in (-pi, pi].

    Always draws exactly three normals (x, y, phi order) even when a std is 0, so the RNG
    stream (hence every later measurement) does not depend on which noise is switched on.
    The same numbers as row 0 of `noisy_poses` of the (1, 3) pose."""
    _check_stds(position_std_m, heading_std_rad)
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,):
        raise NoiseInputError(f"pose must have shape (3,) [x, y, phi], got {p.shape}")
    return noisy_poses(p[np.newaxis, :], rng, position_std_m, heading_std_rad)[0]


def noisy_poses(
    poses: ArrayLike,
    rng: np.random.Generator,
    position_std_m: float,
    heading_std_rad: float,
) -> NDArray[np.float64]:
    """Noisy measurements (N, 3) [x m, y m, phi rad] of poses (N, 3), robot by robot in row
    order, headings wrapped into (-pi, pi]; a new array.

    One (N, 3) block of standard normals, row-major: x, y, phi of robot 0, then robot 1, ...
    (the same draws, in the same order, as `noisy_pose` on each row)."""
    _check_stds(position_std_m, heading_std_rad)
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise NoiseInputError(f"poses must have shape (N, 3) [x, y, phi], got {p.shape}")
    z = rng.standard_normal(p.shape)
    out = p + z * np.array([position_std_m, position_std_m, heading_std_rad])
    out[:, 2] = wrap_angles(out[:, 2])
    return out
