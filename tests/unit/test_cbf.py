"""Unit tests of agents.cbf: h functions, gradients, class-K, the QP (12) and its fallbacks."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import piqp
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents import cbf
from agents.cbf import (
    CbfError,
    CbfParams,
    CbfScene,
    QPWorkspace,
    build_constraints,
    build_rows,
    class_k,
    h_box,
    h_circle,
    h_ellipse,
    h_ellipse_grad_centre,
    h_ellipse_grad_theta,
    h_formation_lower,
    h_formation_upper,
    safe_input,
    solve,
)
from agents.cbf import qp as cbf_qp

GAINS = {"gamma_formation": 1000.0, "gamma_obstacle": 1000.0, "gamma_group": 0.1}


def _kw(**over: Any) -> dict[str, Any]:
    kw: dict[str, Any] = {
        "neighbours": [],
        "epsilon": 0.05,
        "obstacles": [],
        "ellipses": [],
        **GAINS,
    }
    kw.update(over)
    return kw


def _fd_grad(f: Any, x: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central finite difference of scalar f at x."""
    g = np.zeros_like(x)
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = step
        g[k] = (f(x + e) - f(x - e)) / (2 * step)
    return g


def _exact_qp(G: np.ndarray, lower: np.ndarray, u_hat: np.ndarray) -> np.ndarray | None:
    """Independent exact 2-D QP: candidates u_hat, projections on each row's boundary and
    intersections of pairs of boundaries; the feasible one closest to u_hat. None if none."""
    cands = [u_hat.copy()]
    for i in range(len(lower)):
        g = G[i]
        nn = g @ g
        if nn > 1e-12:
            cands.append(u_hat + (lower[i] - g @ u_hat) / nn * g)
        for j in range(i + 1, len(lower)):
            M = np.array([G[i], G[j]])
            if abs(np.linalg.det(M)) > 1e-12:
                cands.append(np.linalg.solve(M, np.array([lower[i], lower[j]])))
    best = None
    for c in cands:
        feasible = np.all(G @ c >= lower - 1e-9 * (1 + np.abs(lower)))
        if feasible and (best is None or np.sum((c - u_hat) ** 2) < np.sum((best - u_hat) ** 2)):
            best = c
    return best


# --- h functions and gradients --------------------------------------------------------


def test_formation_h_known_values() -> None:
    h, g = h_formation_upper([0.0, 0.0], [1.0, 0.0], 1.0, 0.05)
    assert h == pytest.approx(1.05**2 - 1.0)
    np.testing.assert_allclose(g, [2.0, 0.0])
    h, g = h_formation_lower([0.0, 0.0], [1.0, 0.0], 1.0, 0.05)
    assert h == pytest.approx(1.0 - 0.95**2)
    np.testing.assert_allclose(g, [-2.0, 0.0])


def test_ellipse_h_known_values() -> None:
    # on the major axis end (rotated by 90 degrees), h = 0; at the centre h = -1
    assert h_ellipse([0.0, 0.6], [0.0, 0.0], 0.6, 0.4, math.pi / 2)[0] == pytest.approx(0.0)
    assert h_ellipse([0.0, 0.0], [0.0, 0.0], 0.6, 0.4, 0.3)[0] == pytest.approx(-1.0)
    assert h_ellipse([0.4, 0.0], [0.0, 0.0], 0.6, 0.4, math.pi / 2)[0] == pytest.approx(0.0)


