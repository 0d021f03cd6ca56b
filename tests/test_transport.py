"""Tests for otsil.ot (transport): exact and entropic OT, costs, per-sample gradients."""

from __future__ import annotations

import numpy as np
import ot
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from otsil.ot import (
    DualPotentials,
    TransportConvergenceWarning,
    marginal_error,
    plan_gradient,
    transport,
)

seeds = st.integers(0, 2**32 - 1)


def cloud(rng, n, scale=20.0):
    """Generic (non-grid) random cloud with non-uniform masses."""
    return rng.uniform(0, scale, (n, 2)), rng.uniform(0.2, 1.0, n)


def exact_cost(x, a, y, b, p):
    return transport(x, a, y, b, p=p, solver="exact").cost


def central_difference(x, a, y, b, p, h=1e-6):
    fd = np.zeros_like(x)
    for i in range(len(x)):
        for k in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            fd[i, k] = (exact_cost(xp, a, y, b, p) - exact_cost(xm, a, y, b, p)) / (2 * h)
    return fd


@settings(deadline=None, max_examples=10)
@given(seeds, st.integers(5, 12), st.integers(5, 12), st.sampled_from([1, 2]))
def test_exact_gradient_matches_finite_differences(seed, n, m, p):
    rng = np.random.default_rng(seed)
    x, a = cloud(rng, n)
    y, b = cloud(rng, m)
    res = transport(x, a, y, b, p=p, solver="exact")
    fd = central_difference(x, a, y, b, p)
    np.testing.assert_allclose(res.gradient, fd, rtol=0, atol=1e-6)


@settings(deadline=None, max_examples=15)
@given(seeds, st.integers(1, 30), st.booleans())
def test_translation_gives_squared_shift(seed, n, uniform):
    rng = np.random.default_rng(seed)
    x, a = cloud(rng, n)
    if uniform:
        a = None
    t = rng.uniform(-10, 10, 2)
    res = transport(x, a, x + t, a, p=2, solver="exact")
    w = np.full(n, 1.0 / n) if a is None else a / a.sum()
    assert res.cost == pytest.approx(t @ t, rel=1e-12)
    np.testing.assert_allclose(res.gradient, -2.0 * w[:, None] * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.barycenter, x + t, rtol=0, atol=1e-10)


def test_translation_on_pixel_grid_cost():
    # plans between grids are degenerate ties in general; the cost is not
    ii, jj = np.mgrid[:12, :9]
    x = np.column_stack([jj.ravel() + 0.5, ii.ravel() + 0.5])
    res = transport(x, None, x + [3.0, -2.0], None, p=2, solver="exact")
    assert res.cost == pytest.approx(13.0, rel=1e-12)


@settings(deadline=None, max_examples=15)
@given(seeds, st.integers(1, 30), st.sampled_from([1, 2]))
def test_identical_distributions_cost_nothing(seed, n, p):
    rng = np.random.default_rng(seed)
    x, a = cloud(rng, n)
    res = transport(x, a, x, a, p=p, solver="exact")
    assert res.cost == 0.0
    np.testing.assert_array_equal(res.gradient, 0.0)
    np.testing.assert_allclose(res.barycenter, x, rtol=0, atol=1e-12)


@settings(deadline=None, max_examples=15)
@given(seeds, st.integers(1, 25), st.integers(1, 25))
def test_w1_on_a_line_matches_pot_1d(seed, n, m):
    rng = np.random.default_rng(seed)
    origin = rng.uniform(0, 50, 2)
    angle = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)])
    s, a = rng.uniform(-30, 30, n), rng.uniform(0.1, 1, n)
    r, b = rng.uniform(-30, 30, m), rng.uniform(0.1, 1, m)
    x = origin + s[:, None] * direction
    y = origin + r[:, None] * direction
    res = transport(x, a, y, b, p=1, solver="exact")
    ref = ot.wasserstein_1d(s, r, a / a.sum(), b / b.sum(), p=1)
    assert res.cost == pytest.approx(float(ref), rel=1e-9, abs=1e-12)


def test_sinkhorn_cost_tends_to_exact():
    rng = np.random.default_rng(3)
    x, a = cloud(rng, 30, scale=30)
    y, b = cloud(rng, 40, scale=30)
    exact = transport(x, a, y, b, solver="exact").cost
    costs = [
        transport(x, a, y, b, solver="sinkhorn", epsilon=e).cost for e in (16, 4, 1, 0.25, 0.05)
    ]
    gaps = np.array(costs) / exact - 1.0
    # the primal cost of the entropic plan decreases with ε (up to the marginal tolerance)
    assert np.all(np.diff(gaps) < 1e-9), gaps
    assert gaps[0] > 1e-3  # the test can see a gap at all
    assert abs(gaps[-1]) < 5e-5, gaps


