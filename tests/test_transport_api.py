"""The solver table of ``otsil.ot.transport``: naming solvers, strict options, auto's choice."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from otsil.ot import (
    EXACT_MAX_ENTRIES,
    EXACT_MAX_SIDE,
    SOLVERS,
    DualPotentials,
    MultiscaleState,
    choose_solver,
    marginal_error,
    solve_multiscale,
    transport,
    transport_w1,
)


def disc(res, cx, cy, r):
    yy, xx = np.mgrid[:res, :res] + 0.5
    i, j = np.nonzero((xx - cx) ** 2 + (yy - cy) ** 2 < r * r)
    return np.column_stack([j + 0.5, i + 0.5]).astype(float)


def test_choose_solver_follows_the_size_bounds():
    assert choose_solver(10, 10, 1) == choose_solver(10**5, 10**5, 1) == "w1"
    side = int(np.sqrt(EXACT_MAX_ENTRIES))
    assert choose_solver(side, side, 2) == "exact"
    assert choose_solver(side + 1, side, 2) == "multiscale"
    assert choose_solver(EXACT_MAX_SIDE, EXACT_MAX_ENTRIES // EXACT_MAX_SIDE, 2) == "exact"
    assert choose_solver(EXACT_MAX_SIDE + 1, 10, 2) == "multiscale"  # unbalanced


def test_multiscale_by_name_is_the_multiscale_solver_and_close_to_exact():
    x, y = disc(40, 18.0, 20.0, 11.0), disc(40, 22.0, 20.0, 10.0)
    named = transport(x, None, y, None, p=2, solver="multiscale", blur=0.5, tol=1e-4)
    direct = solve_multiscale(x, None, y, None, 2, blur=0.5, tol=1e-4)
    exact = transport(x, None, y, None, p=2, solver="exact")
    assert named.solver == "multiscale" and isinstance(named.state, MultiscaleState)
    assert named.cost == direct.cost
    np.testing.assert_array_equal(named.gradient, direct.gradient)
    # entropic bias at a 0.5 px blur: above the exact cost, by less than a few ε per unit mass
    assert exact.cost <= named.cost <= exact.cost + 4 * 0.5**2
    assert named.levels >= 2 and named.iterations > 0 and named.cost_error_bound is None


def test_w1_by_name_matches_exact_at_p1():
    x, y = disc(24, 11.0, 12.0, 7.0), disc(24, 14.0, 12.0, 6.0)
    named = transport(x, None, y, None, p=1, solver="w1")
    exact = transport(x, None, y, None, p=1, solver="exact")
    assert named.solver.startswith("w1-") and named.cost == pytest.approx(exact.cost, rel=1e-12)
    assert named.cost == pytest.approx(transport_w1(x, None, y, None).cost, rel=1e-14)
    with pytest.raises(ValueError, match="p = 1"):
        transport(x, None, y, None, p=2, solver="w1")


@pytest.mark.parametrize("solver", ["exact", "sinkhorn", "multiscale", "w1"])
def test_error_is_the_l1_marginal_error_of_the_plan(solver):
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 20, (60, 2)), disc(20, 10.0, 10.0, 6.0)
    a = rng.uniform(0.5, 1.0, 60)
    p = 1 if solver == "w1" else 2
    opts = {"sinkhorn": {"tol": 1e-4}, "multiscale": {"tol": 1e-4}}.get(solver, {})
    r = transport(x, a, y, None, p=p, solver=solver, **opts)
    expected = marginal_error(r.plan, a / a.sum(), np.full(len(y), 1 / len(y)))
    assert r.error == pytest.approx(expected, rel=1e-6, abs=1e-14)


SMALL = (np.random.default_rng(0).uniform(0, 30, (40, 2)), disc(32, 16.0, 16.0, 4.0))
LARGE = (disc(72, 30.0, 36.0, 25.0), disc(72, 40.0, 36.0, 24.0))  # N·M above the exact bound


@pytest.mark.parametrize("size", ["small", "large"])
@pytest.mark.parametrize("p", [1, 2])
@pytest.mark.parametrize("solver", ["auto", "exact", "sinkhorn", "multiscale", "w1"])
def test_a_misspelt_option_is_a_type_error_naming_the_valid_ones(solver, p, size):
    x, y = SMALL if size == "small" else LARGE
    if size == "large":
        assert len(x) * len(y) > EXACT_MAX_ENTRIES
    if solver == "w1" and p == 2:
        pytest.skip("w1 serves p = 1 only")
    with pytest.raises(TypeError, match="bluur.*options.*warm_start") as info:
        transport(x, None, y, None, p=p, solver=solver, bluur=0.5)
    expected = {"auto": "kappa", "exact": "num_iter_max", "sinkhorn": "epsilon"}
    assert expected.get(solver, {"multiscale": "blur", "w1": "atol"}.get(solver)) in str(info.value)


def test_a_named_solver_rejects_another_solvers_option():
    x, y = SMALL
    with pytest.raises(TypeError, match="'blur'.*num_iter_max"):
        transport(x, None, y, None, solver="exact", blur=1.0)
    with pytest.raises(TypeError, match="'kappa'"):
        transport(x, None, y, None, solver="sinkhorn", kappa=2.0)


def test_auto_passes_on_only_the_options_of_the_solver_it_picked():
    x, y = SMALL
    opts = dict(tol=1e-3, source_cell=2.0, relative_blur=0.05, kappa=3.0, num_iter_max=10**6)
    small = transport(x, None, y, None, p=2, **opts)
    assert small.solver == "exact"
    assert small.cost == transport(x, None, y, None, p=2, solver="exact").cost
    xl, yl = LARGE
    big = transport(xl, None, yl, None, p=2, return_plan=False, **opts)
    ref = solve_multiscale(xl, None, yl, None, 2, return_plan=False, tol=1e-3, source_cell=2.0,
                           relative_blur=0.05)  # fmt: skip
    assert big.solver == "multiscale" and big.cost == pytest.approx(ref.cost, rel=1e-12)
    assert transport(x, None, y, None, p=1, **opts).solver.startswith("w1-")


def test_auto_ignores_another_solvers_warm_start():
    xl, yl = LARGE
    foreign = DualPotentials(np.zeros(len(xl)), np.zeros(len(yl)))
    warm = transport(xl, None, yl, None, p=2, warm_start=foreign, return_plan=False)
    cold = transport(xl, None, yl, None, p=2, return_plan=False)
    assert warm.cost == cold.cost
    with pytest.raises(TypeError, match="MultiscaleState"):
        transport(xl, None, yl, None, p=2, solver="multiscale", warm_start=foreign)


def test_unknown_solver_and_bad_option_values():
    x, y = SMALL
    with pytest.raises(ValueError, match="unknown solver 'fast'.*multiscale, w1"):
        transport(x, None, y, None, solver="fast")
    with pytest.raises(ValueError, match="omega"):
        transport(x, None, y, None, solver="multiscale", omega=2.5)
    with pytest.raises(ValueError, match="kappa"):
        transport(x, None, y, None, p=1, kappa=-1.0)


def test_every_solver_has_a_frozen_options_dataclass():
    import dataclasses

    for spec in SOLVERS.values():
        opts = spec.options()
        with pytest.raises(dataclasses.FrozenInstanceError):
            opts.__setattr__(dataclasses.fields(opts)[0].name, None)


def test_a_missing_numba_is_an_import_error_saying_what_to_install():
    # ``import otsil`` is lazy; the transport sub-package is what needs numba
    code = "import sys; sys.modules['numba'] = None; import otsil; otsil.transport"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode != 0
    assert "needs numba" in proc.stderr and "pip install" in proc.stderr