@settings(max_examples=60, deadline=None)
@given(
    p=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    q=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    d=st.floats(0.2, 2.0),
    a=st.floats(0.2, 1.0),
    b=st.floats(0.1, 1.0),
    theta=st.floats(-4, 4),
)
def test_gradients_match_finite_differences(
    p: tuple[float, float], q: tuple[float, float], d: float, a: float, b: float, theta: float
) -> None:
    P, Q = np.array(p), np.array(q)
    for fn in (h_formation_upper, h_formation_lower):
        fd = _fd_grad(lambda x, fn=fn: fn(x, Q, d, 0.05)[0], P)
        np.testing.assert_allclose(fn(P, Q, d, 0.05)[1], fd, atol=1e-5)
    fd = _fd_grad(lambda x: h_circle(x, Q, 0.3)[0], P)
    np.testing.assert_allclose(h_circle(P, Q, 0.3)[1], fd, atol=1e-5)
    # ellipse: w.r.t. p, centre and theta (scale-aware tolerance: 1/b^2 can be 100)
    scale = 1 + 1 / b**2
    fd = _fd_grad(lambda x: h_ellipse(x, Q, a, b, theta)[0], P)
    np.testing.assert_allclose(h_ellipse(P, Q, a, b, theta)[1], fd, atol=1e-5 * scale)
    fd = _fd_grad(lambda c: h_ellipse(P, c, a, b, theta)[0], Q)
    np.testing.assert_allclose(h_ellipse_grad_centre(P, Q, a, b, theta), fd, atol=1e-5 * scale)
    fd_t = _fd_grad(lambda t: h_ellipse(P, Q, a, b, float(t[0]))[0], np.array([theta]))
    assert h_ellipse_grad_theta(P, Q, a, b, theta) == pytest.approx(fd_t[0], abs=1e-5 * scale)
    fld = (-2.64, 2.64, -1.49, 1.49)
    hb, gb = h_box(P, fld, 0.1)
    for k in range(4):
        fd = _fd_grad(lambda x, k=k: h_box(x, fld, 0.1)[0][k], P)
        np.testing.assert_allclose(gb[k], fd, atol=1e-6)
    assert hb[0] == pytest.approx(P[0] + 2.64 - 0.1)


def test_class_k_is_extended_class_k() -> None:
    hs = np.linspace(-2, 2, 41)
    for power in (1, 3, 2, 0.5, 2.5):
        vals = [class_k(float(h), 7.0, power) for h in hs]
        assert np.all(np.diff(vals) > 0), power  # strictly increasing
        assert class_k(0.0, 7.0, power) == 0.0
        assert all(np.sign(v) == np.sign(h) for v, h in zip(vals, hs, strict=True))
    assert class_k(-0.5, 1000.0, 3) == pytest.approx(1000.0 * (-0.5) ** 3)


# --- QP: known answers ------------------------------------------------------------------


def test_single_half_plane_projection_by_hand() -> None:
    # obstacle at (0.35, 0) radius 0.3, point at origin: h = 0.35^2 - 0.09 = 0.0325,
    # row: grad = 2 (p - c) = (-0.7, 0), lower = -1000 h^3.
    h = 0.35**2 - 0.3**2
    lower = -1000.0 * h**3
    u_hat = np.array([0.1, 0.02])
    # -0.7 u_x >= lower  <=>  u_x <= -lower / 0.7
    expected = np.array([-lower / 0.7, 0.02])
    r = safe_input(np.zeros(2), u_hat, **_kw(obstacles=[(np.array([0.35, 0.0]), 0.3)]))
    assert r.status == "optimal"
    np.testing.assert_allclose(r.u, expected, atol=1e-12)
    assert r.active == (("obstacle", 0),)
    assert r.h["obstacle"][0] == pytest.approx(h)
    assert r.iterations > 0


def test_box_only_clips_like_projection() -> None:
    r = safe_input(np.zeros(2), np.array([0.3, -0.05]), **_kw(u_box=0.15))
    np.testing.assert_allclose(r.u, [0.15, -0.05], atol=1e-12)
    assert ("box", 1) in r.active


def test_feasible_nominal_returned_exactly_without_solver() -> None:
    u_hat = np.array([-0.0312345, 0.0123])
    r = safe_input(np.zeros(2), u_hat, **_kw(obstacles=[(np.array([0.35, 0.0]), 0.3)]))
    assert r.status == "optimal"
    assert r.iterations == 0
    assert np.array_equal(r.u, u_hat)
    assert r.slack == 0.0


