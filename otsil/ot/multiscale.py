"""Fast optimal transport for large 2D problems: multiscale ε-scaling Sinkhorn (paper Eq. 5).

The ``"multiscale"`` solver, which ``transport(solver="auto")`` picks for
large p = 2 problems. Both clouds are binned on a pyramid of nested square
grids (cell sizes 2, 4, 8, … pixels, cells at their mass centroids, masses
summed); entropic OT is solved with ε-scaling from the squared diameter down
to ``blur**p``, on the coarsest grid while the blur is large and on finer
grids as it shrinks (one grid level per halving of the blur, as in GeomLoss).
The coarsest level is dense; every finer level keeps only the children of the
pairs the coarser plan kept, truncated to plan weights within
``exp(−truncate)`` of their row's or column's largest (a block-sparse kernel,
GeomLoss-style), so the work at the finest level is proportional to the
number of points times a few dozen neighbours. At the final ε the target may
stay on a grid of cells no larger than twice the blur (``target_cell``) while
the source goes down to its points: the cost to a binned target is the binned
cost plus the cells' variance, so nothing is lost but a little extra blur,
and the finest, most expensive level is avoided. Potentials are carried to a
finer level by their first-order Taylor expansion around the coarse cell (the
slope is the coarse plan's gradient, :mod:`otsil.ot.gradient`) followed by
one exact symmetric c-transform on the fine kernel.

Each level is solved by the Sinkhorn loop of :mod:`otsil.ot.sinkhorn` on a
:class:`~otsil.ot.sinkhorn.SparseKernel` (scipy sparse mat-vecs, no BLAS);
building a level's truncated kernel (candidate pairs, costs, c-transform
sums, pruning) runs in numba-compiled loops (:mod:`otsil.ot._loops`, checked
against the numpy formulation in the tests). The target scaling is
over-relaxed (``omega``), the source scaling is exact, so the plan's source
marginal is exact and its target marginal's L1 error, reported as ``error``,
is what ``tol`` bounds. Scalings that leave [1e-50, 1e50] are absorbed into
the kernel, so small blurs (below a pixel on pixel grids) stay finite; they
converge slowly there and say so (``converged=False``).

Coarse levels only prepare the finer ones: they stop at ``inner_tol``, or
once their error stalls (``inner_stall``), leaving a smooth residual that the
next level removes faster than the coarse one would. For the same reason the
ε stage just before the final one is skipped when it would be solved on the
final stage's own grid levels (``prepare_final``): the final stage is refined
from the last coarser level directly at its ε, on a narrower support.

On request (``error_bound``) the result carries ``cost_error_bound``, an
upper bound on ``cost − W_p^p`` from a dual feasible pair built from the
final target potential (its c-transform over the final support's point pairs).

A warm start (the deformation loop solves a moved source against the same
target) reuses the target's pyramid and its cells' variances. Its potentials
are not reused: between two loop iterations the potentials move by hundreds
of ε at a 1 px blur (sources move several pixels), so starting from them is
no better than the coarse-to-fine start, and at worst it underflows.

The cost is ``|x − y|^p``; the reported cost is the transport cost of the
returned plan, ``Σ P_ij |x_i − y_j|^p`` (W_p^p of that plan), which exceeds
the exact W_p^p by roughly ``ε`` per unit mass for p = 2 (entropic blur).
Measurements of speed and accuracy are in ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from otsil.ot import _loops
from otsil.ot.gradient import barycenter, gradient_p1, gradient_p2, unit_weights
from otsil.ot.grid import bin_points, ragged_arange, segment_ids
from otsil.ot.options import make_options
from otsil.ot.result import TransportResult, check_problem
from otsil.ot.sinkhorn import ScalingRules, SparseKernel, _inverse, _log_safe, scale

__all__ = [
    "MultiscaleOptions",
    "MultiscaleState",
    "solve_checked",
    "solve_multiscale",
    "solve_multiscale_with",
]

#: The coarse pairs of a fine point are kept within ``exp(−_MID_MARGIN · truncate)`` of its
#: best before they are expanded into their children (the children spread around them).
_MID_MARGIN = 2.0


@dataclass(frozen=True)
class MultiscaleOptions:
    """Options of the multiscale solver (see :func:`solve_multiscale` for each one)."""

    tol: float = 1e-2
    blur: float = 1.0
    scaling: float = 0.5
    truncate: float | None = None
    cell: float = 2.0
    coarsening: float = 2.0
    dense_size: int = 400
    max_iter: int = 300
    inner_tol: float = 3e-3
    inner_iter: int = 300
    inner_stall: float = 0.1
    omega: float = 1.5
    target_cell: float | None = None
    relative_blur: float = 0.0
    source_cell: float = 0.0
    prepare_final: bool = False
    error_bound: bool = False

    def __post_init__(self):
        for name in ("tol", "blur", "cell") + (("truncate",) if self.truncate is not None else ()):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive number, got {val!r}")
        if not 0 < self.scaling < 1:
            raise ValueError(f"scaling must be in (0, 1), got {self.scaling}")
        if not 1.0 <= self.omega < 2.0:
            raise ValueError(f"omega must be in [1, 2), got {self.omega}")

    def truncation(self, p: int) -> float:
        """``truncate``, defaulting to 5 for p = 2 and 6 for p = 1 (whose exponential
        kernel needs the wider support to converge at sub-pixel blurs)."""
        if self.truncate is not None:
            return float(self.truncate)
        return 5.0 if p == 2 else 6.0


@dataclass(frozen=True, eq=False)
class _Level:
    """One grid level of a cloud, cells ordered so each parent's children are contiguous."""

    x: np.ndarray  # (n, 2) mass centroids
    a: np.ndarray  # (n,) masses
    child_ptr: np.ndarray | None  # (n + 1,): children of cell k are [ptr[k], ptr[k+1]) one finer


