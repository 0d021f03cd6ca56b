"""Tests of the multiscale Sinkhorn solver against exact OT and invariances."""

from __future__ import annotations

import numpy as np
import ot
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter

from otsil.ot.multiscale import MultiscaleState, solve_multiscale


def _disk_mask(res, cx, cy, r):
    yy, xx = np.mgrid[:res, :res] + 0.5
    return (xx - cx) ** 2 + (yy - cy) ** 2 < r * r


def _pixels(mask):
    i, j = np.nonzero(mask)
    return np.column_stack([j + 0.5, i + 0.5]).astype(float)


def _exact(x, y, p):
    a = np.full(len(x), 1 / len(x))
    b = np.full(len(y), 1 / len(y))
    m = ot.dist(x, y, metric="sqeuclidean" if p == 2 else "euclidean")
    plan = ot.emd(a, b, m, numItermax=10**8)
    return plan, float((plan * m).sum())


def _smoothed_field(x, grad, res, sigma=1.5):
    """Splat a per-sample field on the pixel grid and blur it (plans are not unique)."""
    ij = np.clip(np.floor(x).astype(int), 0, res - 1)
    out = np.zeros((2, res, res))
    for k in range(2):
        np.add.at(out[k], (ij[:, 1], ij[:, 0]), grad[:, k])
        out[k] = gaussian_filter(out[k], sigma)
    return out.ravel()


def _cos(u, v):
    return float(u @ v / np.linalg.norm(u) / np.linalg.norm(v))


@pytest.fixture(scope="module")
def overlap_problem():
    rng = np.random.default_rng(0)
    res = 64
    y = _pixels(_disk_mask(res, 36, 30, 14))
    src = _pixels(_disk_mask(res, 26, 34, 12))
    x = src[rng.integers(0, len(src), 500)] + rng.uniform(-0.5, 0.5, (500, 2))
    return x, y, res


@pytest.mark.parametrize("p", [2, 1])
def test_agrees_with_exact_emd(overlap_problem, p):
    x, y, res = overlap_problem
    plan, cost = _exact(x, y, p)
    r = solve_multiscale(x, None, y, None, p=p, blur=1.0 if p == 2 else 0.25)
    assert r.converged and r.error <= 1e-2
    assert abs(r.cost / cost - 1) < 0.02
    if p == 2:
        g_ex = 2 * (x / len(x) - plan @ y)
    else:
        d = x[:, None, :] - y[None, :, :]
        n = np.linalg.norm(d, axis=2)
        g_ex = np.einsum("ij,ijk->ik", np.divide(plan, n, out=np.zeros_like(n), where=n > 0), d)
    cos = _cos(_smoothed_field(x, r.gradient, res), _smoothed_field(x, g_ex, res))
    assert cos > (0.99 if p == 2 else 0.95)


def test_marginals_and_gradient_formula(overlap_problem):
    x, y, _ = overlap_problem
    a = np.linspace(1, 2, len(x))
    a /= a.sum()
    r = solve_multiscale(x, a, y, None)
    rows = np.asarray(r.plan.sum(axis=1)).ravel()
    cols = np.asarray(r.plan.sum(axis=0)).ravel()
    np.testing.assert_allclose(rows, a, rtol=1e-10)
    assert np.abs(cols - 1 / len(y)).sum() == pytest.approx(r.error, rel=1e-6)
    assert r.error <= 1e-2
    np.testing.assert_allclose(r.gradient, 2 * (a[:, None] * x - r.plan @ y), atol=1e-12)
    np.testing.assert_allclose(r.barycenter, (r.plan @ y) / a[:, None], atol=1e-9)
    d = x[r.plan.nonzero()[0]] - y[r.plan.nonzero()[1]]
    assert r.cost == pytest.approx(float(r.plan.data @ (d**2).sum(1)), rel=1e-9)


@settings(deadline=None, max_examples=8)
@given(tx=st.floats(-40, 40), ty=st.floats(-40, 40), seed=st.integers(0, 2**16))
def test_translation(tx, ty, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 60, (400, 2))
    t = np.array([tx, ty])
    r = solve_multiscale(x, None, x + t, None, blur=0.5)
    assert r.cost == pytest.approx(t @ t, abs=0.05 * max(t @ t, 1.0) + 0.3)
    err = np.linalg.norm(r.barycenter - (x + t), axis=1)
    assert np.median(err) < 0.5


