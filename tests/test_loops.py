"""The compiled refinement loops (``otsil.ot._loops``) against their numpy formulation.

``tests/multiscale_reference.py`` keeps the multiscale solver's refinement as
it was written in numpy passes before the loops were compiled; both compute
the same pairs in the same order, so supports must agree exactly and
potentials to rounding.
"""

from __future__ import annotations

import multiscale_reference as ref
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import otsil.ot.multiscale as ms
from otsil.ot import _loops
from otsil.ot.grid import bin_points


def _pixels_of_disk(res, cx, cy, r):
    yy, xx = np.mgrid[:res, :res] + 0.5
    inside = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
    i, j = np.nonzero(inside)
    return np.column_stack([j + 0.5, i + 0.5]).astype(float)


def _problem(seed, n=400, zero_mass=False):
    rng = np.random.default_rng(seed)
    y = _pixels_of_disk(48, 28, 22, 11)
    x = rng.uniform(8, 36, (n, 2))
    a = rng.uniform(0.5, 1.5, n)
    if zero_mass:
        a[rng.random(n) < 0.2] = 0.0
    return x, a / a.sum(), y, np.full(len(y), 1 / len(y))


def _with_reference(monkeypatch):
    for name in ("_refine", "_refine_source", "_converged_coarse"):
        monkeypatch.setattr(ms, name, getattr(ref, name))