@dataclass(frozen=True, eq=False)
class _Pyramid:
    levels: list[_Level]  # levels[0] = the points themselves (permuted), then coarser
    perm: np.ndarray  # levels[0].x == points[perm]


@dataclass(frozen=True, eq=False)
class _Target:
    """The target's pyramid, reused by warm starts (the target is usually the same mask)."""

    pyramid: _Pyramid
    sizes: list[float]
    cell: float
    cells: dict = field(default_factory=dict)  # level -> _cells(pyramid, level), filled on use

    def cells_of(self, level: int):
        if level not in self.cells:
            self.cells[level] = _cells(self.pyramid, level)
        return self.cells[level]


@dataclass(frozen=True, eq=False)
class MultiscaleState:
    """Warm-start state of :func:`solve_multiscale` (pass back as ``warm_start``).

    Holds the target (positions, masses and pyramid, which a warm start
    reuses), the cost exponent and final ε, and for inspection the target
    potential reached on each pyramid level (internal point order; None for
    levels that were skipped).
    """

    y: np.ndarray
    b: np.ndarray
    p: int
    eps: float
    target: _Target
    g_levels: list


def _pyramid(x: np.ndarray, a: np.ndarray, sizes: list[float], origin: np.ndarray) -> _Pyramid:
    """Nested grid levels (finest first), each sorted by parent so children are contiguous."""
    xs, ms, parents = [x], [a], []
    for h in sizes:
        c, m, inv = bin_points(xs[-1], ms[-1], h, origin)
        xs.append(c)
        ms.append(m)
        parents.append(inv)
    top = len(xs) - 1
    rank = np.arange(len(xs[top]))  # new position of each old cell of the level above
    new_x, new_a, ptrs = {top: xs[top]}, {top: ms[top]}, {top: None}
    order = rank
    for k in range(top - 1, -1, -1):
        par = rank[parents[k]]
        order, ptrs[k + 1] = _loops.group_by(par, len(xs[k + 1]))
        new_x[k], new_a[k] = _rows(xs[k], order), ms[k][order]
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
    ptrs[0] = None
    levels = [_Level(new_x[k], new_a[k], ptrs[k]) for k in range(top + 1)]
    return _Pyramid(levels, order if top > 0 else np.arange(len(x)))


def _bounds(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate minimum and maximum of (N, 2) points (column by column: ``min(0)``
    on a C-ordered (N, 2) array reduces two values at a time, much slower)."""
    cols = (x[:, 0], x[:, 1])
    return np.array([c.min() for c in cols]), np.array([c.max() for c in cols])


def _rows(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``x[idx]`` for a 2-D ``x``: ``take`` along axis 0 is much faster than fancy indexing."""
    return np.take(x, idx, axis=0)


def _dot(u: np.ndarray, v: np.ndarray) -> float:
    """``u · v`` without BLAS: its threaded dot waits for a busy second core."""
    return float(np.einsum("i,i->", u, v))


def _cost(x: np.ndarray, y: np.ndarray, rows: np.ndarray, cols: np.ndarray, p: int) -> np.ndarray:
    """``|x_rows − y_cols|^p`` (gathers one coordinate at a time: 2D fancy indexing is slow)."""
    c = np.ascontiguousarray(x[:, 0])[rows]
    c -= np.ascontiguousarray(y[:, 0])[cols]
    c *= c
    d = np.ascontiguousarray(x[:, 1])[rows]
    d -= np.ascontiguousarray(y[:, 1])[cols]
    d *= d
    c += d
    return c if p == 2 else np.sqrt(c, out=c)


def _columns(x: np.ndarray) -> np.ndarray:
    """(N, 2) points as two contiguous columns, each multiplied separately by sparse plans."""
    return [np.ascontiguousarray(x[:, k]) for k in range(2)]


@dataclass(eq=False)
class _Support:
    """Sparse kernel pattern of one level in CSR form, with the cost of each pair."""

    indptr: np.ndarray
    indices: np.ndarray
    rows: np.ndarray
    cost: np.ndarray
    shape: tuple[int, int]

    def kernel(self, f: np.ndarray, g: np.ndarray, eps: float) -> np.ndarray:
        """Absorbed kernel ``exp((f_i + g_j − C_ij)/ε)`` on the pattern (its data)."""
        s = f[self.rows]
        s += g[self.indices]
        s -= self.cost
        s *= 1.0 / eps
        np.minimum(s, 300.0, out=s)  # guard only: well-scaled potentials keep s ≲ 10
        np.exp(s, out=s)
        return s

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """``data`` on this pattern as a CSR matrix."""
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)