@settings(deadline=None, max_examples=10)
@given(seeds, st.integers(2, 40), st.integers(2, 40), st.sampled_from([1, 2]))
def test_sinkhorn_marginals_hold(seed, n, m, p):
    rng = np.random.default_rng(seed)
    # on a 20-unit cloud at this blur some problems need ~30k sweeps (seed 36126100, 16 × 33):
    # a cap, not a bug; 8 units keeps every case well inside max_iter
    x, a = cloud(rng, n, scale=8.0)
    y, b = cloud(rng, m, scale=8.0)
    res = transport(x, a, y, b, p=p, solver="sinkhorn", blur=0.7)
    assert res.converged
    P = np.asarray(res.plan)
    assert np.all(P >= 0)
    rows_err = np.abs(P.sum(axis=1) - a / a.sum()).sum()
    cols_err = np.abs(P.sum(axis=0) - b / b.sum()).sum()
    assert max(rows_err, cols_err) <= 1e-6
    assert res.error == pytest.approx(max(rows_err, cols_err), rel=1e-6, abs=1e-15)


@settings(deadline=None, max_examples=8)
@given(seeds, st.sampled_from([1, 2]))
def test_sinkhorn_plan_matches_pot_log_domain(seed, p):
    rng = np.random.default_rng(seed)
    x, a = cloud(rng, 15, scale=10)
    y, b = cloud(rng, 12, scale=10)
    a, b = a / a.sum(), b / b.sum()
    eps = 3.0 if p == 2 else 1.0
    res = transport(x, a, y, b, p=p, solver="sinkhorn", epsilon=eps, tol=1e-12)
    C = ot.dist(x, y, metric="sqeuclidean" if p == 2 else "euclidean")
    ref = ot.sinkhorn(a, b, C, eps, method="sinkhorn_log", numItermax=100_000, stopThr=1e-13)
    np.testing.assert_allclose(res.plan, ref, rtol=0, atol=1e-10)
    assert res.cost == pytest.approx(float(np.sum(ref * C)), rel=1e-8)


@settings(deadline=None, max_examples=10)
@given(seeds, st.sampled_from([1, 2]), st.sampled_from(["exact", "sinkhorn"]))
def test_permuting_samples_permutes_gradients(seed, p, solver):
    rng = np.random.default_rng(seed)
    x, a = cloud(rng, 11)
    y, b = cloud(rng, 9)
    opts = {"blur": 3.0} if solver == "sinkhorn" else {}  # well-conditioned; the property is order
    ref = transport(x, a, y, b, p=p, solver=solver, **opts)
    sigma, tau = rng.permutation(len(x)), rng.permutation(len(y))
    res = transport(x[sigma], a[sigma], y[tau], b[tau], p=p, solver=solver, **opts)
    atol = 1e-12 if solver == "exact" else 1e-6
    np.testing.assert_allclose(res.gradient, ref.gradient[sigma], rtol=0, atol=atol)
    np.testing.assert_allclose(res.barycenter, ref.barycenter[sigma], rtol=0, atol=atol * 100)
    assert res.cost == pytest.approx(ref.cost, rel=1e-9)


@pytest.mark.parametrize("p", [1, 2])
def test_sinkhorn_warm_start_same_answer_fewer_iterations(p):
    rng = np.random.default_rng(7)
    x, a = cloud(rng, 120, scale=40)
    y, b = cloud(rng, 150, scale=40)
    first = transport(x, a, y, b, p=p, solver="sinkhorn", blur=1.0)
    x2 = x + rng.normal(0, 0.2, x.shape)  # the next iteration's slightly moved source
    cold = transport(x2, a, y, b, p=p, solver="sinkhorn", blur=1.0)
    warm = transport(x2, a, y, b, p=p, solver="sinkhorn", blur=1.0, warm_start=first.state)
    assert cold.converged and warm.converged
    assert warm.iterations < 0.8 * cold.iterations, (warm.iterations, cold.iterations)
    assert warm.cost == pytest.approx(cold.cost, rel=1e-5)
    scale = np.abs(cold.gradient).max()
    np.testing.assert_allclose(warm.gradient, cold.gradient, rtol=0, atol=1e-4 * scale)


def test_warm_start_survives_a_source_of_another_size():
    rng = np.random.default_rng(8)
    x, a = cloud(rng, 50)
    y, b = cloud(rng, 60)
    first = transport(x, a, y, b, solver="sinkhorn")
    res = transport(x[:40], a[:40], y, b, solver="sinkhorn", warm_start=first.state)
    ref = transport(x[:40], a[:40], y, b, solver="sinkhorn")
    assert res.converged
    assert res.cost == pytest.approx(ref.cost, rel=1e-5)