def test_labels_and_h_keys() -> None:
    kw = _kw(
        neighbours=[(np.array([1.0, 0.0]), 1.0), (np.array([0.0, 0.5]), 0.5)],
        obstacles=[(np.array([-1.0, -1.0]), 0.3)],
        obstacle_ellipses=[(np.array([1.0, -1.0]), 0.3, 0.2, 0.1)],
        ellipses=[(np.array([-0.5, 0.9]), 0.6, 0.4, 0.3)],
        field=(-2.64, 2.64, -1.49, 1.49),
        u_box=0.15,
    )
    G, lower, labels = build_constraints(np.zeros(2), **kw)
    assert G.shape == (2 * 2 + 2 + 1 + 4 + 4, 2)
    assert labels[:4] == [
        ("formation_upper", 0),
        ("formation_upper", 1),
        ("formation_lower", 0),
        ("formation_lower", 1),
    ]
    assert labels[4:7] == [("obstacle", 0), ("obstacle", 1), ("group", 0)]
    assert labels[-4:] == [("box", k) for k in range(4)]
    r = safe_input(np.zeros(2), np.array([0.05, 0.05]), **kw)
    assert set(r.h) == set(cbf.H_KEYS)
    assert [len(r.h[k]) for k in cbf.H_KEYS] == [2, 2, 2, 1, 4]
    G2, lower2, labels2 = r.rows
    np.testing.assert_array_equal(G2, G)
    np.testing.assert_array_equal(lower2, lower)
    assert labels2 == labels


def test_moving_rule_shifts_ellipse_row_by_total_derivative() -> None:
    p = np.array([0.1, -0.2])
    el = (np.array([-0.5, 0.4]), 0.6, 0.4, 0.3)
    cdot, thdot = np.array([0.05, -0.02]), 0.2
    base = build_constraints(p, **_kw(ellipses=[el]))
    moving = build_constraints(p, **_kw(ellipses=[el], ellipse_rates=[(cdot, thdot)]))
    dc = h_ellipse_grad_centre(p, *el)
    dth = h_ellipse_grad_theta(p, *el)
    assert moving[1][0] == pytest.approx(base[1][0] - (dc @ cdot + dth * thdot), abs=1e-15)
    np.testing.assert_array_equal(moving[0], base[0])
    # zero rates: exactly the paper's static rule
    zero = build_constraints(p, **_kw(ellipses=[el], ellipse_rates=[(np.zeros(2), 0.0)]))
    np.testing.assert_array_equal(zero[1], base[1])


def test_power_mapping_per_family() -> None:
    p = np.zeros(2)
    ob = [(np.array([0.35, 0.0]), 0.3)]
    _, lower, _ = build_constraints(p, **_kw(obstacles=ob), power={"obstacle": 1})
    assert lower[0] == pytest.approx(-1000.0 * (0.35**2 - 0.09))
    with pytest.raises(ValueError, match="unknown power families"):
        build_constraints(p, **_kw(obstacles=ob), power={"obstacles": 1})
    with pytest.raises(ValueError, match="power"):
        build_constraints(p, **_kw(obstacles=ob), power=-1)


def test_field_rows_and_margin() -> None:
    p = np.array([2.5, 0.0])
    _, lower, labels = build_constraints(
        p, **_kw(field=(-2.64, 2.64, -1.49, 1.49), gamma_field=10.0, field_margin=0.1)
    )
    assert labels == [("field", k) for k in range(4)]
    assert lower[1] == pytest.approx(-10.0 * (2.64 - 0.1 - 2.5) ** 3)
    r = safe_input(
        p, np.array([0.1, 0.0]), **_kw(field=(-2.64, 2.64, -1.49, 1.49), field_margin=0.1)
    )
    assert r.u[0] < 0.1


# --- QP: fallbacks ----------------------------------------------------------------------


def _infeasible_kw() -> dict[str, Any]:
    # formation upper row needs u_x >= 16 m/s, obstacle row needs u_x <= ~0; box 0.15
    return _kw(
        neighbours=[(np.array([1.2, 0.0]), 1.0)],
        obstacles=[(np.array([0.3, 0.0]), 0.31)],
        u_box=0.15,
    )


def test_infeasible_case_is_relaxed_never_nominal() -> None:
    u_hat = np.array([0.0, 0.1])
    r = safe_input(np.zeros(2), u_hat, **_infeasible_kw())
    assert r.status == "relaxed"
    assert r.slack > 0.0
    assert not np.allclose(r.u, u_hat)
    assert np.all(np.abs(r.u) <= 0.15 + 1e-12)  # the box stays hard
    G, lower, _ = r.rows
    viol = np.max(lower[:-4] - G[:-4] @ r.u)
    assert r.slack == pytest.approx(viol)