def _dense_support(x: np.ndarray, y: np.ndarray, p: int) -> _Support:
    n, m = len(x), len(y)
    rows = np.repeat(np.arange(n), m)
    cols = np.tile(np.arange(m), n)
    return _Support(np.arange(n + 1) * m, cols, rows, _cost(x, y, rows, cols, p), (n, m))


def _slopes(sup: _Support, plan: sp.csr_matrix, x, y, p: int):
    """Gradient per unit mass of each side's potential under ``plan`` (Taylor slopes).

    This is the plan-fixed gradient (:mod:`otsil.ot.gradient`) of each side;
    a row or column the plan leaves empty (a massless cell) gets slope 0.
    """
    pt = plan.T
    rs = plan @ np.ones(sup.shape[1])
    cs = pt @ np.ones(sup.shape[0])
    if p == 2:
        sx, sy = gradient_p2(x, rs, plan @ y), gradient_p2(y, cs, pt @ x)
    else:
        unit = sup.matrix(unit_weights(plan.data, sup.cost))
        sx = gradient_p1(x, unit @ np.ones(sup.shape[1]), unit @ y)
        sy = gradient_p1(y, unit.T @ np.ones(sup.shape[0]), unit.T @ x)
    return _per_unit(sx, rs), _per_unit(sy, cs)


def _per_unit(v: np.ndarray, mass: np.ndarray) -> np.ndarray:
    return np.divide(v, mass[:, None], out=np.zeros_like(v), where=mass[:, None] > 0)


def _positive(m: np.ndarray) -> np.ndarray:
    """Masses for pruning weights: zeros count as tiny positive masses, so that a
    massless row or column is still pruned by its own kernel rather than kept whole."""
    return np.where(m > 0, m, 1e-12 * m.max()) if m.min() <= 0 else m


def _weights(sup: _Support, f, g, eps: float, a, b) -> np.ndarray:
    """``a_i K_ij b_j`` on the pattern, positive masses (the plan of the kernel's scalings)."""
    w = _positive(b)[sup.indices]
    w *= sup.kernel(f, g, eps)
    w *= _positive(a)[sup.rows]
    return w


def _prune(sup: _Support, w: np.ndarray, truncate: float) -> tuple[_Support, np.ndarray]:
    """Pairs whose weight ``w`` is within exp(−truncate) of their row's or column's largest.

    Potential updates are per-row or per-column constants, so a kernel scaled by
    the masses (``a_i K_ij b_j``) decides as well as the plan.
    """
    ptr, idx, rows, cost, w = _loops.prune(
        sup.indptr, sup.indices, sup.cost, w, sup.shape[1], np.exp(-truncate)
    )
    return _Support(ptr, idx, rows, cost, sup.shape), w


@dataclass(frozen=True, eq=False)
class _Refinement:
    """What one step down the pyramid starts from: the coarse level's solve and the levels.

    ``plan`` is the Sinkhorn plan's data on ``sup``, or None after a
    refinement (then the kernel of ``f``, ``g`` at ``eps_c`` scaled by the
    masses stands in). ``src`` and ``tgt`` are the finer levels (``tgt`` is
    ``tgt_c`` when only the source goes down).
    """

    sup: _Support
    plan: np.ndarray | None
    f: np.ndarray
    g: np.ndarray
    eps_c: float
    src_c: _Level
    tgt_c: _Level
    src: _Level
    tgt: _Level


def _converged_coarse(step: _Refinement, p: int, truncate: float):
    """The coarse level's support pruned under its converged plan, and the Taylor slopes."""
    plan = step.plan
    if plan is None:
        plan = _weights(step.sup, step.f, step.g, step.eps_c, step.src_c.a, step.tgt_c.a)
    sup, plan = _prune(step.sup, plan, truncate)
    return (sup, *_slopes(sup, sup.matrix(plan), step.src_c.x, step.tgt_c.x, p))


def _refine(step: _Refinement, p: int, eps: float, truncate: float):
    """Carry the support and potentials one level down on both sides.

    Each fine source point is tried against its parent's coarse partners, pruned
    with a margin (the partners' children spread around them); the kept partners
    are expanded into their children, the fine potentials are the coarse ones'
    Taylor expansions followed by one exact symmetric c-transform, and the fine
    pairs are truncated (:func:`otsil.ot._loops.refine_pairs`). Returns the fine
    ``(support, f, g)``.
    """
    sup, sx, sy = _converged_coarse(step, p, truncate)
    fbar = _taylor(step.f, sx, step.src_c, step.src)
    gbar = _taylor(step.g, sy, step.tgt_c, step.tgt)
    ptr, idx, rows, cost, rsum, csum = _loops.refine_pairs(
        sup.indptr,
        sup.indices,
        step.src_c.child_ptr,
        step.tgt_c.child_ptr,
        _sides(step.src),
        _sides(step.tgt),
        f=fbar,
        coarse=_sides(step.tgt_c),
        gc=step.g,
        g=gbar,
        eps=float(eps),
        p=p,
        cut_mid=np.exp(-_MID_MARGIN * truncate),
        cut=np.exp(-truncate),
    )
    fine = _Support(ptr, idx, rows, cost, (len(fbar), len(gbar)))
    return fine, fbar - eps * _log_safe(rsum), gbar - eps * _log_safe(csum)


