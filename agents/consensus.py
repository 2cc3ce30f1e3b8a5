"""Dynamic average consensus (paper ref. [14]), used by a group to estimate its centroid
and to disseminate other groups' ellipses when the leader is not adjacent to every member.

Pure: numpy in, arrays out; inputs are never mutated.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ["apply_reference_increment", "consensus_step", "metropolis_weights"]


def metropolis_weights(degree_self: int, degrees_neighbours: Sequence[int]) -> FloatArray:
    """Metropolis-Hastings weights w_j = 1 / (1 + max(d_i, d_j)) for each neighbour j.

    degree_self: d_i, number of graph neighbours of this robot.
    degrees_neighbours: d_j of each neighbour (same order as the neighbours' values).
    Returns (k,) weights; with them the consensus matrix is symmetric and doubly stochastic
    (self weight 1 - sum w_j >= 0), so sums are preserved and a connected graph converges.
    """
    di = int(degree_self)
    dj = [int(d) for d in degrees_neighbours]
    if di != len(dj):
        raise ValueError(
            f"degree_self ({di}) must equal the number of neighbour degrees ({len(dj)})"
        )
    if any(d < 1 for d in dj):
        raise ValueError(f"every neighbour degree must be >= 1, got {dj}")
    return np.array([1.0 / (1.0 + max(di, d)) for d in dj], dtype=np.float64)


def consensus_step(
    x_self: ArrayLike, x_neighbours: Sequence[ArrayLike], weights: ArrayLike
) -> FloatArray:
    """One consensus round: x + sum_j w_j (x_j - x).

    x_self: (d,) this robot's estimate; x_neighbours: one (d,) estimate per neighbour (the
    values of the same round); weights: (k,) e.g. from `metropolis_weights`.
    Returns a new (d,) array.

    Dynamic average consensus (Zhu & Martinez 2010; Freeman et al. 2006, discrete form):
    every robot i starts with x_i(0) = r_i(0) and, at the start of each control tick k,
    applies the reference increment x_i += r_i(k) - r_i(k-1) (`apply_reference_increment`),
    then runs R rounds of `consensus_step` with its neighbours. Because the weights are
    symmetric, sum_i x_i = sum_i r_i(k) is preserved, so each x_i tracks the average of the
    references. References used by the runtime: r_i = p_i for the centroid; for
    dissemination r = n_k zeta_m at the leader and 0 elsewhere, whose average is zeta_m.
    """
    x = np.array(x_self, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"x_self must be a 1-D array, got shape {x.shape}")
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(x_neighbours),):
        raise ValueError(f"weights must have shape ({len(x_neighbours)},), got {w.shape}")
    xl = x.tolist()
    acc = [0.0] * len(xl)
    # plain floats, neighbour by neighbour, in order: the operations of x + sum_j w_j (x_j
    # - x) on float64 to the last bit, without the numpy calls that cost more than the
    # arithmetic on these 2- to 8-vectors (every round, estimate and tick of a robot)
    for wj, xj in zip(w.tolist(), x_neighbours, strict=True):
        xa = np.asarray(xj, dtype=np.float64)
        if xa.shape != x.shape:
            raise ValueError(f"neighbour value shape {xa.shape} differs from x_self {x.shape}")
        for i, v in enumerate(xa.tolist()):
            acc[i] += wj * (v - xl[i])
    return np.array([a + b for a, b in zip(xl, acc, strict=True)], dtype=np.float64)


def apply_reference_increment(x: ArrayLike, r_new: ArrayLike, r_old: ArrayLike) -> FloatArray:
    """Dynamic-consensus reference step at the start of a tick: x + (r(k) - r(k-1)).

    All arguments (d,); returns a new (d,) array."""
    xa = np.array(x, dtype=np.float64)
    rn = np.asarray(r_new, dtype=np.float64)
    ro = np.asarray(r_old, dtype=np.float64)
    if rn.shape != xa.shape or ro.shape != xa.shape:
        raise ValueError(f"shapes differ: x {xa.shape}, r_new {rn.shape}, r_old {ro.shape}")
    return xa + (rn - ro)