def test_relaxed_failure_stops(monkeypatch: pytest.MonkeyPatch) -> None:
    class _Fail:
        class result:  # noqa: N801 (mimics piqp's attribute)
            class info:  # noqa: N801
                iter = 3

            x = np.array([9.0, 9.0])

    monkeypatch.setattr(cbf_qp, "_solve_relaxed", lambda *a: (_Fail(), piqp.PIQP_NUMERICS))
    r = safe_input(np.zeros(2), np.array([0.0, 0.1]), **_infeasible_kw())
    assert r.status == "stopped"
    np.testing.assert_array_equal(r.u, [0.0, 0.0])
    assert r.slack == 0.0


def test_bad_shapes_raise_value_error() -> None:
    with pytest.raises(ValueError, match="point"):
        safe_input(np.zeros(3), np.zeros(2), **_kw())
    with pytest.raises(ValueError, match="u_nominal"):
        safe_input(np.zeros(2), np.array([np.nan, 0.0]), **_kw())
    with pytest.raises(ValueError, match=r"neighbours\[0\]"):
        safe_input(np.zeros(2), np.zeros(2), **_kw(neighbours=[(np.zeros(3), 1.0)]))
    with pytest.raises(ValueError, match="epsilon"):
        safe_input(np.zeros(2), np.zeros(2), **_kw(neighbours=[(np.ones(2), 0.01)]))
    with pytest.raises(ValueError, match="radius"):
        safe_input(np.zeros(2), np.zeros(2), **_kw(obstacles=[(np.ones(2), -1.0)]))
    with pytest.raises(ValueError, match="ellipse_rates"):
        safe_input(
            np.zeros(2),
            np.zeros(2),
            **_kw(ellipses=[(np.ones(2), 0.6, 0.4, 0.0)], ellipse_rates=[]),
        )
    with pytest.raises(ValueError, match="gamma"):
        safe_input(np.zeros(2), np.zeros(2), **{**_kw(), "gamma_group": 0.0})


def test_inputs_not_mutated_and_result_read_only() -> None:
    p = np.array([0.0, 0.0])
    u_hat = np.array([0.1, 0.0])
    nb_pt = np.array([1.0, 0.0])
    ob_c = np.array([0.35, 0.0])
    copies = [a.copy() for a in (p, u_hat, nb_pt, ob_c)]
    r = safe_input(p, u_hat, **_kw(neighbours=[(nb_pt, 1.0)], obstacles=[(ob_c, 0.3)]))
    for a, c in zip((p, u_hat, nb_pt, ob_c), copies, strict=True):
        np.testing.assert_array_equal(a, c)
    with pytest.raises(ValueError):
        r.u[0] = 1.0
    with pytest.raises(ValueError):
        r.h["obstacle"][0] = 1.0


# --- QP: properties ---------------------------------------------------------------------

