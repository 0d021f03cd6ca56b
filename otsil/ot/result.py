"""What a transport solve returns, and the checks every solver shares (paper Eq. 3–6).

The cost reported everywhere is the transport cost ``Σ_ij P_ij |x_i − y_j|^p``
(that is W_p^p, not W_p), in pixel^p: positions are in pixel units (pixel
(i, j) has its centre at (j + 0.5, i + 0.5)), and entropic regularisations ε
are in pixel^p too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from otsil.ot.gradient import plan_gradient

__all__ = [
    "DualPotentials",
    "TransportConvergenceWarning",
    "TransportResult",
    "check_distribution",
    "check_p",
    "marginal_error",
    "result_from_plan",
]


class TransportConvergenceWarning(UserWarning):
    """A transport solver stopped before meeting its tolerance."""


@dataclass(frozen=True, eq=False)
class TransportResult:
    """What one transport solve gives.

    Attributes
    ----------
    cost : float
        Transport cost ``Σ P_ij |x_i − y_j|^p`` of the returned plan (W_p^p, in pixel^p).
    gradient : ndarray, shape (N, 2)
        ∂cost/∂x_i, plan held fixed (see :mod:`otsil.ot.gradient` for non-unique plans).
    barycenter : ndarray, shape (N, 2)
        Barycentric target ``ŷ_i = Σ_j P_ij y_j / a_i`` of each source sample
        (``x_i`` itself where ``a_i = 0``).
    plan : scipy.sparse.csr_matrix or ndarray or None
        The plan (N, M) when the solver forms one (sparse where it can).
    p : int
        Cost exponent.
    solver : str
        Which solver produced it (``"exact"``, ``"sinkhorn"``, ``"multiscale"``,
        ``"w1-exact"``, ``"w1-multiscale"``).
    converged : bool
        Whether the solver met its tolerance.
    error : float
        For every solver, the L1 marginal error of the plan the solver found,
        ``max(‖P 1 − a‖₁, ‖Pᵀ 1 − b‖₁)`` (see :func:`marginal_error`). The
        multiscale solver measures it on the grid level it solved (its source
        marginal is exact there, so this is its target marginal's L1 error).
    iterations : int
        Kernel scaling sweeps (Sinkhorn: over all ε stages; multiscale: over all
        levels); ``-1`` for the network-simplex solvers, which do not report pivots.
    seconds : float
        Wall time of the solve.
    state : object
        Warm-start state (:class:`DualPotentials` for ``"exact"`` and
        ``"sinkhorn"``, :class:`otsil.ot.multiscale.MultiscaleState` for
        ``"multiscale"``, None for W1); pass it back as ``warm_start`` next time.
    epsilon : float
        Entropic regularisation of the final stage in pixel^p (0 for exact solvers).
    levels : int
        Grid levels solved (1 for the single-level solvers, 0 when nothing was
        left to transport).
    cost_error_bound : float or None
        An upper bound on ``cost − W_p^p`` where the solver has one (pixel^p):
        0 for exact solves; for ``"w1-multiscale"`` the binning error of node
        pairs kept coarser than a pixel (``Σ w (r_I + r_J)``, r the nodes' mean
        radius; it does not cover the restriction of the candidate edges); for
        ``"multiscale"`` with ``error_bound=True`` the cost minus a dual feasible
        value (see :func:`otsil.ot.multiscale.solve_multiscale`). None otherwise
        (the dense entropic solver, multiscale by default).
    entropic_cost : float or None
        The entropic value ``OT_ε = ⟨P, C⟩ + ε KL(P | a ⊗ b)`` (Eq. 5) of the
        returned plan, whose derivative in the source positions is
        ``gradient`` (the entropic plan is unique); computed by the dense
        ``"sinkhorn"`` solver, None for the others.
    """

    cost: float
    gradient: np.ndarray
    barycenter: np.ndarray
    plan: Any
    p: int
    solver: str
    converged: bool
    error: float
    iterations: int
    seconds: float
    state: Any = None
    epsilon: float = 0.0
    levels: int = 1
    cost_error_bound: float | None = None
    entropic_cost: float | None = None


@dataclass(frozen=True, eq=False)
class DualPotentials:
    """Dual potentials of a solve, used to warm-start the next one.

    Attributes
    ----------
    f : ndarray, shape (N,)
        Source potential, in cost units (pixel^p).
    g : ndarray, shape (M,)
        Target potential, in cost units. Sinkhorn restarts from ``g`` alone, so a
        state stays useful when the source changes (even its size).
    epsilon : float
        Regularisation the potentials were computed at (0 for exact duals).
    """

    f: np.ndarray
    g: np.ndarray
    epsilon: float = 0.0


def check_p(p) -> int:
    """The cost exponent, checked: 1 or 2 (not a bool)."""
    if isinstance(p, bool) or p not in (1, 2):
        raise ValueError(f"p must be 1 or 2, got {p!r}")
    return int(p)


def check_distribution(points, masses, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Validate one side of a transport problem; returns float64 copies.

    Parameters
    ----------
    points : array_like, shape (N, 2)
        Finite positions.
    masses : array_like, shape (N,), or None
        Non-negative finite masses with a positive total; ``None`` means uniform.
        **Rule:** masses are divided by their total, so they always sum to one
        (both sides are normalised independently, which makes any problem balanced).
    name : str
        ``"source"`` or ``"target"``, used in error messages.

    Returns
    -------
    points, masses : ndarray
        float64 arrays, masses summing to one.
    """
    x = np.array(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"{name} positions must have shape (N, 2), got {x.shape}")
    if len(x) == 0:
        raise ValueError(f"{name} distribution is empty: it has no points")
    if not _all_finite(x):
        raise ValueError(f"{name} positions contain NaN or infinite values")
    if masses is None:
        a = np.full(len(x), 1.0 / len(x))
    else:
        a = np.array(masses, dtype=np.float64)
        if a.shape != (len(x),):
            raise ValueError(
                f"{name} masses must have shape ({len(x)},) to match its positions, got {a.shape}"
            )
        if not (_all_finite(a) and a.min() >= 0):
            raise ValueError(f"{name} masses must be finite and non-negative")
        total = a.sum()
        if total <= 0:
            raise ValueError(f"{name} distribution is empty: its masses sum to zero")
        a = a / total
    return x, a


def _all_finite(v: np.ndarray) -> bool:
    """Whether a non-empty float array holds no NaN or infinity: its minimum and maximum
    are finite (a NaN propagates into both), two reductions without a boolean temporary."""
    return bool(np.isfinite(v.min()) and np.isfinite(v.max()))


def check_problem(x, a, y, b, p):
    """Both sides and the exponent checked: ``(x, a, y, b, p)`` as float64 arrays and int."""
    p = check_p(p)
    x, a = check_distribution(x, a, "source")
    y, b = check_distribution(y, b, "target")
    return x, a, y, b, p


def marginal_error(plan, a, b) -> float:
    """Marginal violation ``max(‖P 1 − a‖₁, ‖Pᵀ 1 − b‖₁)`` of a plan (dense or sparse)."""
    rows = np.asarray(plan.sum(axis=1)).ravel()
    cols = np.asarray(plan.sum(axis=0)).ravel()
    return marginal_error_of_sums(rows, cols, a, b)


def marginal_error_of_sums(rows, cols, a, b) -> float:
    """:func:`marginal_error` from the plan's row and column sums."""
    return float(max(np.abs(rows - a).sum(), np.abs(cols - b).sum()))


def result_from_plan(problem, plan, t0: float, **fields) -> TransportResult:
    """The result of a solver that formed its ``plan`` (dense or sparse) between the
    checked ``problem = (x, a, y, b, p)``: cost, gradient and barycentres by
    :func:`otsil.ot.gradient.plan_gradient`, ``error`` by :func:`marginal_error`,
    ``seconds`` since ``t0``; ``fields`` give the rest."""
    x, a, y, b, p = problem
    grad, bary, cost = plan_gradient(x, y, plan, p)
    return TransportResult(
        cost=cost,
        gradient=grad,
        barycenter=bary,
        plan=plan,
        p=p,
        error=marginal_error(plan, a, b),
        seconds=time.perf_counter() - t0,
        **fields,
    )
