"""Camera measurement noise (pure numpy).

A measurement of a wheel-centre pose [x m, y m, phi rad] (world frame) adds independent
zero-mean Gaussian noise to x, y (std position_std_m) and phi (std heading_std_rad).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.errors import ConfigError

# Stream id mixed with the scenario seed for the camera's RNG, so that the camera's draws are
# independent of any other seeded stream of a run (e.g. faults) and fixed across versions.
CAMERA_STREAM_ID = 0xCA3E


def camera_rng(seed: int) -> np.random.Generator:
    """The camera's deterministic generator for scenario seed `seed`."""
    return np.random.default_rng([seed, CAMERA_STREAM_ID])


def wrap(phi: float) -> float:
    """Angle [rad] wrapped into (-pi, pi]."""
    w = math.atan2(math.sin(phi), math.cos(phi))
    return math.pi if w <= -math.pi else w


def noisy_pose(
    pose: ArrayLike,
    rng: np.random.Generator,
    position_std_m: float,
    heading_std_rad: float,
) -> NDArray[np.float64]:
    """One noisy measurement (3,) [x m, y m, phi rad] of `pose` (3,), heading in (-pi, pi].

    Always draws exactly three normals (x, y, phi order) even when a std is 0, so the RNG
    stream (hence every later measurement) does not depend on which noise is switched on."""
    if position_std_m < 0 or heading_std_rad < 0:
        raise ConfigError(
            f"noise std must be >= 0: position {position_std_m} m, heading {heading_std_rad} rad"
        )
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,):
        raise ConfigError(f"pose must have shape (3,) [x, y, phi], got {p.shape}")
    z = rng.standard_normal(3)
    out = np.empty(3)
    out[0] = p[0] + position_std_m * z[0]
    out[1] = p[1] + position_std_m * z[1]
    out[2] = wrap(float(p[2] + heading_std_rad * z[2]))
    return out


def noisy_poses(
    poses: ArrayLike,
    rng: np.random.Generator,
    position_std_m: float,
    heading_std_rad: float,
) -> NDArray[np.float64]:
    """Noisy measurements (N, 3) of poses (N, 3), robot by robot in row order.

    Same draws, in the same order, as calling `noisy_pose` on each row (one (N, 3) block of
    standard normals is row-major, i.e. x, y, phi of robot 0, then robot 1, ...)."""
    if position_std_m < 0 or heading_std_rad < 0:
        raise ConfigError(
            f"noise std must be >= 0: position {position_std_m} m, heading {heading_std_rad} rad"
        )
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ConfigError(f"poses must have shape (N, 3) [x, y, phi], got {p.shape}")
    z = rng.standard_normal(p.shape)
    out = p + z * np.array([position_std_m, position_std_m, heading_std_rad])
    w = np.arctan2(np.sin(out[:, 2]), np.cos(out[:, 2]))
    out[:, 2] = np.where(w <= -math.pi, math.pi, w)
    return out