def _refine_source(step: _Refinement, p: int, eps: float, truncate: float):
    """Carry the source side one level down, the target level staying as it is.

    Each fine source point takes its parent's partners (pruned to those within
    ``exp(−truncate)`` of its best, as the coarse plan kept them), its potential
    the parent's Taylor expansion followed by one exact c-transform.
    """
    sup, sx, _ = _converged_coarse(step, p, truncate)
    # the children's partners lie within the parent's at the new ε, with a margin for their
    # offsets from the parent (a narrower set than the parent's own at eps_c)
    w = _weights(sup, step.f, step.g, eps, step.src_c.a, step.tgt_c.a)
    sup, _ = _prune(sup, w, _MID_MARGIN * truncate)
    fbar = _taylor(step.f, sx, step.src_c, step.src)
    ptr, idx, rows, cost, rsum = _loops.refine_source_pairs(
        sup.indptr,
        sup.indices,
        step.src_c.child_ptr,
        _sides(step.src),
        _sides(step.tgt_c),
        f=fbar,
        gc=step.g,
        eps=float(eps),
        p=p,
        cut=np.exp(-_MID_MARGIN * truncate),
    )
    fine = _Support(ptr, idx, rows, cost, (len(fbar), sup.shape[1]))
    return fine, fbar - eps * _log_safe(rsum), step.g


def _taylor(f, slope, coarse: _Level, fine: _Level) -> np.ndarray:
    """First-order expansion of a coarse potential at each cell's children."""
    par = segment_ids(coarse.child_ptr)
    return f[par] + np.einsum("ij,ij->i", _rows(slope, par), fine.x - _rows(coarse.x, par))


def _sides(level: _Level) -> tuple[np.ndarray, ...]:
    """A level as the compiled loops take it: x, y, masses, positive masses."""
    x = level.x
    return np.ascontiguousarray(x[:, 0]), np.ascontiguousarray(x[:, 1]), level.a, _positive(level.a)


@dataclass(frozen=True)
class _Stage:
    """One ε of the schedule and the grid levels it is solved on.

    ``level`` is the level (both sides) while the stage is not the final one;
    if it is the final one (the schedule's last, or the first below
    ``relative_blur · W``), the target stops at ``t_final`` and the source
    goes on down alone to ``s_final``.
    """

    sigma: float
    eps: float
    level: int
    t_final: int
    s_final: int
    last: bool


def _sigmas(diameter: float, blur: float, scaling: float, cell: float) -> list[float]:
    """Blur lengths: geometric from the diameter while grids are used, then ``blur``."""
    sig = [diameter]
    while sig[-1] * scaling > max(blur, cell):
        sig.append(sig[-1] * scaling)
    sig.append(blur)
    return sig


def _schedule(diameter: float, sizes: list[float], p: int, opt: MultiscaleOptions) -> list[_Stage]:
    """The stages of a solve, precomputed from the blur schedule and the grid sizes.

    A grid level is used while its cell is at most ``coarsening·σ``. At the
    final ε (p = 2 only: the cost to a binned side splits exactly into the
    binned cost and the cells' variance) the target stays on cells of at most
    ``target_cell`` (default ``2σ``), the source on cells of at most
    ``source_cell`` and no coarser than the target's.
    """
    stages = []
    sigmas = _sigmas(diameter, opt.blur, opt.scaling, opt.cell / opt.coarsening)
    for k, sigma in enumerate(sigmas):
        t_cell = 2.0 * sigma if opt.target_cell is None else opt.target_cell
        t_final = sum(1 for h in sizes if h <= t_cell) if p == 2 else 0
        s_final = min(sum(1 for h in sizes if h <= opt.source_cell) if p == 2 else 0, t_final)
        level = sum(1 for h in sizes if h <= opt.coarsening * sigma)
        stages.append(_Stage(sigma, sigma**p, level, t_final, s_final, k == len(sigmas) - 1))
    return stages


@dataclass(eq=False)
class _LevelState:
    """Where the coarse-to-fine solve stands: grid levels, support, potentials, plan.

    ``data`` is the latest plan's data on ``sup`` (None until the level is
    solved); ``eps`` the ε that ``f``, ``g`` (and ``data``) belong to.
    """

    s_level: int
    t_level: int
    sup: _Support
    f: np.ndarray
    g: np.ndarray
    data: np.ndarray | None = None
    eps: float | None = None

    def step(self, src: _Pyramid, tgt: _Pyramid, both: bool) -> _Refinement:
        """The refinement one level down (both sides, or the source alone)."""
        s, t = self.s_level, self.t_level
        fine_t = tgt.levels[t - 1] if both else tgt.levels[t]
        return _Refinement(
            self.sup,
            self.data,
            self.f,
            self.g,
            self.eps,
            src.levels[s],
            tgt.levels[t],
            src.levels[s - 1],
            fine_t,
        )


def _prepares_last(stage: _Stage, nxt: _Stage) -> bool:
    """Whether ``stage`` is the one before the schedule's last, on the grid level where the
    last is solved on both sides (a source that goes on down to finer cells alone starts
    from the plan solved on that level, which skipping would leave unsolved)."""
    return nxt.last and stage.level == nxt.t_final == nxt.s_final