def test_warm_start_reproduces_cold(overlap_problem):
    x, y, _ = overlap_problem
    r = solve_multiscale(x, None, y, None, tol=1e-3)
    assert isinstance(r.state, MultiscaleState)
    x2 = x + 0.1 * (r.barycenter - x)
    warm = solve_multiscale(x2, None, y, None, tol=1e-3, warm_start=r.state)
    cold = solve_multiscale(x2, None, y, None, tol=1e-3)
    assert warm.state.target is r.state.target  # the target's pyramid was reused
    assert warm.converged and cold.converged
    assert warm.cost == pytest.approx(cold.cost, rel=1e-9)
    np.testing.assert_allclose(
        warm.gradient, cold.gradient, atol=1e-9 * np.abs(cold.gradient).max()
    )
    # a warm start for another target is ignored, not misused
    other = solve_multiscale(x2, None, y[::2], None, tol=1e-3, warm_start=r.state)
    assert other.state.target is not r.state.target
    assert other.converged


@pytest.mark.parametrize("blur", [0.5, 0.25])
def test_sub_pixel_blur_on_pixel_grids_stays_finite(blur):
    """Blurs below a pixel used to underflow to NaN costs on pixel grids."""
    y = _pixels(_disk_mask(96, 50, 44, 20))
    x = _pixels(_disk_mask(96, 40, 50, 17))
    plan, exact = _exact(x, y, 2)
    r = solve_multiscale(x, None, y, None, blur=blur, max_iter=500)
    assert np.isfinite(r.cost) and np.isfinite(r.error)
    assert np.all(np.isfinite(r.gradient))
    rows = np.asarray(r.plan.sum(axis=1)).ravel()
    np.testing.assert_allclose(rows, 1 / len(x), rtol=1e-9)
    cols = np.asarray(r.plan.sum(axis=0)).ravel()
    assert np.abs(cols - 1 / len(y)).sum() == pytest.approx(r.error, rel=1e-6)
    assert r.converged == (r.error <= 1e-2)
    # the entropic plan's cost is the exact one plus about ε per unit mass (its target
    # marginal is only within tol, so it may also fall slightly below)
    assert abs(r.cost - exact) <= 5e-3 * exact + 1.5 * blur**2


def test_over_relaxation_matches_plain_sinkhorn(overlap_problem):
    x, y, _ = overlap_problem
    plain = solve_multiscale(x, None, y, None, tol=1e-4, omega=1.0, max_iter=3000)
    fast = solve_multiscale(x, None, y, None, tol=1e-4, omega=1.6, max_iter=3000)
    assert plain.converged and fast.converged
    assert fast.cost == pytest.approx(plain.cost, rel=1e-3)
    assert _cos(fast.gradient.ravel(), plain.gradient.ravel()) > 0.9999
    with pytest.raises(ValueError, match="omega"):
        solve_multiscale(x, None, y, None, omega=2.0)


def test_deterministic_and_permutation_equivariant(overlap_problem):
    x, y, _ = overlap_problem
    r1 = solve_multiscale(x, None, y, None)
    r2 = solve_multiscale(x, None, y, None)
    np.testing.assert_array_equal(r1.gradient, r2.gradient)
    perm = np.random.default_rng(1).permutation(len(x))
    r3 = solve_multiscale(x[perm], None, y, None)
    assert r3.cost == pytest.approx(r1.cost, rel=1e-6)
    np.testing.assert_allclose(
        r3.gradient, r1.gradient[perm], atol=1e-6 * np.abs(r1.gradient).max()
    )


def test_disjoint_far_apart():
    res = 256
    y = _pixels(_disk_mask(res, 200, 200, 10))
    x = _pixels(_disk_mask(res, 40, 50, 12))
    plan, cost = _exact(x, y, 2)
    r = solve_multiscale(x, None, y, None)
    assert r.cost == pytest.approx(cost, rel=1e-2)
    g_ex = 2 * (x / len(x) - plan @ y)
    assert _cos(r.gradient.ravel(), g_ex.ravel()) > 0.999


def test_bad_input():
    x = np.zeros((3, 2))
    with pytest.raises(ValueError, match="source"):
        solve_multiscale(np.zeros((0, 2)), None, x, None)
    with pytest.raises(ValueError, match="target"):
        solve_multiscale(x, None, np.zeros((0, 2)), None)
    with pytest.raises(ValueError, match="p must"):
        solve_multiscale(x, None, x, None, p=3)
    with pytest.raises(ValueError, match="blur"):
        solve_multiscale(x, None, x, None, blur=0)
    with pytest.raises(TypeError, match="warm_start"):
        solve_multiscale(x, None, x, None, warm_start={"f": 1})


