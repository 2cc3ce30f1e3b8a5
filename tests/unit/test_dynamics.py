"""Unicycle integration: known answers, exact vs RK4, properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim.dynamics import (
    DynamicsInputError,
    Unicycle,
    rk4_step,
    saturate,
    step_unicycle,
    wrap_angles,
)


def test_straight_line() -> None:
    p = np.array([[1.0, 2.0, math.pi / 2]])
    out = step_unicycle(p, np.array([[0.2, 0.0]]), 0.5)
    np.testing.assert_allclose(out, [[1.0, 2.1, math.pi / 2]], atol=1e-12)


def test_quarter_circle_known_answer() -> None:
    # v = 1, omega = 1 for pi/2 s from the origin heading +x: arc of radius 1 ends at (1, 1).
    out = step_unicycle(np.zeros((1, 3)), np.array([[1.0, 1.0]]), math.pi / 2)
    np.testing.assert_allclose(out, [[1.0, 1.0, math.pi / 2]], atol=1e-12)


def test_full_circle_returns_to_start_in_steps() -> None:
    p = np.array([[0.3, -0.4, 0.7]])
    u = np.array([[0.22, 2.0]])
    n = 1000
    dt = 2 * math.pi / 2.0 / n
    q = p
    for _ in range(n):
        q = step_unicycle(q, u, dt)
    np.testing.assert_allclose(q, p, atol=1e-9)


def test_turn_on_the_spot() -> None:
    out = step_unicycle(np.array([[1.0, 1.0, 3.0]]), np.array([[0.0, 2.0]]), 0.1)
    np.testing.assert_allclose(out[0, :2], [1.0, 1.0])
    assert out[0, 2] == pytest.approx(3.2 - 2 * math.pi)  # wrapped into (-pi, pi]


def test_small_omega_limit_is_continuous() -> None:
    p = np.array([[0.0, 0.0, 0.3]])
    a = step_unicycle(p, np.array([[0.1, 1e-12]]), 0.01)
    b = step_unicycle(p, np.array([[0.1, 0.0]]), 0.01)
    np.testing.assert_allclose(a, b, atol=1e-15)


def test_exact_and_rk4_agree_at_small_dt() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-2, 2, size=(50, 3))
    u = np.column_stack([rng.uniform(-0.22, 0.22, 50), rng.uniform(-2.84, 2.84, 50)])
    dt = 0.01
    a, b = step_unicycle(p, u, dt), rk4_step(p, u, dt)
    np.testing.assert_allclose(a[:, :2], b[:, :2], atol=1e-11)
    np.testing.assert_allclose(np.cos(a[:, 2] - b[:, 2]), 1.0, atol=1e-14)


def test_inputs_not_mutated() -> None:
    p = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    u = np.array([[5.0, 9.0], [0.1, 0.1]])
    p0, u0 = p.copy(), u.copy()
    step_unicycle(p, u, 0.1)
    rk4_step(p, u, 0.1)
    saturate(u, 0.22, 2.84)
    np.testing.assert_array_equal(p, p0)
    np.testing.assert_array_equal(u, u0)


def test_saturate() -> None:
    u = np.array([[0.5, -5.0], [-0.3, 1.0], [math.nan, math.inf]])
    np.testing.assert_allclose(saturate(u, 0.22, 2.84), [[0.22, -2.84], [-0.22, 1.0], [0.0, 0.0]])


def test_bad_shapes_raise_the_maths_own_error() -> None:
    with pytest.raises(DynamicsInputError):
        step_unicycle(np.zeros((2, 3)), np.zeros((3, 2)), 0.1)
    with pytest.raises(DynamicsInputError):
        step_unicycle(np.zeros((2, 2)), np.zeros((2, 2)), 0.1)
    with pytest.raises(DynamicsInputError):
        step_unicycle(np.zeros((1, 3)), np.zeros((1, 2)), -0.1)
    with pytest.raises(DynamicsInputError):
        saturate(np.zeros((1, 2)), 0.0, 1.0)


def test_wrap_angles_half_open() -> None:
    w = wrap_angles(np.array([-math.pi, math.pi, 3 * math.pi, 0.5]))
    np.testing.assert_allclose(w, [math.pi, math.pi, math.pi, 0.5])


finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    x=finite,
    y=finite,
    phi=st.floats(-math.pi, math.pi),
    v=st.floats(-0.5, 0.5),
    w=st.floats(-5, 5),
    dt=st.floats(0.0, 1.0),
)
def test_properties(x: float, y: float, phi: float, v: float, w: float, dt: float) -> None:
    p = np.array([[x, y, phi]])
    u = np.array([[v, w]])
    out = step_unicycle(p, u, dt)
    disp = math.hypot(out[0, 0] - x, out[0, 1] - y)
    # A chord is never longer than the arc travelled.
    assert disp <= abs(v) * dt + 1e-12
    # The heading advances by exactly omega dt (mod 2 pi).
    assert math.cos(out[0, 2] - (phi + w * dt)) == pytest.approx(1.0, abs=1e-12)
    assert -math.pi < out[0, 2] <= math.pi
    # Reversing the command from the end point retraces the arc.
    back = step_unicycle(out, -u, dt)
    np.testing.assert_allclose(back[0, :2], p[0, :2], atol=1e-9)


def test_unicycle_is_step_unicycle_bit_for_bit() -> None:
    # The plant's in-place integrator must give exactly the floats of step_unicycle (a
    # lockstep report depends on them): commands held for 5 steps then changed, headings
    # crossing +-pi, a robot turning on the spot and one driving straight.
    rng = np.random.default_rng(11)
    for n in (1, 4, 33):
        p = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
        p[0, 2] = math.pi - 1e-3
        u = np.column_stack([rng.uniform(-0.22, 0.22, n), rng.uniform(-2.84, 2.84, n)])
        u[0] = (0.2, 2.84)
        start = p.copy()
        integ = Unicycle(p, 0.01)
        q = p
        for k in range(2000):
            if k % 5 == 0:
                u = saturate(u + rng.normal(0.0, 0.5, u.shape), 0.22, 2.84)
                if n > 2:
                    u[1] = (0.0, u[1, 1])
                    u[2] = (u[2, 0], 0.0)
                integ.set_commands(u)
            q = step_unicycle(q, u, 0.01)
            integ.step()
            assert np.array_equal(integ.poses, q), f"n={n}, step {k}"
        np.testing.assert_array_equal(p, start)  # the caller's array is never touched


def test_unicycle_rejects_what_it_cannot_use() -> None:
    with pytest.raises(DynamicsInputError, match="dt"):
        Unicycle(np.zeros((2, 3)), -0.1)
    with pytest.raises(DynamicsInputError, match="poses"):
        Unicycle(np.zeros((2, 2)), 0.1)
    integ = Unicycle(np.zeros((2, 3)), 0.1)
    with pytest.raises(DynamicsInputError, match="commands"):
        integ.set_commands(np.zeros((3, 2)))
    integ.step()  # no command yet: standing still
    np.testing.assert_array_equal(integ.poses, np.zeros((2, 3)))


def test_saturate_limits_and_non_finite() -> None:
    u = np.array([[0.22, 2.84], [-0.22, -2.84], [-math.inf, math.nan], [1e300, -1e300],
                  [-0.0, 0.1]])
    got = saturate(u, 0.22, 2.84)
    np.testing.assert_array_equal(
        got, [[0.22, 2.84], [-0.22, -2.84], [0.0, 0.0], [0.22, -2.84], [-0.0, 0.1]])
