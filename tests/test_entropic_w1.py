"""Entropic W1 (paper §2.4, Eq. 5 with p = 1) and the pixel strategy's ``plan="entropic"``.

The entropic value ``OT_ε = ⟨P, C⟩ + ε KL(P | a ⊗ b)`` is computed here from the
returned plan, independently of the solver; its derivative in a source position
(central finite differences, points kept apart so that ``|x − y|`` stays smooth)
must be the plan-fixed gradient the solver returns.
"""

from __future__ import annotations

import numpy as np
import ot
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from otsil import Camera, shapes, transport
from otsil.raster import rasterize_mask
from otsil.strategies import PixelsW1

TOL = 1e-12  # marginal error (L1) of the solves whose values are differentiated


def entropic_value(x, a, y, b, plan, eps):
    """``⟨P, C⟩ + ε Σ P log(P / (a b))`` with ``C = |x − y|`` (0 log 0 = 0)."""
    C = np.linalg.norm(x[:, None] - y[None], axis=2)
    P = np.asarray(plan.toarray() if hasattr(plan, "toarray") else plan)
    ab = a[:, None] * b[None]
    pos = P > 0
    return float((P * C).sum() + eps * (P[pos] * np.log(P[pos] / ab[pos])).sum())


def problem(seed, n, m, spread=6.0):
    """Sources on a jittered row, targets on another row at least 2 px away: no contact."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([np.arange(n) * 2.0, np.zeros(n)]) + rng.uniform(-0.5, 0.5, (n, 2))
    y = np.column_stack([np.arange(m) * 1.7, np.full(m, spread)]) + rng.uniform(-0.5, 0.5, (m, 2))
    a = rng.uniform(0.5, 1.5, n)
    b = rng.uniform(0.5, 1.5, m)
    return x, a / a.sum(), y, b / b.sum()


def solve(x, a, y, b, blur):
    return transport(x, a, y, b, p=1, solver="sinkhorn", blur=blur, tol=TOL, max_iter=200_000)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 6), st.integers(2, 6), st.sampled_from([0.5, 1, 2]))
def test_marginals_and_gradient_of_the_entropic_value(seed, n, m, blur):
    x, a, y, b = problem(seed, n, m)
    r = solve(x, a, y, b, blur)
    assert r.epsilon == pytest.approx(blur)  # p = 1: ε = blur, a length
    P = np.asarray(r.plan)
    np.testing.assert_allclose(P.sum(axis=1), a, atol=1e-10)
    np.testing.assert_allclose(P.sum(axis=0), b, atol=1e-10)
    # the exposed value is OT_ε of the returned plan, entropy term included
    assert r.entropic_cost == pytest.approx(entropic_value(x, a, y, b, P, blur), rel=1e-12)
    assert r.entropic_cost > r.cost  # the KL term is positive for a spread plan
    i = seed % n
    h = 1e-5
    fd = np.zeros(2)
    for c in range(2):
        xp, xm = x.copy(), x.copy()
        xp[i, c] += h
        xm[i, c] -= h
        fd[c] = (solve(xp, a, y, b, blur).entropic_cost
                 - solve(xm, a, y, b, blur).entropic_cost) / (2 * h)  # fmt: skip
    np.testing.assert_allclose(r.gradient[i], fd, rtol=1e-5, atol=1e-7)


def test_the_kl_term_matters_to_the_gradient():
    """The plan-fixed gradient is that of OT_ε, not of the plan's transport cost ⟨P_ε, C⟩."""
    x, a, y, b = problem(3, 5, 4, spread=2.5)
    blur, i, h = 2.0, 1, 1e-5
    r = solve(x, a, y, b, blur)
    xp, xm = x.copy(), x.copy()
    xp[i, 0] += h
    xm[i, 0] -= h
    rp, rm = solve(xp, a, y, b, blur), solve(xm, a, y, b, blur)
    fd_cost = (rp.cost - rm.cost) / (2 * h)
    fd_value = (rp.entropic_cost - rm.entropic_cost) / (2 * h)
    assert r.gradient[i, 0] == pytest.approx(fd_value, rel=1e-5)
    assert abs(fd_cost - fd_value) > 1e-3 * abs(fd_value)


def test_cost_converges_to_exact_w1_as_blur_shrinks():
    """0 ≤ ⟨P_ε, C⟩ − W1 ≤ OT_ε − W1 ≤ ε KL(P* | a ⊗ b) ≤ ε log min(N, M) (uniform masses)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 20, (40, 2))
    y = rng.uniform(5, 25, (30, 2))
    a, b = np.full(40, 1 / 40), np.full(30, 1 / 30)
    w1 = ot.emd2(a, b, ot.dist(x, y, metric="euclidean"))
    errors = []
    for blur in (4.0, 2.0, 1.0, 0.5, 0.25, 0.1):
        r = transport(x, a, y, b, p=1, solver="sinkhorn", blur=blur, tol=1e-9, max_iter=200_000)
        value = r.entropic_cost
        assert -1e-7 <= r.cost - w1 <= value - w1 + 1e-7
        assert value - w1 <= blur * np.log(30) + 1e-7
        errors.append(r.cost - w1)
    assert all(e1 <= e0 + 1e-9 for e0, e1 in zip(errors, errors[1:], strict=False))
    assert errors[-1] < 0.01 * w1


def test_pixel_strategy_entropic_plan():
    """``PixelsW1(plan="entropic")``: Sinkhorn at the blur in rendering pixels, W1 ≈ exact."""
    sphere = shapes.sphere(2)
    cam = Camera.default(64)
    target = rasterize_mask(sphere.with_vertices(sphere.vertices * 0.6 + [0.5, 0.1, 0]), cam)
    exact = PixelsW1(resolution=32).velocity(sphere, cam, target)
    ent = PixelsW1(resolution=32, plan="entropic", blur=0.5).velocity(sphere, cam, target)
    assert ent.transport.solver == "sinkhorn"
    assert ent.transport.epsilon == pytest.approx(0.5 * 2)  # 2 camera pixels per render pixel
    n = min(ent.n_samples, ent.n_targets)
    assert exact.cost <= ent.cost + 1e-9
    assert ent.cost <= exact.cost + ent.transport.epsilon * np.log(n) + 1e-9
    # both move the silhouette the same way on the whole
    cos = np.sum(exact.velocity * ent.velocity) / (
        np.linalg.norm(exact.velocity) * np.linalg.norm(ent.velocity)
    )
    assert cos > 0.8


def test_entropic_plan_options_are_checked():
    with pytest.raises(ValueError, match="p=1"):
        PixelsW1(plan="entropic", p=2)
    with pytest.raises(ValueError, match="blur"):
        PixelsW1(plan="entropic", blur=0.0)
    sphere, cam = shapes.sphere(1), Camera.default(32)
    with pytest.raises(ValueError, match="entropic solver"):
        PixelsW1(plan="entropic").velocity(sphere, cam, rasterize_mask(sphere, cam), solver="w1")
