"""Optimal transport between 2D distributions and its plan-fixed gradients (paper §2.4, §3.1).

One entry point, :func:`transport`, dispatching through the solver table
:data:`SOLVERS` (``exact``, ``sinkhorn``, ``multiscale``, ``w1``; ``auto`` picks
one by :func:`choose_solver`); :func:`warm_up` loads its compiled loops ahead.
Modules: :mod:`~otsil.ot.result` (the result and the input checks),
:mod:`~otsil.ot.gradient` (∇_x W_p^p and barycentres, shared by all solvers),
:mod:`~otsil.ot.sinkhorn` (the one Sinkhorn loop and the dense solver),
:mod:`~otsil.ot.exact`, :mod:`~otsil.ot.multiscale`, :mod:`~otsil.ot.w1`,
:mod:`~otsil.ot.grid` (index helpers) and :mod:`~otsil.ot._loops` (compiled
kernels).

Conventions: positions in pixel units (pixel (i, j) has its centre at
(j + 0.5, i + 0.5)); costs ``Σ P_ij |x_i − y_j|^p`` (W_p^p) in pixel^p;
entropic regularisations ε in pixel^p.
"""

from otsil.ot.api import (
    AUTO_SOLVERS,
    EXACT_MAX_ENTRIES,
    EXACT_MAX_SIDE,
    SOLVERS,
    Solver,
    choose_solver,
    solver_options,
    transport,
    warm_up,
)
from otsil.ot.exact import ExactOptions, transport_exact
from otsil.ot.gradient import plan_gradient
from otsil.ot.multiscale import MultiscaleOptions, MultiscaleState, solve_multiscale
from otsil.ot.result import (
    DualPotentials,
    TransportConvergenceWarning,
    TransportResult,
    check_distribution,
    marginal_error,
)
from otsil.ot.sinkhorn import SinkhornOptions, transport_sinkhorn
from otsil.ot.w1 import MassReduction, W1Options, common_mass_reduction, transport_w1

__all__ = [
    "AUTO_SOLVERS",
    "DualPotentials",
    "EXACT_MAX_ENTRIES",
    "EXACT_MAX_SIDE",
    "ExactOptions",
    "MassReduction",
    "MultiscaleOptions",
    "MultiscaleState",
    "SOLVERS",
    "SinkhornOptions",
    "Solver",
    "TransportConvergenceWarning",
    "TransportResult",
    "W1Options",
    "check_distribution",
    "choose_solver",
    "common_mass_reduction",
    "marginal_error",
    "plan_gradient",
    "solve_multiscale",
    "solver_options",
    "transport",
    "transport_exact",
    "transport_sinkhorn",
    "transport_w1",
    "warm_up",
]
