"""Exact optimal transport by POT's network simplex on the dense cost matrix (paper Eq. 3–4)."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from otsil.errors import SolverError
from otsil.ot.gradient import cost_matrix
from otsil.ot.result import DualPotentials, TransportResult, check_problem, result_from_plan

__all__ = ["ExactOptions", "solve_exact", "transport_exact"]


@dataclass(frozen=True)
class ExactOptions:
    """Options of the exact solver.

    Attributes
    ----------
    num_iter_max : int, optional
        Pivot limit; default ``max(10⁵, N·M)``. POT's own default (10⁵) stops
        early on problems of a few thousand points a side (see
        ``benchmarks/RESULTS.md``).
    """

    num_iter_max: int | None = None

    def __post_init__(self):
        if self.num_iter_max is not None and not self.num_iter_max > 0:
            raise ValueError(f"num_iter_max must be a positive integer, got {self.num_iter_max!r}")


def transport_exact(
    x, a, y, b, p: int = 2, *, num_iter_max: int | None = None, warm_start=None
) -> TransportResult:
    """Exact OT by POT's network simplex ``ot.emd`` (Eq. 3–4); see :func:`solve_exact`."""
    return solve_exact(x, a, y, b, p, ExactOptions(num_iter_max), warm_start=warm_start)


def solve_exact(
    x, a, y, b, p: int, options: ExactOptions, *, warm_start=None, return_plan: bool = True
) -> TransportResult:
    """Exact OT by POT's network simplex ``ot.emd`` (Eq. 3–4) on the dense cost matrix.

    Parameters
    ----------
    x, a, y, b, p
        As in :func:`otsil.ot.transport`.
    options : ExactOptions
    warm_start : DualPotentials, optional
        Exact duals of a problem of the same size, passed as ``potentials_init``
        (other states are ignored).
    return_plan : bool
        Ignored: the network simplex forms the plan anyway.

    Returns
    -------
    TransportResult
        Sparse CSR plan, ``error`` the marginal violation, ``iterations = -1``,
        ``cost_error_bound = 0``.

    Raises
    ------
    otsil.errors.SolverError
        If the network simplex does not reach optimality (pivot limit, infeasible
        or unbounded): an exact solver never returns a silent wrong answer. It is
        a ``RuntimeError``, and :func:`otsil.morph` stops on it keeping its history.
    """
    import ot  # POT (not this sub-package), on first use: slow to load, multiscale needs none

    t0 = time.perf_counter()
    x, a, y, b, p = check_problem(x, a, y, b, p)
    n, m = len(x), len(y)
    C = cost_matrix(x, y, p)
    num_iter_max = options.num_iter_max
    if num_iter_max is None:
        num_iter_max = max(100_000, n * m)
    init = None
    if (
        isinstance(warm_start, DualPotentials)
        and warm_start.epsilon == 0.0
        and warm_start.f.shape == (n,)
        and warm_start.g.shape == (m,)
    ):
        init = (warm_start.f, warm_start.g)
    with warnings.catch_warnings():
        # non-convergence is turned into an exception below, from result_code
        warnings.filterwarnings("ignore", message="numItermax reached", category=UserWarning)
        G, log = ot.emd(a, b, C, numItermax=int(num_iter_max), log=True, potentials_init=init)
    if log["result_code"] != 1:
        raise SolverError(
            f"exact transport (ot.emd) failed on a {n} x {m} problem: {log['warning']} "
            f"(num_iter_max={num_iter_max}); raise num_iter_max or use solver='sinkhorn'"
        )
    state = DualPotentials(np.asarray(log["u"]), np.asarray(log["v"]), 0.0)
    return result_from_plan(
        (x, a, y, b, p),
        sp.csr_matrix(G),
        t0,
        solver="exact",
        converged=True,
        iterations=-1,
        state=state,
        cost_error_bound=0.0,
    )