def _descend(st: _LevelState, stage: _Stage, final: bool, pyr, p: int, truncate: float):
    """Refine ``st`` in place down to the levels of ``stage`` (``pyr = (src, tgt)``).

    Both sides go down together to the stage's level; at the final stage the
    source then goes on alone. A refined level has no plan until it is solved.
    """
    src, tgt = pyr
    want = min(stage.t_final, st.t_level) if final else stage.level
    while st.t_level > want:
        st.sup, st.f, st.g = _refine(st.step(src, tgt, True), p, stage.eps, truncate)
        st.s_level, st.t_level, st.data, st.eps = st.s_level - 1, st.t_level - 1, None, stage.eps
    while final and st.s_level > stage.s_final:
        st.sup, st.f, st.g = _refine_source(st.step(src, tgt, False), p, stage.eps, truncate)
        st.s_level, st.data, st.eps = st.s_level - 1, None, stage.eps


def _solve_level(st: _LevelState, pyr, eps: float, rules: ScalingRules):
    """Sinkhorn at ``eps`` on the current support; updates ``st``, returns (error, sweeps)."""
    src, tgt = pyr
    kernel = SparseKernel(
        st.sup.kernel(st.f, st.g, eps),
        st.sup.indptr,
        st.sup.indices,
        st.sup.rows,
        src.levels[st.s_level].a,
        tgt.levels[st.t_level].a,
    )
    u, v, err, sweeps = scale(kernel, rules)
    st.data = kernel.finish(u, v)
    st.f, st.g, st.eps = st.f + eps * kernel.lu, st.g + eps * kernel.lv, eps
    return err, sweeps


def solve_multiscale(
    x, a, y, b, p: int = 2, *, warm_start=None, return_plan: bool = True, **options
) -> TransportResult:
    """Entropic OT between large 2D clouds by multiscale ε-scaling Sinkhorn (Eq. 5).

    Parameters
    ----------
    x, y : array_like, shape (N, 2), (M, 2)
        Source and target positions in pixel units.
    a, b : array_like or None
        Masses (uniform when None, rescaled to sum to one).
    p : {1, 2}
        Cost exponent of ``|x − y|^p``.
    warm_start : MultiscaleState, optional
        ``result.state`` of a previous solve. When it was solved against the same
        target (positions and masses) with the same ``cell``, the target's pyramid
        is reused; otherwise it is ignored. The result equals the cold solve's.
    return_plan : bool
        Form the sparse plan (N, M) in the caller's point order. It holds about
        ``N · 20 (σ/h)²`` entries for a final blur σ on a target of pixel
        spacing h, most of the time and memory of a large solve. Cost,
        gradient and barycentres do not need it: pass False for large problems.
    **options
        :class:`MultiscaleOptions`:

        tol : float
            Stop when the plan's target marginal is within ``tol`` in L1 (its
            source marginal is exact). Reported as ``error``.
        blur : float
            Final blur length σ in pixels; ε = σ**p in cost units (pixel² for
            p = 2, pixels for p = 1). The kernel is ``exp(−|x − y|^p / ε)``. Any
            positive value works (blurs below a pixel included); the cost tends
            to the exact W_p^p as σ → 0, at the price of more iterations.
        scaling : float
            Factor by which σ shrinks per ε-scaling step (GeomLoss' ``scaling``).
        truncate : float, optional
            Pairs whose plan weight is below ``exp(−truncate)`` times both their
            row's and their column's largest are dropped from the kernel.
            Default 5 for p = 2, 6 for p = 1, whose exponential kernel needs the
            wider support to converge at sub-pixel blurs.
        cell : float
            Cell size in pixels of the finest grid level above the points; each
            coarser level doubles it.
        coarsening : float
            A grid level is used while its cell size is at most ``coarsening·σ``.
        dense_size : int
            The coarsest level has at most about this many cells and is solved densely.
        max_iter : int
            Cap on the Sinkhorn iterations at the final ε.
        inner_tol, inner_iter : float, int
            Tolerance and iteration cap of the coarser levels.
        inner_stall : float
            A coarser level also stops once its error has fallen by less than
            this fraction over the last 20 iterations (0: never): far from
            convergence the coarse levels' error stalls near ``inner_tol``, and
            the finer level removes that smooth residual faster.
        omega : float
            Over-relaxation of the target scaling, in [1, 2) (1: plain Sinkhorn);
            it drops to 1 at a level as soon as the error grows. Default 1.5,
            whose update ``v (v̂/v)^1.5`` takes a square root per column
            instead of a power, the costliest vector operation of a sweep.
        target_cell : float, optional
            At the final ε (p = 2) the target stays binned on its coarsest grid
            level with cells of at most this size in pixels, and only the source
            goes down to its points; default ``2·blur`` (blurs of 0.5 px or less
            use the target's points). 0 never bins. The returned plan splits
            each cell's share among the cell's points in proportion to their
            masses: a coupling of the given points with the same barycentres
            and gradient, whose cost (reported, exact for that plan) is the
            binned cost plus the cells' variance, an upper bound that the
            binning raises by at most ``Σ_j b_j |y_j − ŷ_cell(j)|²`` (≤ h²/2).
        relative_blur : float
            Stop the ε-scaling early, at the first blur ``σ ≤ relative_blur · W̃``
            where ``W̃`` is the W_p of the latest level's plan (0, the default:
            always go down to ``blur``). Mass that travels far needs no fine
            blur: the entropic bias of the cost relative to itself is about
            (σ/W)², but each sample's barycentre is then blurred by σ, coarser
            than ``blur``. The ε used is reported as ``epsilon``. With a dense
            source, combine it with ``source_cell``: otherwise the source is
            refined to its points from a coarse level, which can cost more than
            the blur saves.
        source_cell : float
            As ``target_cell`` for the source, default 0 (the source's points);
            at most the target's cell. For dense sources such as pixel sets. The
            reported cost and the plan are those of the split coupling (the
            binned cost plus the source cells' variance); the gradient and
            barycentres move each point with its cell,
            ``ŷ_i = x_i + (ŷ_cell − x_cell)``: the binned solve's map applied as
            a translation per cell, leaving out the variance term's gradient,
            which would pull a cell's points together (so they are not the
            gradient of the reported cost, nor the returned plan's barycentres).
        prepare_final : bool
            Solve the ε-scaling stage just before the final ε when it lies on
            the grid level of the final stage, source and target (True), or
            skip it (False, the default): the final stage is then refined
            from the last coarser level and solved at its ε directly. Such a
            stage only prepares the final one on the same grid, at the price
            of its own sweeps on the finest kernel, while the coarser level's
            potentials, carried down at the final ε, start the final stage
            about as close to its solution and on a narrower support. A stage
            that ``relative_blur`` makes final is never skipped, nor one
            before a final stage whose source goes on down alone
            (``source_cell`` finer than the target's final cells), which
            starts from the plan solved on that level.
        error_bound : bool
            Also compute ``cost_error_bound``, an upper bound on ``cost − W_p^p``
            (an extra pass over the final support's point pairs): the reported
            cost minus the dual value ``Σ a_i φ_i + Σ b_j ψ_j`` of the final
            target potential ``ψ`` (extended to the target's points by its
            first-order Taylor expansion in each cell, as in the refinement)
            and its c-transform ``φ_i = min_j (|x_i − y_j|^p − ψ_j)``. Such a
            pair is dual feasible, so its value is at most W_p^p (the dual of
            Eq. 3) whenever each minimum is attained within the final support,
            which the truncation is built to keep. The cost may also lie
            below W_p^p, by as much as the target marginal's ``error`` allows;
            that side is not bounded.

    Returns
    -------
    TransportResult
        ``cost`` is ``Σ P_ij |x_i − y_j|^p`` of the returned plan, ``error`` the L1
        error of its target marginal, ``converged`` whether ``error ≤ tol``,
        ``iterations`` the total number of Sinkhorn updates over all levels,
        ``levels`` the number of grid levels (source, target) solved on, ``epsilon`` the final
        ε, ``state`` a :class:`MultiscaleState`, ``cost_error_bound`` the bound of
        ``error_bound`` (None unless asked for).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> x = rng.uniform(0, 64, (500, 2))
    >>> r = solve_multiscale(x, None, x + [3.0, 4.0], None)

    A translation by (3, 4) costs 25 px²; the blurred plan's cost is a little
    above, and most barycentric targets are the translated points:

    >>> bool(25.0 <= r.cost < 26.0)
    True
    >>> err = np.linalg.norm(r.barycenter - (x + [3.0, 4.0]), axis=1)
    >>> bool(np.median(err) < 0.5)
    True
    """
    opts = make_options(MultiscaleOptions, options, "multiscale")
    return solve_multiscale_with(
        x, a, y, b, p, opts, warm_start=warm_start, return_plan=return_plan
    )


