"""W1 transport: common-mass reduction, exact and multiscale paths (otsil.ot.w1)."""

from __future__ import annotations

import numpy as np
import ot
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter
from scipy.spatial.distance import cdist

from otsil.ot import marginal_error, plan_gradient, transport
from otsil.ot.w1 import common_mass_reduction, transport_w1


def emd_cost(x, a, y, b):
    a, b = np.asarray(a) / np.sum(a), np.asarray(b) / np.sum(b)
    return float(ot.emd2(a, b, cdist(x, y), numItermax=10**8))


def grid_points(rng, side, n):
    cells = rng.choice(side * side, size=n, replace=False)
    return np.column_stack([cells % side + 0.5, cells // side + 0.5])


def disc(res, cx, cy, r):
    yy, xx = np.mgrid[:res, :res] + 0.5
    i, j = np.nonzero((xx - cx) ** 2 + (yy - cy) ** 2 < r * r)
    return np.column_stack([j + 0.5, i + 0.5])


def blob(res, cx, cy, r, k, amp):
    yy, xx = np.mgrid[:res, :res] + 0.5
    th = np.arctan2(yy - cy, xx - cx)
    inside = np.hypot(xx - cx, yy - cy) < r * (1 + amp * np.cos(k * th))
    i, j = np.nonzero(inside)
    return np.column_stack([j + 0.5, i + 0.5])


@settings(deadline=None, max_examples=15)
@given(st.integers(0, 2**31 - 1), st.integers(5, 40), st.integers(5, 40))
def test_reduction_is_exact_on_grids(seed, n, m):
    # overlapping supports on a 8x8 grid, random masses (different per side)
    rng = np.random.default_rng(seed)
    x, y = grid_points(rng, 8, n), grid_points(rng, 8, m)
    a, b = rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, m)
    r = transport_w1(x, a, y, b)
    assert r.solver == "w1-exact"
    assert r.cost == pytest.approx(emd_cost(x, a, y, b), rel=1e-12, abs=1e-14)
    assert marginal_error(r.plan, a / a.sum(), b / b.sum()) < 1e-12
    _, _, plan_cost = plan_gradient(x, y, r.plan, 1)
    assert plan_cost == pytest.approx(r.cost, rel=1e-12, abs=1e-14)


def test_reduction_keeps_min_mass_at_coincident_points():
    x = np.array([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5]])
    y = np.array([[1.5, 0.5], [0.5, 0.5], [5.5, 0.5]])
    a = np.array([0.5, 0.3, 0.2])
    b = np.array([0.1, 0.6, 0.3])
    red = common_mass_reduction(x, a, y, b)
    kept = {
        (i, j): w for i, j, w in zip(red.kept_source, red.kept_target, red.kept_mass, strict=True)
    }
    assert kept == {(0, 1): pytest.approx(0.5), (1, 0): pytest.approx(0.1)}
    assert red.source.tolist() == [1, 2] and red.target.tolist() == [1, 2]
    assert red.source_mass.tolist() == pytest.approx([0.2, 0.2])
    assert red.target_mass.tolist() == pytest.approx([0.1, 0.3])
    assert red.remainder == pytest.approx(0.4)


def test_duplicate_samples_and_float_noise_are_merged():
    rng = np.random.default_rng(3)
    x = grid_points(rng, 6, 20)
    y = np.concatenate([x[:10], grid_points(rng, 6, 12)])
    x = np.concatenate([x, x[:3]])  # duplicated source samples
    y_noisy = y + rng.uniform(-1e-12, 1e-12, y.shape)  # another float path
    a, b = rng.uniform(0.2, 1.0, len(x)), rng.uniform(0.2, 1.0, len(y))
    ref = emd_cost(x, a, y, b)
    r = transport_w1(x, a, y_noisy, b)
    assert r.cost == pytest.approx(ref, rel=1e-9)
    assert marginal_error(r.plan, a / a.sum(), b / b.sum()) < 1e-12


