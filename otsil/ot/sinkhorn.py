"""Entropic OT by stabilised Sinkhorn scaling (paper Eq. 5), one loop for every kernel.

:func:`scale` is the only Sinkhorn loop of otsil: alternate scaling updates
of a plan ``P_ij = a_i u_i K_ij b_j v_j`` on an absorbed kernel ``K`` (Schmitzer
2019, "kernel scaling with absorption") until the column marginal is within
``tol`` in L1. The kernel is dense (:class:`DenseKernel`, the ``"sinkhorn"``
solver) or sparse (:class:`SparseKernel`, each level of the multiscale
solver); it decides when the scalings are absorbed into it, which leaves the
iterates unchanged up to rounding. The :class:`ScalingRules` decide how the
scalings are relaxed and how often the error is measured.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from otsil.ot import _loops
from otsil.ot.gradient import cost_matrix
from otsil.ot.options import make_options
from otsil.ot.result import (
    DualPotentials,
    TransportConvergenceWarning,
    TransportResult,
    check_problem,
    result_from_plan,
)

__all__ = [
    "DenseKernel",
    "ScalingRules",
    "SinkhornOptions",
    "SparseKernel",
    "scale",
    "solve_sinkhorn",
    "transport_sinkhorn",
]

#: Iterations over which :func:`scale` measures a stall.
STALL_WINDOW = 20


@dataclass(frozen=True)
class ScalingRules:
    """How one call of :func:`scale` iterates.

    Attributes
    ----------
    tol : float
        Stop at a check once the column marginal's L1 error is at most this.
    sweeps : int
        Column-sum evaluations of this call (the last one is a check).
    cap : int
        Stop at a check once this many evaluations are done (``sweeps`` ends
        the loop after the last sweep's column update; ``cap`` before it).
    omega : float in [1, 2)
        Over-relaxation of the scaling updates (same fixed point).
    check_every : int
        The error is measured every this many sweeps, with exact row scalings.
    relax_rows : bool
        Over-relax the row scaling too between checks (else rows are exact).
    warmup : bool
        Plain sweeps until the first check, then ``omega``.
    backoff : float
        When the error grows, ``ω ← 1 + backoff (ω − 1)`` (0: back to plain).
    stall : float
        Also stop once the error fell by less than this fraction over the last
        :data:`STALL_WINDOW` evaluations (0: never).
    """

    tol: float
    sweeps: int
    cap: int
    omega: float
    check_every: int = 1
    relax_rows: bool = False
    warmup: bool = False
    backoff: float = 0.0
    stall: float = 0.0


def _inverse(v: np.ndarray) -> np.ndarray:
    """1 / v, with 0 where v is 0 (an empty row or column)."""
    return np.divide(1.0, v, out=np.zeros_like(v), where=v > 0)


def _relaxed(old: np.ndarray, new: np.ndarray, w: float) -> np.ndarray:
    """``old^(1−w) new^w`` (the over-relaxed update; scalings stay positive), ratios clipped
    to stay finite. Overwrites ``new``, a fresh array."""
    if w == 1.0:
        return new
    new /= old
    np.clip(new, 1e-100, 1e100, out=new)
    if w == 1.5:  # r·√r: a vectorised square root instead of a scalar power per entry
        new *= np.sqrt(new)
    else:
        new **= w
    new *= old
    return new


def scale(kernel, rules: ScalingRules):
    """The stabilised Sinkhorn loop on ``kernel``; returns ``(u, v, error, evaluations)``.

    Each sweep: (1) the row scaling ``u`` is made exact, or over-relaxed
    between checks (``rules.relax_rows``); (2) the column sums of the plan are
    formed and, at a check, their L1 error measured, which may stop the loop
    and adapts ω; (3) columns whose sums underflow are updated in the log
    domain by the kernel (dense only), else the column scaling ``v`` is
    over-relaxed towards exactness; (4) scalings drifting far from 1 are
    absorbed into the kernel, after which the next row update is exact.
    """
    n, m = kernel.shape
    u, v = np.ones(n), np.ones(m)
    w = 1.0 if rules.warmup else rules.omega
    err, last_err, n_checks, errs, exact_rows = np.inf, np.inf, 0, [], True
    for it in range(rules.sweeps):
        check = it % rules.check_every == 0 or it == rules.sweeps - 1
        r = kernel.row_scaling(v)
        # (1) exact rows at a check (the error is then the plan's), else possibly relaxed
        u = r if (exact_rows or check or not rules.relax_rows) else _relaxed(u, r, w)
        exact_rows = False
        cs = kernel.col_sums(u)
        if check:
            # (2) the plan's column marginal against b
            err = kernel.column_error(v, cs)
            errs.append(err)
            if err <= rules.tol or it + 1 >= rules.cap or _stalled(errs, rules.stall):
                return u, v, err, it + 1
            n_checks += 1
            if rules.warmup and n_checks == 1:
                w = rules.omega
            elif err > last_err and w > 1.0:  # not contracting here: back off
                w = 1.0 + rules.backoff * (w - 1.0)
            last_err = err
        # (3) the column update, or a log-domain one where columns underflow
        if kernel.rescue_columns(u, cs):
            u, v = np.ones(n), np.ones(m)
            continue
        v = kernel.relaxed_column_scaling(v, cs, w)
        # (4) absorption keeps the scalings finite however far the potentials move
        if kernel.should_absorb(u, v):
            kernel.absorb(u, v)
            u, v, exact_rows = np.ones(n), np.ones(m), True
    return u, v, err, rules.sweeps


def _stalled(errs: list, stall: float) -> bool:
    """Whether the error fell by less than ``stall`` over the last :data:`STALL_WINDOW`."""
    return (
        bool(stall)
        and len(errs) > STALL_WINDOW
        and errs[-1] > (1 - stall) * errs[-1 - STALL_WINDOW]
    )


class DenseKernel:
    """The dense absorbed kernel ``G_ij = a_i b_j exp((f_i + g_j − C_ij)/ε)`` of a cost matrix.

    Absorption is an exact log-domain row update (a c-transform of ``g``, so
    rows sum to ``a``); columns that underflow get a log-domain column update.
    Mat-vecs use einsum, not BLAS: a threaded gemv waits for a busy second core.
    """

    def __init__(self, C: np.ndarray, a: np.ndarray, b: np.ndarray, g: np.ndarray):
        self.C, self.a, self.b = C, a, b
        self.loga, self.logb = np.log(a), np.log(b)
        self.G = np.empty_like(C)
        self.shape = C.shape
        self.g = g
        self.f = np.zeros(len(a))
        self.eps = np.inf

    def start(self, eps: float) -> None:
        """Rebuild the kernel at a new ε from ``g`` (rows exact)."""
        self.eps = eps
        self._rows()

    def _rows(self) -> None:
        G, eps = self.G, self.eps
        np.subtract(self.g + eps * self.logb, self.C, out=G)
        G /= eps
        mx = G.max(axis=1)
        G -= mx[:, None]
        np.exp(G, out=G)
        s = G.sum(axis=1)
        self.f = -eps * (mx + np.log(s))
        G *= (self.a / s)[:, None]

    def _cols(self) -> None:
        G, eps = self.G, self.eps
        np.subtract((self.f + eps * self.loga)[:, None], self.C, out=G)
        G /= eps
        mx = G.max(axis=0)
        G -= mx[None, :]
        np.exp(G, out=G)
        s = G.sum(axis=0)
        self.g = -eps * (mx + np.log(s))
        G *= (self.b / s)[None, :]

    def row_scaling(self, v: np.ndarray) -> np.ndarray:
        """The exact row scaling ``a / (G v)``."""
        return self.a / np.einsum("ij,j->i", self.G, v)

    def col_sums(self, u: np.ndarray) -> np.ndarray:
        """``c = Gᵀ u``: the plan's column sums are ``v c``."""
        return np.einsum("i,ij->j", u, self.G)

    def column_error(self, v: np.ndarray, c: np.ndarray) -> float:
        """L1 error ``‖v c − b‖₁`` of the plan's column marginal."""
        return float(np.abs(v * c - self.b).sum())

    def column_scaling(self, v: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The exact column scaling ``b / c`` (columns are positive: see :meth:`rescue_columns`)."""
        return self.b / c

    def relaxed_column_scaling(self, v: np.ndarray, c: np.ndarray, w: float) -> np.ndarray:
        """The column scaling over-relaxed by ``w`` from ``v`` (a new array)."""
        return _relaxed(v, self.column_scaling(v, c), w)

    def rescue_columns(self, u: np.ndarray, cs: np.ndarray) -> bool:
        if np.all(cs > 1e-280):
            return False
        self.f = self.f + self.eps * np.log(u)
        self._cols()
        return True

    def should_absorb(self, u: np.ndarray, v: np.ndarray) -> bool:
        return max(np.abs(np.log(u)).max(), np.abs(np.log(v)).max()) > 30.0

    def absorb(self, u: np.ndarray, v: np.ndarray) -> None:
        self.g = self.g + self.eps * np.log(v)
        self._rows()

    def fold(self, u: np.ndarray, v: np.ndarray) -> None:
        """Fold a stage's final scalings into the potentials (``G`` keeps the unscaled kernel)."""
        self.f = self.f + self.eps * np.log(u)
        self.g = self.g + self.eps * np.log(v)


@dataclass(eq=False)
class SparseKernel:
    """A sparse absorbed kernel ``K_ij = exp((f_i + g_j − C_ij)/ε)`` on a CSR pattern.

    ``data`` (overwritten, and the plan's data after :meth:`finish`) shares its
    pattern ``indptr``, ``indices`` with ``rows`` the row of each entry.
    Absorption multiplies the scalings into ``data`` when they leave
    [1e-50, 1e50]; ``lu``, ``lv`` accumulate the absorbed log-scalings (Δf/ε, Δg/ε).
    """

    data: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    rows: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def __post_init__(self):
        self.shape = (len(self.a), len(self.b))
        self.K = sp.csr_matrix((self.data, self.indices, self.indptr), shape=self.shape)
        self.Kt = self.K.T  # a CSC view sharing ``data``: its mat-vec is as fast, no copy
        self.lu, self.lv = np.zeros(self.shape[0]), np.zeros(self.shape[1])
        self._v_range = (None, 1.0, 1.0)  # the last relaxed column scaling, its min and max
        self._u_max = (None, 1.0)  # the last exact row scaling and its max
        # the last scalings times the masses, formed by the loops that made the scalings
        self._bv, self._au = (None, None), (None, None)

    def row_scaling(self, v: np.ndarray) -> np.ndarray:
        """The exact row scaling ``1 / K (b v)`` (0 on empty rows; its maximum is kept for
        :meth:`should_absorb`)."""
        last, bv = self._bv
        u = self.K @ (bv if last is v else self.b * v)
        au = np.empty_like(u)
        hi = _loops.inverse(u, self.a, au)
        self._u_max, self._au = (u, hi), (u, au)
        return u

    def col_sums(self, u: np.ndarray) -> np.ndarray:
        """``c = Kᵀ (a u)``: the plan's column sums are ``b v c``."""
        last, au = self._au
        return self.Kt @ (au if last is u else self.a * u)

    def column_error(self, v: np.ndarray, c: np.ndarray) -> float:
        """L1 error ``‖b v c − b‖₁`` of the plan's column marginal (one compiled pass)."""
        return float(_loops.column_error(self.b, v, c))

    def column_scaling(self, v: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The exact column scaling ``1 / c``; an empty column keeps its scaling ``v``."""
        return np.divide(1.0, c, out=v.copy(), where=c > 0)

    def relaxed_column_scaling(self, v: np.ndarray, c: np.ndarray, w: float) -> np.ndarray:
        """:meth:`column_scaling` over-relaxed by ``w`` from ``v`` (one compiled pass, which
        also keeps the new scaling's range for :meth:`should_absorb`)."""
        out, bv = np.empty_like(v), np.empty_like(v)
        lo, hi = _loops.relaxed_columns(v, c, float(w), self.b, out, bv)
        self._v_range, self._bv = (out, lo, hi), (out, bv)
        return out

    def rescue_columns(self, u: np.ndarray, cs: np.ndarray) -> bool:
        return False  # an empty column keeps its scaling (see :func:`scale`)

    def should_absorb(self, u: np.ndarray, v: np.ndarray) -> bool:
        last, lo, hi = self._v_range
        if last is not v:  # not the scaling this kernel last relaxed: measure it
            lo, hi = v.min(), v.max()
        last_u, u_hi = self._u_max
        if last_u is not u:  # likewise for the row scaling
            u_hi = u.max()
        return bool(hi > 1e50 or lo < 1e-50 or u_hi > 1e50)

    def absorb(self, u: np.ndarray, v: np.ndarray) -> None:
        self.data *= u[self.rows]
        self.data *= v[self.indices]
        self.lu += _log_safe(u)
        self.lv += np.log(v)

    def finish(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Fold the final scalings into ``lu``, ``lv`` and return the plan's data."""
        self.data *= (self.a * u)[self.rows]
        self.data *= (self.b * v)[self.indices]
        self.lu += _log_safe(u)
        self.lv += np.log(v)
        return self.data


def _log_safe(v: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        out = np.log(v)
    out[~np.isfinite(out)] = 0.0  # empty or underflowed row: leave that potential unchanged
    return out


@dataclass(frozen=True)
class SinkhornOptions:
    """Options of the dense Sinkhorn solver (see :func:`solve_sinkhorn`).

    Attributes
    ----------
    epsilon : float, optional
        Final regularisation in pixel^p (cost units).
    blur : float, optional
        Alternatively, a blur length in pixels: ``ε = blur**p``. Give at most
        one of ``epsilon`` and ``blur``; default ``blur = 1`` pixel (ε = 1 px^p),
        fine enough that plans only spread over about one pixel.
    tol : float
        Stop when the marginal violation (L1) is at most ``tol``.
    scaling : float in (0, 1)
        ε-scaling factor: stages ``ε_k = D^p · scaling^k`` down to ``epsilon``,
        with D the diameter of the two clouds' bounding box. Each stage starts
        from the previous stage's potentials.
    stage_tol, stage_iter : float, int
        Intermediate stages stop at marginal error ``stage_tol`` or after
        ``stage_iter`` sweeps.
    max_iter : int
        Total sweep budget; exceeding it gives ``converged=False`` and a
        :class:`TransportConvergenceWarning`.
    max_entries : int
        Refuse problems with N·M above this (the kernel is dense, 2 × 8·N·M bytes).
    omega : float in [1, 2)
        Over-relaxation factor of the scaling sweeps (1 = plain Sinkhorn); it is
        halved towards 1 whenever the error stops decreasing (sweep counts per
        ω in ``benchmarks/RESULTS.md``).
    warm_stages : int
        With a warm start, ε-scaling restarts ``warm_stages`` stages above the
        state's ε (0 = directly at the target ε).
    """

    epsilon: float | None = None
    blur: float | None = None
    tol: float = 1e-6
    scaling: float = 0.5
    stage_tol: float = 1e-3
    stage_iter: int = 50
    max_iter: int = 20_000
    max_entries: int = 40_000_000
    omega: float = 1.8
    warm_stages: int = 0

    def __post_init__(self):
        if self.epsilon is not None and self.blur is not None:
            raise ValueError("give epsilon (pixel^p) or blur (pixels), not both")
        if self.blur is not None and not (np.isfinite(self.blur) and self.blur > 0):
            raise ValueError(f"blur must be a positive number of pixels, got {self.blur!r}")
        eps = self.epsilon
        if eps is not None and not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"epsilon must be positive and finite, got {eps!r}")
        if not 1.0 <= self.omega < 2.0:
            raise ValueError(f"omega must be in [1, 2), got {self.omega!r}")
        if not 0.0 < self.scaling < 1.0:
            raise ValueError(f"scaling must be in (0, 1), got {self.scaling!r}")

    def final_epsilon(self, p: int) -> float:
        """The final ε in pixel^p: ``epsilon``, or ``blur**p``, or 1."""
        if self.blur is not None:
            return float(self.blur) ** p
        return 1.0 if self.epsilon is None else float(self.epsilon)


def transport_sinkhorn(x, a, y, b, p: int = 2, *, warm_start=None, **options) -> TransportResult:
    """Entropic OT (Eq. 5); keyword options as in :class:`SinkhornOptions`."""
    return solve_sinkhorn(
        x, a, y, b, p, make_options(SinkhornOptions, options, "sinkhorn"), warm_start=warm_start
    )


def solve_sinkhorn(
    x, a, y, b, p: int, options: SinkhornOptions, *, warm_start=None, return_plan: bool = True
) -> TransportResult:
    """Entropic OT (Eq. 5) by stabilised Sinkhorn iterations with ε-scaling and warm starts.

    Minimises ``⟨P, C⟩ + ε KL(P | a ⊗ b)`` over plans with marginals a, b,
    ``C_ij = |x_i − y_j|^p``, on a dense kernel. The returned ``cost`` is the
    transport cost ``⟨P_ε, C⟩`` of the entropic plan (no entropy term); it
    decreases to the exact W_p^p as ε → 0.

    Parameters
    ----------
    x, a, y, b, p
        As in :func:`otsil.ot.transport`.
    options : SinkhornOptions
    warm_start : DualPotentials, optional
        State of a previous solve (``result.state``). Its target potential ``g`` is
        reused when the target has the same size M (the source may change), and
        the ε-scaling starts at ``max(warm_start.epsilon, epsilon) / scaling**warm_stages``
        instead of D^p, so a slightly changed problem converges in fewer sweeps.
        Other states are ignored (cold start).
    return_plan : bool
        Ignored: the dense plan is formed anyway.

    Returns
    -------
    TransportResult
        Dense plan (ndarray), ``error`` the marginal violation,
        ``iterations`` the sweeps over all stages, ``state`` the final potentials.

    Notes
    -----
    Implemented here rather than by calling ``ot.sinkhorn(method="sinkhorn_log")``,
    which recomputes a dense log-sum-exp every sweep and has no ε-scaling,
    whereas kernel scaling with absorption needs two mat-vecs per sweep. The
    plans agree with POT's to 1e-10 (tested); timings in ``benchmarks/RESULTS.md``.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[0.0, 0.0], [10.0, 0.0]])
    >>> r = transport_sinkhorn(x, None, x + [0.0, 3.0], None, blur=0.5)
    >>> round(r.cost, 6), r.error <= 1e-6
    (9.0, True)
    """
    t0 = time.perf_counter()
    x, a, y, b, p = check_problem(x, a, y, b, p)
    epsilon = options.final_epsilon(p)
    n, m = len(x), len(y)
    if n * m > options.max_entries:
        raise ValueError(
            f"sinkhorn problem too large for a dense kernel: {n} x {m} > max_entries="
            f"{options.max_entries}; coarsen the distributions or use solver='multiscale'"
        )
    # zero-mass samples are dropped (log 0) and put back with empty rows/columns
    si, tj = np.flatnonzero(a > 0), np.flatnonzero(b > 0)
    xs, ys = x[si], y[tj]
    warm = warm_start if _warm(warm_start, m) else None
    g0 = np.zeros(len(tj)) if warm is None else np.asarray(warm.g, dtype=np.float64)[tj]
    kernel = DenseKernel(cost_matrix(xs, ys, p), a[si], b[tj], g0)
    stages = _stages(xs, ys, p, epsilon, options, warm)
    iters, converged = _run_stages(kernel, stages, options)
    value = _entropic_value(kernel.G, kernel.C, a[si], b[tj], epsilon)
    kernel.C = None  # free the cost matrix before the gradient pass
    P = kernel.G
    if len(si) < n or len(tj) < m:
        P = np.zeros((n, m))
        P[np.ix_(si, tj)] = kernel.G
    f_full, g_full = np.zeros(n), np.zeros(m)
    f_full[si], g_full[tj] = kernel.f, kernel.g
    state = DualPotentials(f_full, g_full, epsilon)
    res = result_from_plan(
        (x, a, y, b, p),
        P,
        t0,
        solver="sinkhorn",
        converged=converged,
        iterations=iters,
        state=state,
        epsilon=epsilon,
        entropic_cost=value,
    )
    if not converged:
        warnings.warn(
            f"sinkhorn stopped after {iters} sweeps with marginal error {res.error:.2e} > "
            f"tol={options.tol:g} (epsilon={epsilon:g}); raise max_iter or epsilon",
            TransportConvergenceWarning,
            stacklevel=3,
        )
    return res


def _entropic_value(P: np.ndarray, C: np.ndarray, a, b, epsilon: float) -> float:
    """``⟨P, C⟩ + ε Σ P log(P / (a b))`` over the plan's positive entries (Eq. 5).

    With both marginals met, the ``− Σ P + Σ a b`` of the generalised KL cancel.
    """
    pos = P > 0
    ratio = P[pos] / (a[:, None] * b[None, :])[pos]
    return float(np.sum(P * C) + epsilon * np.sum(P[pos] * np.log(ratio)))


def _warm(state, m: int) -> bool:
    return isinstance(state, DualPotentials) and state.g.shape == (m,)


def _stages(xs, ys, p, epsilon, options: SinkhornOptions, warm_start) -> list[float]:
    """ε of each stage: geometric by ``scaling`` from the warm state's ε (or D^p) to ``epsilon``."""
    if warm_start is not None:
        eps_start = max(float(warm_start.epsilon), epsilon) / options.scaling**options.warm_stages
    else:
        lo = np.minimum(xs.min(axis=0), ys.min(axis=0))
        hi = np.maximum(xs.max(axis=0), ys.max(axis=0))
        eps_start = max(float(np.linalg.norm(hi - lo)) ** p, epsilon)
    stages = [eps_start]
    while stages[-1] * options.scaling > epsilon:
        stages.append(stages[-1] * options.scaling)
    if stages[-1] != epsilon:
        stages.append(epsilon)
    return stages


def _run_stages(kernel: DenseKernel, stages: list[float], options: SinkhornOptions):
    """ε-scaling: :func:`scale` at each ε, from the previous stage's potentials.

    Intermediate stages stop at ``stage_tol`` or after ``stage_iter`` sweeps;
    the last one runs to ``tol`` within what is left of ``max_iter``.
    Returns ``(sweeps, converged)``; ``kernel.G`` holds the plan.
    """
    iters, err, final = 0, np.inf, False
    u = v = None
    for k, eps in enumerate(stages):
        final = k == len(stages) - 1
        left = options.max_iter - iters
        rules = ScalingRules(
            tol=options.tol if final else max(options.tol, options.stage_tol),
            sweeps=max(1, left) if final else options.stage_iter,
            cap=max(1, left),
            omega=options.omega,
            check_every=5,
            relax_rows=True,
            warmup=True,
            backoff=0.5,
        )
        kernel.start(eps)
        u, v, err, done = scale(kernel, rules)
        iters += done
        kernel.fold(u, v)
        if iters >= options.max_iter:
            break
    kernel.G *= u[:, None]
    kernel.G *= v[None, :]
    return iters, final and err <= options.tol