def solve_multiscale_with(
    x, a, y, b, p: int, options: MultiscaleOptions, *, warm_start=None, return_plan: bool = True
) -> TransportResult:
    """:func:`solve_multiscale` with its options as a :class:`MultiscaleOptions`."""
    if isinstance(p, bool) or p not in (1, 2):
        raise ValueError(f"p must be 1 or 2, got {p}")
    x, a, y, b, p = check_problem(x, a, y, b, p)
    return solve_checked(x, a, y, b, p, options, warm_start=warm_start, return_plan=return_plan)


def solve_checked(
    x, a, y, b, p: int, options: MultiscaleOptions, *, warm_start=None, return_plan: bool = True
) -> TransportResult:
    """:func:`solve_multiscale_with` on a problem that :func:`otsil.ot.result.check_problem`
    has checked already (what :func:`otsil.transport` calls: the check copies and scans
    both clouds, a large target's pixels at every iteration of a loop)."""
    t0 = time.perf_counter()
    if warm_start is not None and not isinstance(warm_start, MultiscaleState):
        raise TypeError(
            f"warm_start must be a MultiscaleState (result.state), got {type(warm_start)}"
        )
    target, src, diameter = _pyramids(x, a, y, b, options, warm_start)
    pyr, truncate = (src, target.pyramid), options.truncation(p)
    top = len(target.sizes)
    xc, yc = src.levels[top].x, pyr[1].levels[top].x  # the coarsest level, solved densely
    st = _LevelState(top, top, _dense_support(xc, yc, p), np.zeros(len(xc)), np.zeros(len(yc)))
    g_levels: list = [None] * (top + 1)
    iters, solved, w_est = 0, set(), 0.0  # w_est: W_p of the latest plan, for relative_blur
    stages = _schedule(diameter, target.sizes, p, options)
    for k, stage in enumerate(stages):
        # 1. is this the final ε? the schedule's last, or fine enough relative to W_p
        final = stage.last or stage.sigma <= options.relative_blur * w_est
        if not (final or options.prepare_final) and _prepares_last(stage, stages[k + 1]):
            continue
        # 2. go down the pyramid to the levels this ε is solved on
        _descend(st, stage, final, pyr, p, truncate)
        # 3. Sinkhorn at this ε: coarse levels only prepare the next, to inner_tol
        rules = ScalingRules(
            tol=options.tol if final else options.inner_tol,
            sweeps=(options.max_iter if final else options.inner_iter) + 1,
            cap=(options.max_iter if final else options.inner_iter) + 1,
            omega=options.omega,
            stall=0.0 if final else options.inner_stall,
        )
        err, sweeps = _solve_level(st, pyr, stage.eps, rules)
        g_levels[st.t_level] = st.g
        iters += sweeps
        solved.add((st.s_level, st.t_level))
        if final:
            break
        # 4. the plan's W_p decides whether the next ε is the last (relative_blur)
        if options.relative_blur > 0:
            w_est = _dot(st.data, st.sup.cost) ** (1 / p)
    state = MultiscaleState(y=y, b=b, p=p, eps=stage.eps, target=target, g_levels=g_levels)
    out = _finish(st, src, target, (x, y, p), return_plan)
    bound = _cost_error_bound(st, src, target, p, out["cost"]) if options.error_bound else None
    return TransportResult(
        **out,
        p=p,
        solver="multiscale",
        converged=bool(err <= options.tol),
        error=err,
        iterations=int(iters),
        seconds=time.perf_counter() - t0,
        state=state,
        epsilon=stage.eps,
        levels=len(solved),
        cost_error_bound=bound,
    )