@pytest.mark.parametrize(
    "p, options, zero_mass",
    [
        (2, {}, False),
        (2, {"source_cell": 2.0}, False),
        (2, {"target_cell": 0.0, "blur": 0.7}, True),
        (1, {"blur": 0.5}, False),
    ],
)
def test_solve_matches_the_numpy_refinement(monkeypatch, p, options, zero_mass):
    x, a, y, b = _problem(1, zero_mass=zero_mass)
    fast = ms.solve_multiscale(x, a, y, b, p, **options)
    with monkeypatch.context() as m:
        _with_reference(m)
        slow = ms.solve_multiscale(x, a, y, b, p, **options)
    assert fast.iterations == slow.iterations
    assert fast.cost == pytest.approx(slow.cost, rel=1e-12)
    scale = abs(slow.gradient).max()
    np.testing.assert_allclose(fast.gradient, slow.gradient, rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(fast.plan.indices, slow.plan.indices)
    np.testing.assert_allclose(fast.plan.data, slow.plan.data, rtol=1e-10)


def _levels(seed, n, m):
    """A fine and a coarse level of each side, a coarse support and coarse potentials."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 24, (n, 2))
    y = rng.uniform(4, 30, (m, 2))
    a = rng.uniform(0.2, 1.0, n)
    a[rng.random(n) < 0.1] = 0.0
    b = rng.uniform(0.2, 1.0, m)
    a, b = a / a.sum(), b / b.sum()
    src = ms._pyramid(x, a, [4.0], np.zeros(2))
    tgt = ms._pyramid(y, b, [4.0], np.zeros(2))
    sc, tc = src.levels[1], tgt.levels[1]
    sup = ms._dense_support(sc.x, tc.x, 2)
    f = rng.normal(0, 3, len(sc.x))
    g = rng.normal(0, 3, len(tc.x))
    return sup, f, g, src.levels, tgt.levels


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(5, 120), m=st.integers(5, 120))
def test_each_refinement_step_matches_the_numpy_one(seed, n, m):
    sup, f, g, (s0, s1), (t0, t1) = _levels(seed, n, m)
    step = ms._Refinement(sup, None, f, g, 16.0, s1, t1, s0, t0)
    fast = ms._refine(step, 2, 4.0, 3.0)
    slow = ref._refine(step, 2, 4.0, 3.0)
    for name in ("indptr", "indices", "rows"):
        np.testing.assert_array_equal(getattr(fast[0], name), getattr(slow[0], name))
    np.testing.assert_allclose(fast[0].cost, slow[0].cost, rtol=1e-15)
    for u, v in zip(fast[1:], slow[1:], strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12)
    step = ms._Refinement(sup, None, f, g, 16.0, s1, t1, s0, t1)
    fast = ms._refine_source(step, 2, 4.0, 3.0)
    slow = ref._refine_source(step, 2, 4.0, 3.0)
    np.testing.assert_array_equal(fast[0].indices, slow[0].indices)
    np.testing.assert_array_equal(fast[0].indptr, slow[0].indptr)
    np.testing.assert_allclose(fast[1], slow[1], rtol=1e-12, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 200))
def test_unbin_moments_match_the_numpy_formulation(seed, n):
    """Each point's share of its cell's moments (``otsil.ot._loops.unbin_moments``) against
    the same per-point formulas in numpy passes, zero masses included."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 20, (n, 2))
    a = rng.uniform(0, 1, n)
    a[rng.random(n) < 0.2] = 0.0
    a = a / a.sum() if a.sum() > 0 else np.full(n, 1.0 / n)
    pyr = ms._pyramid(x, a, [4.0], np.zeros(2))
    pts, cells = pyr.levels
    k = len(cells.a)
    py = rng.normal(0, 5, (k, 2))
    mass = cells.a * rng.uniform(0.5, 1.5, k)
    mass[rng.random(k) < 0.2] = 0.0  # empty rows of the plan
    ptr = ms._point_ranges(pyr, 1)
    grad, bary, spread = _loops.unbin_moments(
        ptr, (*ms._columns(pts.x), pts.a), (*ms._columns(cells.x), cells.a),
        (*ms._columns(py), mass), pyr.perm,
    )  # fmt: skip
    cell = np.repeat(np.arange(k), np.diff(ptr))
    inv_a = np.divide(1.0, cells.a, out=np.zeros(k), where=cells.a > 0)
    share = pts.a * inv_a[cell]
    offset = pts.x - cells.x[cell]
    m = mass[cell] * share
    p_pt = py[cell] * share[:, None] + m[:, None] * offset
    want_grad = 2.0 * (pts.a[:, None] * pts.x - p_pt)
    safe = np.where(m > 0, m, 1.0)
    want_bary = np.where(m[:, None] > 0, p_pt / safe[:, None], pts.x)
    order = np.empty_like(pyr.perm)
    order[pyr.perm] = np.arange(n)  # the caller's point q is internal point order[q]
    np.testing.assert_allclose(grad, want_grad[order], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(bary, want_bary[order], rtol=1e-14, atol=1e-15)
    want_spread = np.bincount(cell, weights=pts.a * (offset**2).sum(1), minlength=k)
    np.testing.assert_allclose(spread, want_spread, rtol=1e-14, atol=1e-18)
    np.testing.assert_array_equal(pts.x[order], x)  # the caller's order is x's


def test_prune_keeps_row_or_column_best_within_the_cut():
    """An independent check of the truncation rule on a dense pattern."""
    rng = np.random.default_rng(3)
    n, m = 30, 40
    w = rng.lognormal(0, 3, (n, m))
    sup = ms._dense_support(rng.random((n, 2)), rng.random((m, 2)), 2)
    pruned, kept_w = ms._prune(sup, w.ravel(), 4.0)
    cut = np.exp(-4.0)
    expected = (w >= cut * w.max(1, keepdims=True)) | (w >= cut * w.max(0, keepdims=True))
    got = np.zeros((n, m), bool)
    got[pruned.rows, pruned.indices] = True
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(kept_w, w[expected])
    np.testing.assert_array_equal(pruned.cost, sup.cost[expected.ravel()])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 300), groups=st.integers(1, 50))
def test_group_by_is_a_stable_sort(seed, n, groups):
    par = np.random.default_rng(seed).integers(0, groups, n)
    order, ptr = _loops.group_by(par, groups)
    np.testing.assert_array_equal(order, np.argsort(par, kind="stable"))
    np.testing.assert_array_equal(ptr, np.searchsorted(np.sort(par), np.arange(groups + 1)))