def test_gradient_matches_finite_differences_at_generic_points():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 10, (12, 2)), rng.uniform(0, 10, (9, 2))
    a, b = rng.uniform(0.5, 1.0, 12), rng.uniform(0.5, 1.0, 9)
    r = transport_w1(x, a, y, b)
    h = 1e-6
    fd = np.zeros_like(x)
    for i in range(len(x)):
        for k in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            fd[i, k] = (emd_cost(xp, a, y, b) - emd_cost(xm, a, y, b)) / (2 * h)
    np.testing.assert_allclose(r.gradient, fd, atol=1e-7)


def test_collinear_points_match_pot_1d():
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 20, 30).round(), rng.uniform(5, 25, 25).round()  # shared values
    a, b = rng.uniform(0.1, 1.0, 30), rng.uniform(0.1, 1.0, 25)
    a, b = a / a.sum(), b / b.sum()
    d = np.array([0.6, 0.8])
    r = transport_w1(u[:, None] * d + 3.0, a, v[:, None] * d + 3.0, b)
    assert r.cost == pytest.approx(float(ot.wasserstein_1d(u, v, a, b, p=1)), rel=1e-12)


def test_disjoint_shapes():
    x = disc(40, 8.0, 9.0, 5.0)
    y = disc(40, 30.0, 28.0, 6.0)
    r = transport_w1(x, None, y, None)
    assert r.cost == pytest.approx(emd_cost(x, np.ones(len(x)), y, np.ones(len(y))), rel=1e-12)


def test_identical_distributions_cost_nothing():
    x = disc(20, 10.0, 10.0, 6.0)
    r = transport_w1(x, None, x[::-1], None)
    assert r.cost == 0.0 and not r.gradient.any()
    np.testing.assert_allclose(r.barycenter, x, rtol=1e-14)


def smoothed(points, g, res):
    ij = np.floor(points).astype(int)
    out = np.zeros((2, res, res))
    for k in range(2):
        np.add.at(out[k], (ij[:, 1], ij[:, 0]), g[:, k])
        out[k] = gaussian_filter(out[k], 1.5)
    return out.ravel()


@pytest.mark.parametrize(
    "source",
    [
        blob(64, 33.0, 31.0, 20.0, 5, 0.2),  # shifted, other shape, more pixels
        blob(64, 32.0, 32.0, 18.5, 9, 0.06),  # local slivers, nearly equal pixel count
    ],
)
def test_multiscale_path_near_exact(source):
    y = disc(64, 32.0, 32.0, 19.0)
    exact = transport_w1(source, None, y, None)
    fast = transport_w1(source, None, y, None, exact_max_entries=0, coarse_max_entries=400)
    assert exact.solver == "w1-exact" and fast.solver == "w1-multiscale"
    assert fast.levels >= 3  # several grid levels were used
    a, b = np.full(len(source), 1 / len(source)), np.full(len(y), 1 / len(y))
    assert marginal_error(fast.plan, a, b) < 1e-12
    g, _, plan_cost = plan_gradient(source, y, fast.plan, 1)
    # the returned plan is feasible, so its cost is an upper bound; measured ≤ 0.1% above
    assert exact.cost - 1e-12 <= plan_cost <= exact.cost * 1.005
    assert fast.cost == pytest.approx(plan_cost, rel=2e-3)
    s_fast, s_exact = smoothed(source, fast.gradient, 64), smoothed(source, exact.gradient, 64)
    cos = s_fast @ s_exact / np.linalg.norm(s_fast) / np.linalg.norm(s_exact)
    assert cos > 0.99


def pooled(mask, k):
    """``mask`` pooled k×k: cell mass centroids and masses (the pixel strategy's target)."""
    from otsil.distribution import coarsen_mask

    return coarsen_mask(mask, k)