coord = st.floats(-1.5, 1.5, allow_nan=False)
vec2 = st.tuples(coord, coord).map(np.array)


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    p = draw(vec2)
    neighbours = []
    for _ in range(draw(st.integers(0, 3))):
        q = draw(vec2)
        dist = float(np.linalg.norm(p - q))
        if dist < 0.2:
            continue
        # desired distance near the current one: mostly inside the +/- eps band
        neighbours.append((q, dist + draw(st.floats(-0.06, 0.06))))
    obstacles = []
    for _ in range(draw(st.integers(0, 2))):
        c = draw(vec2)
        if np.linalg.norm(p - c) < 0.05:
            continue  # a point at an obstacle's centre has no usable gradient
        obstacles.append((c, draw(st.floats(0.05, 0.5))))
    ellipses = []
    for _ in range(draw(st.integers(0, 1))):
        c = draw(vec2)
        if np.linalg.norm(p - c) < 0.05:
            continue
        ellipses.append((c, draw(st.floats(0.3, 0.8)), draw(st.floats(0.1, 0.4)), draw(coord)))
    rates = None
    if ellipses and draw(st.booleans()):
        rates = [(draw(vec2) * 0.1, draw(st.floats(-0.5, 0.5)))]
    kw = _kw(
        neighbours=neighbours,
        obstacles=obstacles,
        ellipses=ellipses,
        ellipse_rates=rates,
        u_box=draw(st.one_of(st.none(), st.floats(0.05, 0.3))),
        field=draw(st.one_of(st.none(), st.just((-2.64, 2.64, -1.49, 1.49)))),
    )
    u_hat = draw(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)).map(np.array))
    return p, u_hat, kw


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_qp_properties_against_exact_enumerator(
    prob: tuple[np.ndarray, np.ndarray, dict[str, Any]],
) -> None:
    p, u_hat, kw = prob
    r = safe_input(p, u_hat, **kw)
    G, lower, _ = build_constraints(p, **kw)
    exact = _exact_qp(G, lower, u_hat)
    if np.all(G @ u_hat >= lower):
        # feasible nominal: returned exactly
        assert r.status == "optimal"
        assert np.array_equal(r.u, u_hat)
    if r.status == "optimal":
        # every row holds to 1e-7, and the answer is the exact projection
        assert np.all(G @ r.u >= lower - 1e-7)
        assert exact is not None
        np.testing.assert_allclose(r.u, exact, atol=1e-7)
        assert r.slack == 0.0
    else:
        # infeasible (the enumerator agrees, up to absurd > 10 m/s answers): relaxed
        assert exact is None or np.linalg.norm(exact) > 10.0
        assert r.status == "relaxed"
        assert r.slack > 0.0


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_zero_is_feasible_inside_safe_set(
    prob: tuple[np.ndarray, np.ndarray, dict[str, Any]],
) -> None:
    p, u_hat, kw = prob
    kw = {**kw, "ellipse_rates": None}  # the guarantee is for the static rule
    G, lower, _ = build_constraints(p, **kw)
    r = safe_input(p, u_hat, **kw)
    if all(np.all(v >= 0) for v in r.h.values()):
        assert np.all(G @ np.zeros(2) >= lower)
        assert r.status == "optimal"


@settings(max_examples=100, deadline=None)
@given(problems())
def test_workspace_gives_the_same_answer(
    prob: tuple[np.ndarray, np.ndarray, dict[str, Any]],
) -> None:
    p, u_hat, kw = prob
    ws = QPWorkspace()
    # solve an unrelated problem first so the workspace holds a previous solver
    ob = [(np.array([0.35, 0.0]), 0.3)]
    safe_input(np.zeros(2), np.array([0.1, 0.0]), solver=ws, **_kw(obstacles=ob))
    for _ in range(2):
        a = safe_input(p, u_hat, solver=ws, **kw)
        b = safe_input(p, u_hat, **kw)
        assert a.status == b.status
        np.testing.assert_allclose(a.u, b.u, atol=1e-9)


# --- the objects: CbfParams, CbfScene, CbfRows, solve -------------------------------------


def _params(**over: Any) -> CbfParams:
    kw: dict[str, Any] = {"epsilon": 0.05, "gamma": {"formation": 1000.0, "obstacle": 1000.0,
                                                     "group": 0.1}}
    kw.update(over)
    return CbfParams(**kw)


def test_params_resolve_families() -> None:
    p = _params(power={"obstacle": 1}, u_box=0.15, field=(-2, 2, -1, 1), field_margin=0.1)
    assert p.gamma == (1000.0, 1000.0, 0.1, 1000.0)  # field gain defaults to obstacle's
    assert p.power == (3.0, 1.0, 3.0, 3.0)
    assert (p.u_box, p.field, p.field_margin) == (0.15, (-2.0, 2.0, -1.0, 1.0), 0.1)
    q = _params(gamma=(1.0, 2.0, 3.0, 4.0), power=(1, 2, 3, 4))
    assert q.gamma == (1.0, 2.0, 3.0, 4.0) and q.power == (1.0, 2.0, 3.0, 4.0)
    assert _params(gamma=(1.0, 2.0, 3.0)).gamma == (1.0, 2.0, 3.0, 2.0)
    assert _params(gamma=(1.0, 2.0, 3.0, None)).gamma == (1.0, 2.0, 3.0, 2.0)
    with pytest.raises(AttributeError):
        p.epsilon = 1.0