def _pyramids(x, a, y, b, opt: MultiscaleOptions, warm_start):
    """Both clouds' pyramids on a common origin: ``(target, source pyramid, diameter)``.

    The target's is reused from ``warm_start`` when it was built for this
    target and cell size; the grid sizes double from ``cell`` until the
    coarsest level has about ``dense_size`` cells.
    """
    (xlo, xhi), (ylo, yhi) = _bounds(x), _bounds(y)
    lo, hi = np.floor(np.minimum(xlo, ylo)), np.maximum(xhi, yhi)
    diameter = max(float(np.hypot(*(hi - lo))), opt.blur)
    target = _reusable_target(warm_start, y, b, opt.cell)
    if target is None:
        sizes = [opt.cell]
        while max(hi - lo) / sizes[-1] > np.sqrt(opt.dense_size) and 2 * sizes[-1] <= diameter:
            sizes.append(sizes[-1] * 2)
        target = _Target(_pyramid(y, b, sizes, np.floor(ylo)), sizes, opt.cell)
    return target, _pyramid(x, a, target.sizes, np.floor(xlo)), diameter


def _reusable_target(ws, y, b, cell) -> _Target | None:
    """The warm start's target pyramid, if it was built for this target and cell size."""
    if ws is None or ws.target.cell != cell or ws.y.shape != y.shape:
        return None
    if not (np.array_equal(ws.y, y) and np.array_equal(ws.b, b)):
        return None
    return ws.target


def _point_ranges(pyramid: _Pyramid, level: int) -> np.ndarray:
    """The points of each cell of ``level`` as a pointer: cell k holds ``[ptr[k], ptr[k+1])``."""
    ptr = np.arange(len(pyramid.levels[level].x) + 1)
    for lv in range(level, 0, -1):
        ptr = pyramid.levels[lv].child_ptr[ptr]
    return ptr


def _cost_error_bound(st: _LevelState, src: _Pyramid, target: _Target, p: int, cost: float):
    """``cost`` minus a dual lower bound on W_p^p (see ``error_bound`` of :func:`solve_multiscale`).

    The target potential on the points is the final level's, expanded to first
    order around each cell's centroid with the final plan's slope; its
    c-transform is taken over the target points of the cells paired with each
    source point's cell on the final support.
    """
    tgt = target.pyramid
    y = tgt.levels[0].x
    psi = st.g
    if st.t_level:
        ys = tgt.levels[st.t_level].x
        _, sy = _slopes(st.sup, st.sup.matrix(st.data), src.levels[st.s_level].x, ys, p)
        cell, _ = target.cells_of(st.t_level)
        psi = st.g[cell] + np.einsum("ij,ij->i", _rows(sy, cell), y - _rows(ys, cell))
    phi = _loops.support_c_transform(
        (st.sup.indptr, st.sup.indices),
        _point_ranges(src, st.s_level),
        _point_ranges(tgt, st.t_level),
        tuple(_columns(src.levels[0].x)),
        (*_columns(y), psi),
        p,
    )
    a = src.levels[0].a
    dual = _dot(a, np.where(a > 0, phi, 0.0)) + _dot(tgt.levels[0].a, psi)
    return max(cost - dual, 0.0)