def test_exact_warm_start_same_answer():
    rng = np.random.default_rng(9)
    x, a = cloud(rng, 40)
    y, b = cloud(rng, 50)
    first = transport(x, a, y, b, solver="exact")
    assert isinstance(first.state, DualPotentials)
    x2 = x + rng.normal(0, 0.1, x.shape)
    warm = transport(x2, a, y, b, solver="exact", warm_start=first.state)
    cold = transport(x2, a, y, b, solver="exact")
    assert warm.cost == pytest.approx(cold.cost, rel=1e-12)


def test_epsilon_and_blur():
    rng = np.random.default_rng(4)
    x, a = cloud(rng, 10)
    y, b = cloud(rng, 12)
    r_blur = transport(x, a, y, b, p=2, solver="sinkhorn", blur=2.0)
    r_eps = transport(x, a, y, b, p=2, solver="sinkhorn", epsilon=4.0)
    assert r_blur.epsilon == 4.0 and r_eps.epsilon == 4.0
    np.testing.assert_allclose(r_blur.plan, r_eps.plan, atol=1e-12)
    assert transport(x, a, y, b, p=1, solver="sinkhorn", blur=2.0).epsilon == 2.0
    with pytest.raises(ValueError, match="not both"):
        transport(x, a, y, b, solver="sinkhorn", blur=1.0, epsilon=1.0)
    for bad in ({"blur": 0.0}, {"epsilon": -1.0}, {"epsilon": np.nan}, {"scaling": 1.0}):
        with pytest.raises(ValueError):
            transport(x, a, y, b, solver="sinkhorn", **bad)


def test_exact_plan_and_report():
    rng = np.random.default_rng(5)
    x, a = cloud(rng, 20)
    y, b = cloud(rng, 25)
    res = transport(x, a, y, b, solver="exact")
    assert res.solver == "exact" and res.converged and res.p == 2
    assert res.plan.format == "csr"
    assert res.error <= 1e-12
    C = ot.dist(x, y)
    assert res.cost == pytest.approx(float(ot.emd2(a / a.sum(), b / b.sum(), C)), rel=1e-12)


def test_exact_non_convergence_raises():
    rng = np.random.default_rng(6)
    x, a = cloud(rng, 60)
    y, b = cloud(rng, 60)
    with pytest.raises(RuntimeError, match="numItermax"):
        transport(x, a, y, b, solver="exact", num_iter_max=5)


def test_sinkhorn_non_convergence_warns():
    rng = np.random.default_rng(6)
    x, a = cloud(rng, 30)
    y, b = cloud(rng, 30)
    with pytest.warns(TransportConvergenceWarning, match="marginal error"):
        res = transport(x, a, y, b, solver="sinkhorn", blur=0.1, max_iter=20)
    assert not res.converged
    assert res.error > 1e-7


def test_sinkhorn_zero_mass_samples():
    rng = np.random.default_rng(10)
    x, a = cloud(rng, 12)
    y, b = cloud(rng, 14)
    a[[2, 5]] = 0.0
    b[[0, 13]] = 0.0
    res = transport(x, a, y, b, solver="sinkhorn")
    ref = transport(
        np.delete(x, [2, 5], 0), np.delete(a, [2, 5]), y[1:13], b[1:13], solver="sinkhorn"
    )
    P = np.asarray(res.plan)
    assert np.all(P[[2, 5]] == 0) and np.all(P[:, [0, 13]] == 0)
    np.testing.assert_allclose(np.delete(P, [2, 5], 0)[:, 1:13], ref.plan, atol=1e-12)
    np.testing.assert_array_equal(res.gradient[[2, 5]], 0.0)
    np.testing.assert_array_equal(res.barycenter[[2, 5]], x[[2, 5]])


def test_auto_uses_exact_on_small_problems():
    rng = np.random.default_rng(11)
    x, a = cloud(rng, 30)
    y, b = cloud(rng, 30)
    first = transport(x, a, y, b, tol=1e-6, blur=1.0)
    assert first.solver == "exact"
    res = transport(x, a, y, b, tol=1e-6, blur=1.0, warm_start=first.state)
    assert res.solver == "exact" and res.cost == pytest.approx(first.cost, rel=1e-12)
    with pytest.raises(TypeError):
        transport(x, a, y, b, solver="exact", blur=1.0)


def test_masses_are_renormalised():
    rng = np.random.default_rng(12)
    x, a = cloud(rng, 10)
    y, b = cloud(rng, 8)
    ref = transport(x, a / a.sum(), y, b / b.sum(), solver="exact")
    res = transport(x, 3.0 * a, y, 0.25 * b, solver="exact")
    assert res.cost == pytest.approx(ref.cost, rel=1e-12)
    np.testing.assert_allclose(res.gradient, ref.gradient, atol=1e-12)