def test_coarse_centroids_rounding_below_the_grid_origin():
    """Points stacked on an integer minimum: their weighted centroid rounds one ulp below it.

    The pixel strategy on a pooled grid puts sources exactly on integers; the next level then
    sent a negative cell index into ``np.bincount``.
    """
    from otsil.ot.grid import bin_points as _bin
    from otsil.ot.multiscale import _pyramid

    a = np.array([0.24101358788699498, 0.17960469817895763, 0.30893244991763863,
                  0.269544508892483, 0.0009047551239258222])  # fmt: skip
    x = np.full((5, 2), 504.0)
    c, _, _ = _bin(x, a, 2.0, np.floor(x.min(0)))
    assert np.all(c < 504.0)  # the premise: the centroid really is below the origin
    levels = _pyramid(x, a, [2.0, 4.0], np.floor(x.min(0)))
    assert levels is not None


def test_binned_target_is_a_coupling_close_to_the_unbinned_solve(overlap_problem):
    """The final-ε target binning (default at blur 1) against the solve that refines to points."""
    x, y, res = overlap_problem
    binned = solve_multiscale(x, None, y, None, blur=1.0)
    points = solve_multiscale(x, None, y, None, blur=1.0, target_cell=0)
    assert binned.plan.shape == points.plan.shape == (len(x), len(y))
    # a coupling of the points themselves: exact rows, columns within the reported error
    np.testing.assert_allclose(np.asarray(binned.plan.sum(axis=1)).ravel(), 1 / len(x), rtol=1e-9)
    cols = np.asarray(binned.plan.sum(axis=0)).ravel()
    assert np.abs(cols - 1 / len(y)).sum() == pytest.approx(binned.error, rel=1e-6)
    # binning adds blur, so it costs a little more, by no more than the cells' variance (2 px)
    assert points.cost < binned.cost < points.cost + 0.5
    cos = _cos(_smoothed_field(x, binned.gradient, res), _smoothed_field(x, points.gradient, res))
    assert cos > 0.999


def test_binned_source_is_a_coupling_close_to_the_points_solve():
    """``source_cell`` on a dense (pixel) source against the solve on its points."""
    yy, xx = np.mgrid[:96, :96] + 0.5
    src = (xx - 40) ** 2 / 30**2 + (yy - 50) ** 2 / 20**2 < 1
    tgt = (xx - 55) ** 2 + (yy - 45) ** 2 < 25**2
    x = np.column_stack([xx[src], yy[src]])
    y = np.column_stack([xx[tgt], yy[tgt]])
    binned = solve_multiscale(x, None, y, None, source_cell=2.0)
    points = solve_multiscale(x, None, y, None)
    rows = np.asarray(binned.plan.sum(axis=1)).ravel()
    np.testing.assert_allclose(rows, 1 / len(x), rtol=1e-9)
    cols = np.asarray(binned.plan.sum(axis=0)).ravel()
    assert np.abs(cols - 1 / len(y)).sum() == pytest.approx(binned.error, rel=1e-6)
    # the reported cost is that of the returned plan of the points
    d = x[binned.plan.nonzero()[0]] - y[binned.plan.nonzero()[1]]
    assert binned.cost == pytest.approx(float(binned.plan.data @ (d**2).sum(1)), rel=1e-9)
    # the gradient moves each point with its 2 px cell: 2 a_i (x_cell − ŷ_cell), the cell's
    # centroid and barycentre computed here from the plan
    ij = np.floor((x - np.floor(x.min(0))) / 2.0).astype(int)
    _, cell = np.unique(ij[:, 0] * 1000 + ij[:, 1], return_inverse=True)
    w = np.bincount(cell)
    xc = np.column_stack([np.bincount(cell, x[:, k]) for k in range(2)]) / w[:, None]
    py = binned.plan @ y * len(x)
    yc = np.column_stack([np.bincount(cell, py[:, k]) for k in range(2)]) / w[:, None]
    np.testing.assert_allclose(binned.gradient, 2 * (xc - yc)[cell] / len(x), atol=1e-12)
    assert points.cost < binned.cost < points.cost + 1.0
    cos = _cos(_smoothed_field(x, binned.gradient, 96), _smoothed_field(x, points.gradient, 96))
    assert cos > 0.999