def _cells(pyramid: _Pyramid, level: int):
    """Which cell of ``level`` each point is in, and each cell's ``Σ a_i |x_i − x_cell|²``."""
    ptr = _point_ranges(pyramid, level)
    cell = segment_ids(ptr)
    pts = pyramid.levels[0]
    dev = pts.x - _rows(pyramid.levels[level].x, cell)
    spread = np.bincount(
        cell, weights=pts.a * np.einsum("ij,ij->i", dev, dev), minlength=len(ptr) - 1
    )
    return cell, spread


def _finish(st: _LevelState, src: _Pyramid, target: _Target, problem, return_plan: bool) -> dict:
    """Cost, gradient, barycentres and plan in the caller's order (``problem = (x, y, p)``).

    ``st.s_level``, ``st.t_level`` are the source's and target's grid levels
    of the plan (0: the points). A binned side's plan is split within each
    cell in proportion to its points' masses: a coupling of the points with
    the same barycentres, whose cost is the binned plan's cost plus the
    cells' mass-weighted variance (p = 2).
    """
    x, y, p = problem
    tgt = target.pyramid
    xs, a_int = src.levels[0].x, src.levels[0].a
    ys = tgt.levels[st.t_level].x
    plan = st.sup.matrix(st.data)
    py = np.column_stack([plan @ col for col in _columns(ys)])
    mass = np.add.reduceat(st.data, st.sup.indptr[:-1])
    cost = _dot(st.data, st.sup.cost)
    if st.t_level:
        _, spread = target.cells_of(st.t_level)
        got = np.bincount(st.sup.indices, weights=st.data, minlength=len(ys))  # column sums
        cost += _dot(got * _inverse(tgt.levels[st.t_level].a), spread)
    if st.s_level:  # p = 2 (the schedule bins the source for p = 2 only)
        return _finish_binned(st, src, target, (py, mass, cost, len(y)), return_plan)
    if p == 2:
        grad = gradient_p2(xs, a_int, py)
    else:
        unit = st.sup.matrix(unit_weights(st.data, st.sup.cost))
        wy = np.column_stack([unit @ col for col in _columns(ys)])
        grad = gradient_p1(xs, unit @ np.ones(len(ys)), wy)
    bary = barycenter(xs, mass, py)
    inv = _inverse_permutation(src.perm)
    full = _full_plan(st, target, (inv, None, len(y))) if return_plan else None
    return dict(cost=cost, gradient=_rows(grad, inv), barycenter=_rows(bary, inv), plan=full)


def _inverse_permutation(perm: np.ndarray) -> np.ndarray:
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(inv))
    return inv


def _finish_binned(st: _LevelState, src: _Pyramid, target: _Target, moments, return_plan):
    """:func:`_finish` for a binned source (p = 2): each point moves with its cell.

    ``moments = (py, mass, cost, M)``: the cells' ``Σ_j P_cj y_j`` and plan masses, the
    binned plan's cost (target variance included) and the caller's target size. The
    point's share of its cell, its moments and the cells' variance term come from one
    compiled pass (:func:`otsil.ot._loops.unbin_moments`); the plan (on request) is split
    among each cell's points by :func:`_source_split`.
    """
    py, mass, cost, m = moments
    cells, pts = src.levels[st.s_level], src.levels[0]
    grad, bary, spread = _loops.unbin_moments(
        _point_ranges(src, st.s_level),
        (*_columns(pts.x), pts.a),
        (*_columns(cells.x), cells.a),
        (*_columns(py), mass),
        src.perm,
    )
    cost += _dot(mass * _inverse(cells.a), spread)
    full = None
    if return_plan:
        split = _source_split(st, src)
        full = _full_plan(st, target, (_inverse_permutation(src.perm), split, m))
    return dict(cost=cost, gradient=grad, barycenter=bary, plan=full)


def _source_split(st: _LevelState, src: _Pyramid):
    """Each point's cell of the binned source and its share of the cell's mass."""
    s_cell = segment_ids(_point_ranges(src, st.s_level))
    return s_cell, src.levels[0].a * _inverse(src.levels[st.s_level].a)[s_cell]


def _full_plan(st: _LevelState, target: _Target, order) -> sp.csr_matrix:
    """The sparse plan between the caller's points (``order = (inverse perm, (cell, share)
    of each source point or None, M)``),
    each binned cell's share split among its points in proportion to their masses."""
    inv, cells, m = order
    tgt = target.pyramid
    data, indptr, cols = st.data, st.sup.indptr, st.sup.indices
    if st.t_level:  # split each target cell's share among its points
        t_cell, _ = target.cells_of(st.t_level)
        n_cells = len(tgt.levels[st.t_level].x)
        t_ptr = np.concatenate([[0], np.cumsum(np.bincount(t_cell, minlength=n_cells))])
        lens = np.diff(t_ptr)[cols]
        indptr = np.concatenate([[0], np.cumsum(lens)])[indptr]
        cols_c, cols = cols, ragged_arange(t_ptr[cols], lens)
        data = np.repeat(data / tgt.levels[st.t_level].a[cols_c], lens) * tgt.levels[0].a[cols]
    full = sp.csr_matrix((data, tgt.perm[cols], indptr), shape=(st.sup.shape[0], m))
    if cells is not None:  # and each source cell's among its points
        s_cell, share = cells
        full = sp.diags(share) @ full[s_cell]
    return sp.csr_matrix(full[inv])