@pytest.mark.parametrize(
    ("over", "words"),
    [
        ({"epsilon": 0.0}, ["epsilon", "0.0"]),
        ({"epsilon": math.nan}, ["epsilon", "nan"]),
        ({"gamma": {"formation": 1.0, "obstacle": -2.0, "group": 1.0}}, ["'obstacle'", "-2.0"]),
        ({"gamma": {"formation": 1.0, "obstacle": 1.0}}, ["gamma", "group"]),
        ({"gamma": {"formation": 1.0, "obstacle": 1.0, "group": 1.0, "grp": 1.0}}, ["grp"]),
        ({"gamma": (1.0, 1.0, math.inf)}, ["'group'", "inf"]),
        ({"gamma": (1.0, 1.0)}, ["gamma", "(1.0, 1.0)"]),
        ({"power": -1}, ["power", "-1"]),
        ({"power": {"group": 0.0}}, ["'group'", "0.0"]),
        ({"power": {"groups": 2}}, ["groups"]),
        ({"u_box": -0.1}, ["u_box", "-0.1"]),
        ({"field_margin": math.nan}, ["field_margin", "nan"]),
        ({"field": (0.0, 1.0, 0.0)}, ["field", "(0.0, 1.0, 0.0)"]),
        ({"field": (0.0, 1.0, 0.0, 1.0), "field_margin": 0.5}, ["field", "0.5", "empty"]),
    ],
)
def test_params_errors_name_the_field_and_the_value(over: dict[str, Any], words: list[str]
                                                    ) -> None:
    with pytest.raises(ValueError) as err:
        _params(**over)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_params_replace_validates_again() -> None:
    p = _params()
    assert p._replace(epsilon=0.1).epsilon == 0.1
    with pytest.raises(ValueError, match="epsilon"):
        p._replace(epsilon=-0.1)


def test_rows_labels_box_residual_and_active() -> None:
    params = _params(u_box=0.15, field=(-2.64, 2.64, -1.49, 1.49))
    scene = CbfScene(
        np.zeros(2),
        neighbours=[(np.array([1.0, 0.0]), 1.0)],
        obstacles=[(np.array([0.35, 0.0]), 0.3)],
        ellipses=[(np.array([-0.5, 0.9]), 0.6, 0.4, 0.3)],
        obstacle_ellipses=[(np.array([1.0, -1.0]), 0.3, 0.2, 0.1)],
    )
    rows = build_rows(params, scene)
    assert rows.counts == (1, 2, 1, 4) and rows.box == 0.15
    assert rows.labels == [
        ("formation_upper", 0), ("formation_lower", 0), ("obstacle", 0), ("obstacle", 1),
        ("group", 0), *[("field", k) for k in range(4)], *[("box", k) for k in range(4)],
    ]
    assert len(rows.lower) == 9 and len(rows.all_lower) == 13
    G, lower, labels = rows.matrices()
    assert G.shape == (13, 2) and labels == rows.labels
    # obstacle 0 (known answer): h = 0.35^2 - 0.3^2, row -0.7 u_x >= -1000 h^3
    h = 0.35**2 - 0.09
    assert rows.h_by_family()["obstacle"][0] == pytest.approx(h)
    assert (G[2, 0], G[2, 1]) == (-0.7, 0.0)
    assert lower[2] == pytest.approx(-1000.0 * h**3)
    u = np.array([-lower[2] / 0.7, 0.0])  # on obstacle 0's boundary line
    assert rows.residual(u) == pytest.approx(np.max(lower - G @ u), abs=1e-15)
    assert ("obstacle", 0) in rows.active(u)
    assert rows.residual(np.array([0.2, 0.0])) > 0.0  # outside the box and the obstacle row
    # same rows as the keyword form
    G2, lower2, labels2 = build_constraints(
        np.zeros(2), neighbours=scene.neighbours, epsilon=0.05, obstacles=scene.obstacles,
        ellipses=scene.ellipses, obstacle_ellipses=scene.obstacle_ellipses, u_box=0.15,
        field=(-2.64, 2.64, -1.49, 1.49), **GAINS,
    )
    assert G2.tobytes() == G.tobytes() and lower2.tobytes() == lower.tobytes()
    assert labels2 == labels


