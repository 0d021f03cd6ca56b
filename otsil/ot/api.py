"""``transport()``: one entry point, one table of solvers (paper Eq. 3–6).

Each solver is a :class:`Solver` row of :data:`SOLVERS`: its options
dataclass (validated on every call: a misspelt option is a ``TypeError``
naming the valid ones, whatever the problem size), its solve function, the
warm-start state it takes and the exponents it serves. ``solver="auto"``
picks one by :func:`choose_solver`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from otsil.ot.exact import ExactOptions, solve_exact
from otsil.ot.multiscale import MultiscaleOptions, MultiscaleState, solve_checked
from otsil.ot.options import make_options, option_names
from otsil.ot.result import DualPotentials, TransportResult, check_problem
from otsil.ot.sinkhorn import SinkhornOptions, solve_sinkhorn
from otsil.ot.w1 import W1Options, solve_w1

__all__ = [
    "AUTO_SOLVERS",
    "EXACT_MAX_ENTRIES",
    "EXACT_MAX_SIDE",
    "SOLVERS",
    "Solver",
    "choose_solver",
    "solver_options",
    "transport",
]

#: ``solver="auto"`` uses the exact solver for p = 2 when N·M is at most this …
EXACT_MAX_ENTRIES = 250_000
#: … and max(N, M) at most this (very unbalanced problems are slow for the network
#: simplex). Where exact costs about as much as multiscale: timings in
#: ``benchmarks/RESULTS.md``.
EXACT_MAX_SIDE = 2_000


@dataclass(frozen=True)
class Solver:
    """One row of the solver table.

    Attributes
    ----------
    name : str
    options : type
        Frozen dataclass of the solver's options.
    solve : callable
        ``solve(x, a, y, b, p, options, *, warm_start, return_plan) -> TransportResult``.
    state : type or None
        The warm-start state it uses (others are ignored by ``auto``).
    exponents : tuple of int
        The cost exponents p it serves.
    """

    name: str
    options: type
    solve: Callable[..., TransportResult]
    state: type | None
    exponents: tuple[int, ...] = (1, 2)


SOLVERS: dict[str, Solver] = {
    "exact": Solver("exact", ExactOptions, solve_exact, DualPotentials),
    "sinkhorn": Solver("sinkhorn", SinkhornOptions, solve_sinkhorn, DualPotentials),
    "multiscale": Solver("multiscale", MultiscaleOptions, solve_checked, MultiscaleState),
    "w1": Solver("w1", W1Options, solve_w1, None, (1,)),
}

#: The solvers ``auto`` may pick: its options are checked against their union.
AUTO_SOLVERS = ("exact", "multiscale", "w1")


def choose_solver(n: int, m: int, p: int) -> str:
    """The solver ``auto`` uses for an N × M problem with exponent p.

    p = 1: ``"w1"`` (common-mass reduction and multiscale exact solves). p = 2:
    ``"exact"`` when N·M ≤ :data:`EXACT_MAX_ENTRIES` and max(N, M) ≤
    :data:`EXACT_MAX_SIDE`, else ``"multiscale"``.

    Examples
    --------
    >>> choose_solver(100, 100, 2), choose_solver(10**4, 10**4, 2), choose_solver(5, 5, 1)
    ('exact', 'multiscale', 'w1')
    """
    if p == 1:
        return "w1"
    if n * m <= EXACT_MAX_ENTRIES and max(n, m) <= EXACT_MAX_SIDE:
        return "exact"
    return "multiscale"


def solver_options(solver: str, options: dict[str, Any]):
    """The options dataclass of ``solver`` from keyword options, names checked strictly.

    Raises ``TypeError`` naming the valid options for a name the solver does
    not take, ``ValueError`` for a value out of range.
    """
    return make_options(SOLVERS[solver].options, options, solver)


def _auto_options(picked: str, options: dict[str, Any]):
    """Options of the solver ``auto`` picked: names checked against the union of
    :data:`AUTO_SOLVERS`' options, those of the other solvers dropped."""
    union = set().union(*(option_names(SOLVERS[s].options) for s in AUTO_SOLVERS))
    unknown = sorted(set(options) - union)
    if unknown:
        raise TypeError(
            f"solver='auto' takes no option {', '.join(map(repr, unknown))}; its options "
            f"(those of {', '.join(AUTO_SOLVERS)}) are: {', '.join(sorted(union | {'warm_start'}))}"
        )
    mine = option_names(SOLVERS[picked].options)
    return SOLVERS[picked].options(**{k: v for k, v in options.items() if k in mine})