def test_binned_source_keeps_a_translation_rigid():
    """A shifted copy of a pixel set: every binned point's gradient is −2 a t (no pull to the
    cell centres), as for the solve on the points."""
    yy, xx = np.mgrid[:64, :64] + 0.5
    src = (xx - 30) ** 2 + (yy - 32) ** 2 < 18**2
    x = np.column_stack([xx[src], yy[src]])
    t = np.array([6.0, -4.0])
    r = solve_multiscale(x, None, x + t, None, source_cell=2.0)
    # a cell of 4 pixels has offsets of 0.71 px from its centre: a pull to it would show
    np.testing.assert_allclose(r.barycenter, x + t, atol=0.25)
    np.testing.assert_allclose(r.gradient * len(x), np.broadcast_to(-2 * t, x.shape), atol=0.5)


def test_relative_blur_stops_early_and_stays_close():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 40, (1500, 2))
    y = rng.uniform(0, 40, (1700, 2)) + [150.0, 90.0]  # far apart: W2 ≈ 175 px
    full = solve_multiscale(x, None, y, None, blur=1.0)
    early = solve_multiscale(x, None, y, None, blur=1.0, relative_blur=0.05)
    assert full.epsilon == pytest.approx(1.0)
    assert early.epsilon > 16.0  # stopped at a blur of several pixels
    assert early.iterations < full.iterations
    assert early.cost == pytest.approx(full.cost, rel=0.01)
    assert _cos(early.gradient.ravel(), full.gradient.ravel()) > 0.999


def _two_discs(seed: int, n: int = 600):
    """Random points on one disc's pixels and the pixel centres of another, at 64²."""
    rng = np.random.default_rng(seed)
    cx, cy, r = rng.uniform(22, 42, 2), rng.uniform(22, 42, 2), rng.uniform(8, 13, 2)
    src = _pixels(_disk_mask(64, cx[0], cy[0], r[0]))
    x = src[rng.integers(0, len(src), n)] + rng.uniform(-0.5, 0.5, (n, 2))
    return x, _pixels(_disk_mask(64, cx[1], cy[1], r[1]))


@settings(deadline=None, max_examples=12)
@given(
    seed=st.integers(0, 2**16),
    source_cell=st.sampled_from([0.0, 2.0]),
    target_cell=st.sampled_from([None, 0.0]),
    prepare_final=st.booleans(),
)
def test_cost_error_bound_holds_against_exact(seed, source_cell, target_cell, prepare_final):
    x, y = _two_discs(seed)
    _, exact = _exact(x, y, 2)
    r = solve_multiscale(x, None, y, None, 2, error_bound=True, source_cell=source_cell,
                         target_cell=target_cell, prepare_final=prepare_final)  # fmt: skip
    assert r.cost_error_bound >= 0.0
    # the bound is cost minus a dual value: that value may not exceed the exact W2²
    assert r.cost - r.cost_error_bound <= exact * (1 + 1e-12)
    # and it is not vacuous: within the entropic blur (ε = 1 px²) of the true excess
    assert r.cost_error_bound <= max(r.cost - exact, 0.0) + 1.0


def test_cost_error_bound_holds_at_p1(overlap_problem):
    x, y, _ = overlap_problem
    _, exact = _exact(x, y, 1)
    r = solve_multiscale(x, None, y, None, 1, blur=0.25, error_bound=True)
    assert 0.0 <= r.cost - exact <= r.cost_error_bound <= 0.05 * exact


def test_cost_error_bound_is_only_computed_when_asked(overlap_problem):
    x, y, _ = overlap_problem
    assert solve_multiscale(x, None, y, None).cost_error_bound is None


def test_skipping_the_stage_before_the_final_one_stays_within_the_bound():
    x, y = _two_discs(7, n=1500)
    _, exact = _exact(x, y, 2)
    full = solve_multiscale(x, None, y, None, error_bound=True, source_cell=2.0,
                            prepare_final=True)  # fmt: skip
    skip = solve_multiscale(x, None, y, None, error_bound=True, source_cell=2.0)
    assert skip.iterations < full.iterations  # one ε stage fewer on the final level
    assert skip.converged and skip.epsilon == full.epsilon == pytest.approx(1.0)
    assert abs(skip.cost - full.cost) <= max(skip.cost_error_bound, full.cost_error_bound)
    assert skip.cost - skip.cost_error_bound <= exact
    assert _cos(skip.gradient.ravel(), full.gradient.ravel()) > 0.999