def test_rows_without_entries_or_box() -> None:
    rows = build_rows(_params(), CbfScene(np.zeros(2)))
    assert rows.labels == [] and rows.box is None
    assert rows.residual(np.zeros(2)) == -math.inf
    r = solve(rows, np.array([0.3, -0.2]))
    assert r.status == "optimal" and r.u.tolist() == [0.3, -0.2] and r.iterations == 0


def test_scene_errors_name_the_entry() -> None:
    with pytest.raises(ValueError, match=r"obstacle_ellipses\[0\] centre"):
        build_rows(_params(), CbfScene(np.zeros(2),
                                       obstacle_ellipses=[(np.zeros(3), 0.3, 0.2, 0.0)]))
    with pytest.raises(ValueError, match=r"ellipses\[0\] semi-axes"):
        build_rows(_params(), CbfScene(np.zeros(2), ellipses=[(np.ones(2), -0.3, 0.2, 0.0)]))
    with pytest.raises(ValueError, match=r"ellipse_rates\[0\] centre_velocity"):
        build_rows(_params(), CbfScene(np.zeros(2), ellipses=[(np.ones(2), 0.3, 0.2, 0.0)],
                                       ellipse_rates=[(np.zeros(3), 0.0)]))
    with pytest.raises(ValueError, match=r"obstacles\[1\] centre"):
        build_rows(_params(), CbfScene(np.zeros(2),
                                       obstacles=[(np.ones(2), 0.1), ("ab", 0.1)]))
    with pytest.raises(ValueError, match="non-finite"):
        build_rows(_params(), CbfScene(np.zeros(2), neighbours=[(np.array([np.inf, 0]), 1)]))


def test_class_k_is_the_row_formula_bit_for_bit() -> None:
    for h in (-0.7, -1e-3, 0.0, 2e-4, 0.3, 1.7):
        assert class_k(h, 1000.0, 3) == 1000.0 * h * h * h
        assert class_k(h, 7.0, 1) == 7.0 * h
        assert class_k(h, 7.0, 2.5) == 7.0 * math.copysign(abs(h) ** 2.5, h)


def test_solver_rejecting_settings_raises_cbf_error(monkeypatch: pytest.MonkeyPatch) -> None:
    new_solver = cbf_qp._new_solver

    def bad_settings() -> Any:
        s = new_solver()
        s.settings.eps_abs = -1.0  # piqp answers PIQP_INVALID_SETTINGS
        return s

    monkeypatch.setattr(cbf_qp, "_new_solver", bad_settings)
    rows = build_rows(_params(), CbfScene(np.zeros(2), obstacles=[(np.array([0.35, 0.0]), 0.3)]))
    with pytest.raises(CbfError, match="PIQP_INVALID_SETTINGS"):
        solve(rows, np.array([0.1, 0.0]))
    assert not issubclass(CbfError, ValueError)  # not bad input: the solver's own failure


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_solve_on_built_rows_is_safe_input_bit_for_bit(
    prob: tuple[np.ndarray, np.ndarray, dict[str, Any]],
) -> None:
    p, u_hat, kw = prob
    params = CbfParams(
        kw["epsilon"], (kw["gamma_formation"], kw["gamma_obstacle"], kw["gamma_group"]),
        u_box=kw["u_box"], field=kw["field"],
    )
    scene = CbfScene(p, kw["neighbours"], kw["obstacles"], kw["ellipses"], kw["ellipse_rates"])
    ws = QPWorkspace()
    a = solve(build_rows(params, scene), u_hat, ws)
    b = safe_input(p, u_hat, **kw)
    assert (a.status, a.iterations, a.active) == (b.status, b.iterations, b.active)
    assert a.u.tobytes() == b.u.tobytes() and a.slack == b.slack
    assert a.cbf_rows == b.cbf_rows