@pytest.mark.parametrize("spread", [30.0, 1e5])  # a dense grid, and one numbered by sorting
def test_bin_sums_masses_and_centroids_per_cell(spread):
    rng = np.random.default_rng(5)
    x = rng.uniform(0, spread, (500, 2))
    x[:50] = x[50:100]  # shared cells
    a = rng.uniform(0, 1, 500)
    a[:20] = 0.0  # massless points, some alone in their cell
    c, m, inv = bin_points(x, a, 4.0, np.zeros(2))
    keys = [tuple(k) for k in np.floor(x / 4.0).astype(int)]
    cells = sorted(set(keys), key=lambda k: (k[1], k[0]))
    assert len(m) == len(cells)
    for i, cell in enumerate(cells):
        members = [k for k, key in enumerate(keys) if key == cell]
        assert set(np.flatnonzero(inv == i)) == set(members)
        assert m[i] == pytest.approx(a[members].sum(), rel=1e-12, abs=1e-15)
        w = a[members] if a[members].sum() > 0 else np.ones(len(members))
        np.testing.assert_allclose(c[i], (w[:, None] * x[members]).sum(0) / w.sum(), rtol=1e-12)


@pytest.mark.parametrize("w", [1.0, 1.5, 1.9])
def test_relaxed_columns_clip_where_the_product_under_or_overflows(w):
    """``1 / (c v)`` against the reference's ``(1 / c) / v`` where ``c v`` leaves the
    doubles: the ratio is clipped to [1e-100, 1e100] in both."""
    from otsil.ot.sinkhorn import _relaxed

    v = np.array([1e-50, 1e50, 1e-50, 1e50, 2.0, 3.0])
    c = np.array([1e-300, 1e300, 1e-250, 1e250, 0.0, 0.5])
    with np.errstate(over="ignore", under="ignore"):  # the reference's ratios leave the doubles
        expected = _relaxed(v, np.divide(1.0, c, out=v.copy(), where=c > 0), w)
    got, bgot = np.empty_like(v), np.empty_like(v)
    lo, hi = _loops.relaxed_columns(v, c, w, np.full(len(v), 0.25), got, bgot)
    np.testing.assert_allclose(got, expected, rtol=1e-13)
    np.testing.assert_array_equal(bgot, 0.25 * got)
    assert (lo, hi) == (got.min(), got.max())


@settings(deadline=None, max_examples=20)
@given(seed=st.integers(0, 2**16), w=st.sampled_from([1.0, 1.5, 1.6, 1.9]))
def test_sweep_vector_loops_match_numpy(seed, w):
    from otsil.ot.sinkhorn import _inverse, _relaxed

    rng = np.random.default_rng(seed)
    n = 300
    v = np.exp(rng.uniform(-60, 60, n))  # scalings far from 1, as before an absorption
    c = np.exp(rng.uniform(-60, 60, n))
    c[rng.random(n) < 0.1] = 0.0  # empty columns keep their scaling
    b = rng.uniform(0, 1, n)
    expected = _relaxed(v, np.divide(1.0, c, out=v.copy(), where=c > 0), w)
    got, bgot = np.empty_like(v), np.empty_like(v)
    lo, hi = _loops.relaxed_columns(v, c, w, b, got, bgot)
    np.testing.assert_allclose(got, expected, rtol=1e-13)
    np.testing.assert_array_equal(bgot, b * got)
    assert (lo, hi) == (got.min(), got.max())
    err = np.abs(b * v * c - b).sum()
    assert _loops.column_error(b, v, c) == pytest.approx(err, rel=1e-12)
    inv, binv = c.copy(), np.empty_like(c)
    hi = _loops.inverse(inv, b, binv)
    np.testing.assert_array_equal(inv, _inverse(c))
    np.testing.assert_array_equal(binv, b * _inverse(c))
    assert hi == _inverse(c).max()