@pytest.mark.parametrize(
    "budget", [dict(), dict(max_rounds=1, level_rounds=1), dict(max_nodes=300)]
)
def test_multiscale_on_pooled_target_near_exact(budget):
    # the pixel strategy's case: source pixel centres at spacing 2, target pooled 2×2
    # (non-uniform masses on the boundary cells, centroids off the lattice), overlapping
    yy, xx = np.mgrid[:96, :96] + 0.5
    target = np.hypot(xx - 50, (yy - 46) * 1.4) < 30
    x = disc(48, 23.0, 24.0, 15.0) * 2.0
    y, b = pooled(target, 2)
    exact = transport_w1(x, None, y, b, exact_max_entries=10**9)
    fast = transport_w1(x, None, y, b, exact_max_entries=0, coarse_max_entries=300, **budget)
    assert exact.solver == "w1-exact" and fast.solver == "w1-multiscale"
    a = np.full(len(x), 1 / len(x))
    assert marginal_error(fast.plan, a, b / b.sum()) < 1e-12  # feasible whatever the budget
    _, _, plan_cost = plan_gradient(x, y, fast.plan, 1)
    # an upper bound (feasible plan); measured +0.24% at the defaults, +2.7% with one
    # pricing round per level, +0.8% with the refinement stopped by max_nodes
    assert exact.cost - 1e-12 <= plan_cost <= exact.cost * (1.005 if not budget else 1.05)
    assert fast.cost == pytest.approx(plan_cost, rel=1e-9, abs=fast.cost_error_bound)


def test_without_the_plan_the_solution_is_the_same():
    """``return_plan=False`` (the pixel strategy's call) skips only the plan's assembly."""
    x = blob(48, 20.0, 23.0, 14.0, 5, 0.2)
    y = disc(48, 28.0, 24.0, 13.0)
    kw = dict(p=1, solver="w1", exact_max_entries=0, coarse_max_entries=300)
    with_plan, without = (
        transport(x, None, y, None, **kw),
        transport(x, None, y, None, return_plan=False, **kw),
    )
    assert with_plan.solver == "w1-multiscale" and with_plan.plan is not None
    assert without.plan is None
    assert without.cost == with_plan.cost and without.error == with_plan.error
    np.testing.assert_array_equal(without.gradient, with_plan.gradient)


@pytest.mark.parametrize("name", ["max_rounds", "level_rounds", "max_nodes"])
def test_round_and_node_budgets_must_be_positive_integers(name):
    x = disc(16, 8.0, 8.0, 4.0)
    for bad in (0, 1.5):
        with pytest.raises(ValueError, match=name):
            transport_w1(x, None, x + 1.0, None, **{name: bad})


def test_deterministic():
    x = blob(48, 24.0, 23.0, 15.0, 5, 0.2)
    y = disc(48, 24.0, 24.0, 14.0)
    kw = dict(exact_max_entries=0, coarse_max_entries=300)
    r1, r2 = transport_w1(x, None, y, None, **kw), transport_w1(x, None, y, None, **kw)
    assert r1.cost == r2.cost
    np.testing.assert_array_equal(r1.gradient, r2.gradient)
    assert (r1.plan != r2.plan).nnz == 0


def test_transport_auto_routes_p1_to_w1():
    x = disc(24, 12.0, 12.0, 7.0)
    y = disc(24, 13.0, 12.0, 7.0)
    r = transport(x, None, y, None, p=1, solver="auto", warm_start=object(), tol=1e-3)
    assert r.solver.startswith("w1-") and r.converged and r.p == 1
    assert r.cost == pytest.approx(emd_cost(x, np.ones(len(x)), y, np.ones(len(y))), rel=1e-12)
    # error is the plan's L1 marginal error (exact up to round-off); the exact path's cost is W1
    ones = np.full(len(x), 1 / len(x)), np.full(len(y), 1 / len(y))
    assert r.error == pytest.approx(marginal_error(r.plan, *ones), abs=1e-15) and r.error < 1e-12
    assert r.cost_error_bound == 0.0


def test_bad_input():
    with pytest.raises(ValueError, match="target distribution is empty"):
        transport_w1(np.zeros((2, 2)), None, np.zeros((0, 2)), None)
    with pytest.raises(ValueError, match="atol"):
        transport_w1(np.zeros((2, 2)), None, np.ones((2, 2)), None, atol=0.0)