def test_workspace_keeps_validated_params_only_while_arguments_are_the_same() -> None:
    ws = QPWorkspace()
    power = {"formation": 3.0, "obstacle": 1.0}
    field = (-2.64, 2.64, -1.49, 1.49)
    raw = (0.05, 1000.0, 1000.0, 0.1, None, power, 0.15, field, 0.1)
    first = ws.params(raw)
    assert first == CbfParams(0.05, (1000.0, 1000.0, 0.1), power, 0.15, field, 0.1)
    assert ws.params(raw) is first  # validated once
    power["obstacle"] = 3.0  # the caller changed its dict in place: validated again
    second = ws.params(raw)
    assert second is not first and second.power == (3.0, 3.0, 3.0, 3.0)
    listed = (0.05, 1000.0, 1000.0, 0.1, None, 3, 0.15, list(field), 0.1)
    a = ws.params(listed)
    assert ws.params(listed) is not a  # a list can change in place: never kept
    with pytest.raises(ValueError, match="epsilon"):
        ws.params((-1.0, *raw[1:]))
    # results with the workspace's kept params equal fresh ones, bit for bit
    kw = _kw(obstacles=[(np.array([0.35, 0.0]), 0.3)], power=power, field=field, u_box=0.15)
    for _ in range(3):
        r1 = safe_input(np.zeros(2), np.array([0.1, 0.02]), solver=ws, **kw)
        r2 = safe_input(np.zeros(2), np.array([0.1, 0.02]), **kw)
        assert r1.u.tobytes() == r2.u.tobytes() and r1.cbf_rows == r2.cbf_rows


def test_far_obstacles_do_not_stop_a_robot_whose_qp_is_feasible() -> None:
    # tick 4 of robot g0r1 in random scenario 0 of seed 1 (`suite --random 1 --seed 1`):
    # far obstacles give rows with bounds near -6e10 (h^3 with gamma 1000); piqp failed on
    # this feasible QP (u = 0 meets every row), every fallback too, and the robot was
    # "stopped" for the whole run. Inactive rows are now floored (agents/cbf/rows.py).
    point = np.array([3.172562107255211, -0.6901070922079922])
    u_hat = np.array([-0.07289433461033666, -0.0684574026801797])
    r = safe_input(
        point, u_hat,
        neighbours=[(np.array([2.828100271546115, -0.8782483657815492]), 0.399999862206),
                    (np.array([2.9100083883547, -0.24370869933240022]), 0.499999873128)],
        epsilon=0.025,
        obstacles=[(np.array(c), r) for c, r in (
            ((1.4693, -0.1832), 0.3918), ((-2.2277, -1.146), 0.2278),
            ((-1.9207, -1.7311), 0.2658), ((0.612, -0.9365), 0.3048),
            ((3.1403, -2.5907), 0.3308))],
        obstacle_ellipses=[(np.array(c), a, b, t) for c, a, b, t in (
            ((0.5414, -0.5325), 0.6102311349224961, 0.25223113492249616, 2.8108),
            ((-2.1567, 2.3587), 1.21623160084921, 0.3002316008492098, 0.7714),
            ((-1.1794, 1.7775), 0.7813911442537658, 0.28239114425376577, 1.1969))],
        ellipses=[(np.array([-2.787963314742033, -0.11324335244118107]), 0.988184737453768,
                   0.6670945205902747, 1.0892587785868466)],
        ellipse_rates=[(np.array([0.06260125312959008, 0.020862855223813426]),
                        -0.14372643430302556)],
        gamma_formation=1000.0, gamma_obstacle=1000.0, gamma_group=0.1, gamma_field=1000.0,
        power=3.0, u_box=0.15, field=(-3.74, 3.74, -3.56, 3.56), field_margin=0.1818)
    assert r.status == "optimal"
    assert r.slack == 0.0
    assert np.hypot(*r.u) > 1e-3  # it moves


@given(st.lists(st.tuples(st.floats(-200, 200), st.floats(-200, 200), st.floats(-1e11, 10)),
                min_size=1, max_size=8),
       st.floats(0.01, 1.0), st.floats(-1, 1), st.floats(-1, 1))
def test_the_floor_keeps_every_row_s_verdict_in_the_box(rows, box, sx, sy) -> None:
    from agents.cbf.rows import _floor_inactive

    gx, gy, lo = ([r[i] for r in rows] for i in range(3))
    floored = list(lo)
    _floor_inactive(gx, gy, floored, box)
    ux, uy = sx * box, sy * box  # any u in the box
    for ax, ay, b, f in zip(gx, gy, lo, floored, strict=True):
        assert f >= b
        assert (ax * ux + ay * uy >= b) == (ax * ux + ay * uy >= f)