@settings(deadline=None, max_examples=10)
@given(seeds, st.sampled_from([1, 2]))
def test_plan_gradient_dense_sparse_and_loop_agree(seed, p):
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    x, _ = cloud(rng, 6)
    y, _ = cloud(rng, 5)
    y[2] = x[1]  # a coincident pair: contributes nothing for p = 1
    P = rng.uniform(0, 1, (6, 5)) * (rng.random((6, 5)) < 0.6)
    P[3] = 0.0  # an empty row
    g_d, bary_d, c_d = plan_gradient(x, y, P, p)
    g_s, bary_s, c_s = plan_gradient(x, y, sp.csr_matrix(P), p)
    g_ref, c_ref = np.zeros_like(x), 0.0
    for i in range(6):
        for j in range(5):
            d = x[i] - y[j]
            r = np.hypot(*d)
            c_ref += P[i, j] * r**p
            if p == 2:
                g_ref[i] += 2 * P[i, j] * d
            elif r > 0:
                g_ref[i] += P[i, j] * d / r
    for g, bary, c in ((g_d, bary_d, c_d), (g_s, bary_s, c_s)):
        np.testing.assert_allclose(g, g_ref, atol=1e-12)
        assert c == pytest.approx(c_ref, rel=1e-12)
        np.testing.assert_allclose(bary[3], x[3])
        k = int(np.argmax(P.sum(1)))  # a non-empty row
        np.testing.assert_allclose(bary[k], P[k] @ y / P[k].sum(), atol=1e-12)
    assert marginal_error(P, P.sum(1), P.sum(0)) == pytest.approx(0.0, abs=1e-14)


GOOD = np.array([[0.0, 0.0], [1.0, 1.0]])


@pytest.mark.parametrize(
    "x, a, y, b, kwargs, message",
    [
        (np.zeros((0, 2)), None, GOOD, None, {}, "source distribution is empty"),
        (GOOD, None, np.zeros((0, 2)), None, {}, "target distribution is empty"),
        (GOOD, [0.0, 0.0], GOOD, None, {}, "source distribution is empty"),
        (GOOD, None, GOOD, [0.0, 0.0], {}, "target distribution is empty"),
        ([[np.nan, 0.0], [1.0, 1.0]], None, GOOD, None, {}, "source positions contain NaN"),
        (GOOD, None, [[np.inf, 0.0], [1.0, 1.0]], None, {}, "target positions contain NaN"),
        (GOOD, [1.0, -0.5], GOOD, None, {}, "source masses must be finite and non-negative"),
        (GOOD, None, GOOD, [np.nan, 1.0], {}, "target masses must be finite"),
        (np.zeros((2, 3)), None, GOOD, None, {}, r"source positions must have shape \(N, 2\)"),
        (GOOD, None, np.zeros(4), None, {}, r"target positions must have shape \(N, 2\)"),
        (GOOD, [1.0, 1.0, 1.0], GOOD, None, {}, r"source masses must have shape \(2,\)"),
        (GOOD, None, GOOD, None, {"solver": "magic"}, "unknown solver"),
        (GOOD, None, GOOD, None, {"p": 3}, "p must be 1 or 2"),
        (GOOD, None, GOOD, None, {"p": True}, "p must be 1 or 2"),
    ],
)
@pytest.mark.parametrize("solver", ["exact", "sinkhorn", "auto"])
def test_bad_input_refused(x, a, y, b, kwargs, message, solver):
    kwargs = {"solver": solver, **kwargs}
    with pytest.raises(ValueError, match=message):
        transport(x, a, y, b, **kwargs)


def test_sinkhorn_refuses_huge_dense_problem():
    x = np.zeros((10, 2))
    with pytest.raises(ValueError, match="too large"):
        transport(x, None, x + 1, None, solver="sinkhorn", max_entries=50)


def test_sinkhorn_recovers_from_a_bad_warm_start():
    # a potential far off makes a whole kernel column underflow: the solver must
    # fall back to a log-domain update instead of dividing by zero
    rng = np.random.default_rng(13)
    x, a = cloud(rng, 25)
    y, b = cloud(rng, 30)
    ref = transport(x, a, y, b, solver="sinkhorn", blur=0.5)
    g = ref.state.g.copy()
    g[[0, 7]] -= 1e5
    bad = DualPotentials(np.zeros(25), g, ref.state.epsilon)
    res = transport(x, a, y, b, solver="sinkhorn", blur=0.5, warm_start=bad)
    assert res.converged and np.all(np.isfinite(res.plan))
    assert res.cost == pytest.approx(ref.cost, rel=1e-5)