def warm_up() -> float:
    """Load the compiled transport loops now, so that no later transport pays for it.

    The first call of a cached numba kernel in a process sets up numba's typing
    and target contexts, and a kernel missing from the cache is compiled (with
    the one-line notice of :mod:`otsil.ot._numba_cache`). A script or a server
    that wants its first :func:`transport` to cost what the later ones cost
    calls this once after import; :func:`otsil.morph` keeps the same work out of
    its first iteration by itself.

    Returns
    -------
    float
        The wall-clock seconds spent loading (near zero when already loaded).

    Examples
    --------
    >>> from otsil.ot import warm_up
    >>> warm_up() >= 0.0
    True
    """
    import time

    import numpy as np

    t0 = time.perf_counter()
    # a small problem on two offset squares runs the levels of the multiscale loop,
    # so the kernels a real problem calls are loaded (or compiled) here once
    r = np.arange(40) + 0.5
    x = np.stack(np.meshgrid(r, r), axis=-1).reshape(-1, 2)
    transport(x, None, x + 3.0, None, p=2, solver="multiscale")
    # and binned on 2 px cells at the final blur, as the point strategies solve in the loop
    transport(x, None, x + 3.0, None, p=2, solver="multiscale", source_cell=2.0)
    return time.perf_counter() - t0


def transport(
    x,
    a,
    y,
    b,
    p: int = 2,
    solver: str = "auto",
    *,
    return_plan: bool = True,
    **options,
) -> TransportResult:
    """Solve OT between ``(x, a)`` and ``(y, b)`` for cost ``|x − y|^p`` (Eq. 3–6).

    Parameters
    ----------
    x, y : array_like, shape (N, 2), (M, 2)
        Source and target positions in pixel units.
    a, b : array_like or None
        Masses (uniform when None). Masses that do not sum to one are divided by
        their total (see :func:`otsil.ot.check_distribution`).
    p : {1, 2}
        Cost exponent.
    solver : {"auto", "exact", "sinkhorn", "multiscale", "w1"}
        - ``"exact"``: :func:`otsil.ot.exact.solve_exact` (POT network simplex;
          raises if it does not reach optimality).
        - ``"sinkhorn"``: :func:`otsil.ot.sinkhorn.solve_sinkhorn` (entropic on a
          dense kernel, ε in pixel^p; warns and sets ``converged=False`` if it
          does not reach ``tol``).
        - ``"multiscale"``: :func:`otsil.ot.multiscale.solve_multiscale`
          (entropic, multiscale, sparse kernels: large problems).
        - ``"w1"`` (p = 1 only): :func:`otsil.ot.w1.transport_w1` (common-mass
          reduction, then exact solves: ``solver="w1-exact"`` or
          ``"w1-multiscale"`` in the result).
        - ``"auto"``: the one :func:`choose_solver` picks for N, M and p. Its
          options are checked against the union of the exact, multiscale and
          w1 solvers' options and only those of the picked solver are passed
          on, so one loop can call auto with fixed options as the problem size
          changes; a ``warm_start`` of another solver's state is ignored (cold
          start).
    return_plan : bool
        False lets the multiscale solver skip assembling the sparse plan (the
        loop needs only gradients); solvers that form the plan anyway still
        return it.
    **options
        The chosen solver's options (its options dataclass, e.g.
        :class:`otsil.ot.sinkhorn.SinkhornOptions`), and ``warm_start``: the
        ``state`` of a previous result.

    Returns
    -------
    TransportResult
        Cost (W_p^p), gradient, barycentric targets, plan and convergence report.
        Where the optimal plan is not unique, the gradient is that of the plan
        found (see :mod:`otsil.ot.gradient`).

    Raises
    ------
    TypeError
        For an option the solver (or, for auto, none of its solvers) takes.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[0.0, 0.0], [1.0, 2.0]])
    >>> r = transport(x, None, x + [3.0, 4.0], None, p=2, solver="exact")
    >>> r.cost, r.gradient.tolist()
    (25.0, [[-3.0, -4.0], [-3.0, -4.0]])
    """
    if solver != "auto" and solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of auto, {', '.join(SOLVERS)}")
    warm_start = options.pop("warm_start", None)
    x, a, y, b, p = check_problem(x, a, y, b, p)
    if solver == "auto":
        solver = choose_solver(len(x), len(y), p)
        opts = _auto_options(solver, options)
        if not isinstance(warm_start, SOLVERS[solver].state or ()):
            warm_start = None
    else:
        opts = solver_options(solver, options)
    if p not in SOLVERS[solver].exponents:
        ps = " or ".join(map(str, SOLVERS[solver].exponents))
        raise ValueError(f"solver={solver!r} serves p = {ps} only, got p={p}; use solver='auto'")
    return SOLVERS[solver].solve(
        x, a, y, b, p, opts, warm_start=warm_start, return_plan=return_plan
    )
