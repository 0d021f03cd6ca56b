"""Fast optimal transport for large 2D problems: multiscale ε-scaling Sinkhorn.

The solver behind ``transport(solver="auto")``. Both clouds are binned on a
pyramid of nested square grids (cell sizes 2, 4, 8, … pixels, cells at their
mass centroids, masses summed); entropic OT (Eq. 5) is solved with ε-scaling
from the squared diameter down to ``blur**p``, on the coarsest grid while the
blur is large and on finer grids as it shrinks (one grid level per halving of
the blur, as in GeomLoss). The coarsest level is dense; every finer level
keeps only the children of the pairs the coarser plan kept, truncated to
plan weights within ``exp(−truncate)`` of their row's or column's largest (a
block-sparse kernel, GeomLoss-style), so the work at the finest level is
proportional to the number of points times a few dozen neighbours.
At the final ε the target may stay on a grid of cells no larger than twice
the blur (``target_cell``) while the source goes down to its points: the
cost to a binned target is the binned cost plus the cells' variance, so
nothing is lost but a little extra blur, and the finest, most expensive
level is avoided. Potentials are carried to a finer level by their first-order Taylor
expansion around the coarse cell (the slope is the coarse plan's gradient)
followed by one exact symmetric c-transform on the fine kernel.

All kernel products are scipy sparse matrix-vector products (single-threaded,
no BLAS) on the absorbed kernel ``exp((f_i + g_j − C_ij)/ε)``; building a
level's truncated kernel (candidate pairs, costs, c-transform sums, pruning)
runs in numba-compiled loops (:mod:`otsil._loops`, checked against the numpy
formulation in the tests). The target
scaling is over-relaxed (``omega``; measured: 710 → 463 updates over all
levels on a 100k × 200k problem), the source scaling is exact, so the plan's
source marginal is exact and its target marginal's L1 error, reported as
``error``, is what ``tol`` bounds. Scalings that leave [1e-50, 1e50] are
absorbed into the kernel, so small blurs (below a pixel on pixel grids) stay
finite; they converge slowly there and say so (``converged=False``).

Coarse levels only prepare the finer ones: they stop at ``inner_tol``, or
once their error stalls (``inner_stall``), leaving a smooth residual that the
next level removes faster than the coarse one would.

A warm start (the deformation loop solves a moved source against the same
target) reuses the target's pyramid and its cells' variances. Its potentials
are not reused: between
two loop iterations the potentials move by hundreds of ε at a 1 px blur
(sources move several pixels), so starting from them was measured to be no
better than the coarse-to-fine start, and at worst it underflows.

The cost is ``|x − y|^p``; the reported cost is the transport cost of the
returned plan, ``Σ P_ij |x_i − y_j|^p`` (W_p^p of that plan), which exceeds
the exact W_p^p by roughly ``ε`` per unit mass for p = 2 (entropic blur),
and the gradient is the plan-fixed gradient of it (see ``otsil.transport``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from otsil import _loops
from otsil.transport import TransportResult, check_distribution

__all__ = ["MultiscaleState", "solve_multiscale"]


@dataclass(frozen=True, eq=False)
class _Level:
    """One grid level of a cloud, cells ordered so each parent's children are contiguous."""

    x: np.ndarray  # (n, 2) mass centroids
    a: np.ndarray  # (n,) masses
    child_ptr: (
        np.ndarray | None
    )  # (n + 1,) children of cell k are [ptr[k], ptr[k+1]) one level finer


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


#: The coarse pairs of a fine point are kept within ``exp(−_MID_MARGIN · truncate)`` of its
#: best before they are expanded into their children (the children spread around them).
_MID_MARGIN = 2.0

#: Iterations over which :func:`_sinkhorn` measures a stall.
_STALL_WINDOW = 20


def _bin(x: np.ndarray, a: np.ndarray, h: float, origin: np.ndarray):
    """Bin points on a grid of cell ``h``; returns (centroids, masses, inverse)."""
    x0, x1 = np.ascontiguousarray(x[:, 0]), np.ascontiguousarray(x[:, 1])
    inv, m, sx, sy, cnt = _loops.grid_cells(x0, x1, a, float(h), *map(float, origin))
    if len(inv) == 0 and len(x):  # a sparse grid: number the occupied cells by sorting
        ij = np.maximum(np.floor((x - origin) / h).astype(np.int64), 0)
        _, inv = np.unique(ij[:, 1] * (int(ij[:, 0].max()) + 1) + ij[:, 0], return_inverse=True)
        n = int(inv.max()) + 1
        m = np.bincount(inv, weights=a, minlength=n)
        sx, sy = (np.bincount(inv, weights=a * xk, minlength=n) for xk in (x0, x1))
        cnt = np.bincount(inv, minlength=n)
    c = np.column_stack([sx, sy])
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(m[:, None] > 0, c / m[:, None], 0.0)
    # a cell of zero mass still needs a position: use the plain mean of its points
    zero = m <= 0
    if np.any(zero):
        mean = np.column_stack([np.bincount(inv, weights=xk, minlength=len(m)) for xk in (x0, x1)])
        c[zero] = mean[zero] / cnt[zero, None]
    return c, m, inv


def _pyramid(x: np.ndarray, a: np.ndarray, sizes: list[float], origin: np.ndarray) -> _Pyramid:
    """Nested grid levels (finest first), each sorted by parent so children are contiguous."""
    xs, ms, parents = [x], [a], []
    for h in sizes:
        c, m, inv = _bin(xs[-1], ms[-1], h, origin)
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
    on a C-ordered (N, 2) array reduces two values at a time and is ~10× slower)."""
    cols = (x[:, 0], x[:, 1])
    return np.array([c.min() for c in cols]), np.array([c.max() for c in cols])


def _rows(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``x[idx]`` for a 2-D ``x``: ``take`` along axis 0 is ~9× faster than fancy indexing
    of (N, 2) rows (measured on 270k rows)."""
    return np.take(x, idx, axis=0)


def _dot(u: np.ndarray, v: np.ndarray) -> float:
    """``u · v`` without BLAS: its threaded dot waits for a busy second core (measured on
    600k entries with the other core loaded: median 8 ms, against 0.4 ms here)."""
    return float(np.einsum("i,i->", u, v))


def _ragged_arange(starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + l)`` over the pairs ``(starts, lens)``."""
    offsets = np.cumsum(lens) - lens
    return np.arange(int(lens.sum()), dtype=np.int64) + np.repeat(starts - offsets, lens)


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


def _sinkhorn(
    sup: _Support, kern: np.ndarray, a, b, tol: float, max_iter: int, omega: float, stall=0.0
):
    """Scaling iterations on the absorbed kernel ``kern`` until the target marginal is within tol.

    With ``stall`` > 0 they also stop once the error has fallen by less than that
    fraction over the last ``_STALL_WINDOW`` iterations (a slow, smooth residual
    that the next, finer level removes faster).

    The target scaling is over-relaxed by ``omega`` (reset to 1 if the error
    grows), the source scaling is exact, so the plan's rows sum to ``a``.
    Scalings leaving [1e-50, 1e50] are absorbed into the kernel (stabilised
    Sinkhorn), so nothing overflows however far the potentials move.
    ``kern`` is overwritten (with the plan). Returns ``(Δf/ε, Δg/ε, plan data, error,
    iterations)``.
    """
    K = sp.csr_matrix((kern, sup.indices, sup.indptr), shape=sup.shape)
    Kt = K.T  # a CSC view sharing ``kern``: its mat-vec is as fast, no transpose copy
    lu = np.zeros(sup.shape[0])
    lv = np.zeros(sup.shape[1])
    u = _inverse(K @ b)
    v = np.ones(len(b))
    it, prev, errs = 0, np.inf, []
    while True:
        ktu = Kt @ (a * u)
        err = float(np.abs(b * v * ktu - b).sum())
        errs.append(err)
        if err <= tol or it >= max_iter:
            break
        if stall and it >= _STALL_WINDOW and err > (1 - stall) * errs[-1 - _STALL_WINDOW]:
            break
        if err > prev:
            omega = 1.0
        prev = err
        vn = np.divide(1.0, ktu, out=v.copy(), where=ktu > 0)
        if omega != 1.0:
            vn /= v
            np.clip(vn, 1e-100, 1e100, out=vn)
            vn **= omega
            vn *= v
        v = vn
        u = _inverse(K @ (b * v))
        it += 1
        if v.max() > 1e50 or v.min() < 1e-50 or u.max() > 1e50:
            kern *= u[sup.rows]
            kern *= v[sup.indices]
            lu += _log_safe(u)
            lv += np.log(v)
            v = np.ones(len(b))
            u = _inverse(K @ b)
    kern *= (a * u)[sup.rows]
    kern *= (b * v)[sup.indices]
    lu += _log_safe(u)
    lv += np.log(v)
    return lu, lv, kern, err, it


def _inverse(v: np.ndarray) -> np.ndarray:
    """1 / v, with 0 where v is 0 (an empty row or column)."""
    return np.divide(1.0, v, out=np.zeros_like(v), where=v > 0)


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


def _dense_support(x: np.ndarray, y: np.ndarray, p: int) -> _Support:
    n, m = len(x), len(y)
    rows = np.repeat(np.arange(n), m)
    cols = np.tile(np.arange(m), n)
    return _Support(np.arange(n + 1) * m, cols, rows, _cost(x, y, rows, cols, p), (n, m))


def _log_safe(v: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        out = np.log(v)
    out[~np.isfinite(out)] = 0.0  # empty or underflowed row: leave that potential unchanged
    return out


def _slopes(sup: _Support, plan: sp.csr_matrix, x, y, p: int):
    """Gradient per unit mass of each side's potential under ``plan`` (Taylor slopes).

    A row or column the plan leaves empty (a massless cell) gets slope 0.
    """
    pt = plan.T
    rs = plan @ np.ones(sup.shape[1])
    cs = pt @ np.ones(sup.shape[0])
    if p == 2:
        sx, sy = 2.0 * (x * rs[:, None] - plan @ y), 2.0 * (y * cs[:, None] - pt @ x)
    else:
        w = np.divide(plan.data, sup.cost, out=np.zeros_like(sup.cost), where=sup.cost > 0)
        unit = sp.csr_matrix((w, sup.indices, sup.indptr), shape=sup.shape)
        sx = x * (unit @ np.ones(sup.shape[1]))[:, None] - unit @ y
        sy = y * (unit.T @ np.ones(sup.shape[0]))[:, None] - unit.T @ x
    return _per_unit(sx, rs), _per_unit(sy, cs)


def _per_unit(v: np.ndarray, mass: np.ndarray) -> np.ndarray:
    return np.divide(v, mass[:, None], out=np.zeros_like(v), where=mass[:, None] > 0)


def _converged_coarse(sup, plan, f, g, src_c, tgt_c, p, eps_c, truncate):
    """The coarse level's support pruned under its converged plan, and the Taylor slopes.

    ``plan`` is the Sinkhorn plan's data on ``sup``, or None after a refinement
    (then the kernel of ``f``, ``g`` at ``eps_c`` scaled by the masses stands in).
    """
    if plan is None:
        plan = _weights(sup, f, g, eps_c, src_c.a, tgt_c.a)
    sup, plan = _prune(sup, plan, truncate)
    P = sp.csr_matrix((plan, sup.indices, sup.indptr), shape=sup.shape)
    return (sup, *_slopes(sup, P, src_c.x, tgt_c.x, p))


def _refine(sup, plan, f, g, src_c, tgt_c, src, tgt, p, eps_c, eps, truncate):
    """Carry the support and potentials one level down (coarse ``*_c`` to fine).

    Each fine source point is tried against its parent's coarse partners, pruned
    with a margin (the partners' children spread around them); the kept partners
    are expanded into their children, the fine potentials are the coarse ones'
    Taylor expansions followed by one exact symmetric c-transform, and the fine
    pairs are truncated (:func:`otsil._loops.refine_pairs`).
    """
    sup, sx, sy = _converged_coarse(sup, plan, f, g, src_c, tgt_c, p, eps_c, truncate)
    fbar = _taylor(f, sx, src_c, src)
    gbar = _taylor(g, sy, tgt_c, tgt)
    ptr, idx, rows, cost, rsum, csum = _loops.refine_pairs(
        sup.indptr,
        sup.indices,
        src_c.child_ptr,
        tgt_c.child_ptr,
        _sides(src),
        fbar,
        _sides(tgt_c),
        g,
        _sides(tgt),
        gbar,
        float(eps),
        p,
        np.exp(-_MID_MARGIN * truncate),
        np.exp(-truncate),
    )
    fine = _Support(ptr, idx, rows, cost, (len(fbar), len(gbar)))
    return fine, fbar - eps * _log_safe(rsum), gbar - eps * _log_safe(csum)


def _refine_source(sup, plan, f, g, src_c, tgt_c, src, p, eps_c, eps, truncate):
    """Carry the source side one level down, the target level staying as it is.

    Each fine source point takes its parent's partners (pruned to those within
    ``exp(−truncate)`` of its best, as the coarse plan kept them), its potential
    the parent's Taylor expansion followed by one exact c-transform.
    """
    sup, sx, _ = _converged_coarse(sup, plan, f, g, src_c, tgt_c, p, eps_c, truncate)
    # the children's partners lie within the parent's at the new ε, with a margin for their
    # offsets from the parent (a narrower set than the parent's own at eps_c)
    sup, _ = _prune(sup, _weights(sup, f, g, eps, src_c.a, tgt_c.a), _MID_MARGIN * truncate)
    fbar = _taylor(f, sx, src_c, src)
    ptr, idx, rows, cost, rsum = _loops.refine_source_pairs(
        sup.indptr,
        sup.indices,
        src_c.child_ptr,
        _sides(src),
        fbar,
        _sides(tgt_c),
        g,
        float(eps),
        p,
        np.exp(-_MID_MARGIN * truncate),
    )
    fine = _Support(ptr, idx, rows, cost, (len(fbar), sup.shape[1]))
    return fine, fbar - eps * _log_safe(rsum), g


def _taylor(f, slope, coarse: _Level, fine: _Level) -> np.ndarray:
    """First-order expansion of a coarse potential at each cell's children."""
    par = np.repeat(np.arange(len(coarse.x)), np.diff(coarse.child_ptr))
    return f[par] + np.einsum("ij,ij->i", _rows(slope, par), fine.x - _rows(coarse.x, par))


def _sides(level: _Level) -> tuple[np.ndarray, ...]:
    """A level as the compiled loops take it: x, y, masses, positive masses."""
    x = level.x
    return np.ascontiguousarray(x[:, 0]), np.ascontiguousarray(x[:, 1]), level.a, _positive(level.a)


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


def _schedule(diameter: float, blur: float, scaling: float, cell: float) -> list[float]:
    """Blur lengths: geometric from the diameter while grids are used, then ``blur``."""
    sig = [diameter]
    while sig[-1] * scaling > max(blur, cell):
        sig.append(sig[-1] * scaling)
    sig.append(blur)
    return sig


def solve_multiscale(
    x,
    a,
    y,
    b,
    p: int = 2,
    *,
    tol: float = 1e-2,
    blur: float = 1.0,
    scaling: float = 0.5,
    truncate: float | None = None,
    cell: float = 2.0,
    coarsening: float = 2.0,
    dense_size: int = 400,
    max_iter: int = 300,
    inner_tol: float = 3e-3,
    inner_iter: int = 300,
    inner_stall: float = 0.1,
    omega: float = 1.6,
    target_cell: float | None = None,
    relative_blur: float = 0.0,
    source_cell: float = 0.0,
    warm_start: MultiscaleState | None = None,
    return_plan: bool = True,
) -> TransportResult:
    """Entropic OT between large 2D clouds by multiscale ε-scaling Sinkhorn.

    Parameters
    ----------
    x, y : array_like, shape (N, 2), (M, 2)
        Source and target positions in pixel units.
    a, b : array_like or None
        Masses (uniform when None, rescaled to sum to one).
    p : {1, 2}
        Cost exponent of ``|x − y|^p``.
    tol : float
        Stop when the plan's target marginal is within ``tol`` in L1 (its source
        marginal is exact). Reported as ``error``.
    blur : float
        Final blur length σ in pixels; ε = σ**p in cost units (pixel² for
        p = 2, pixels for p = 1). The kernel is ``exp(−|x − y|^p / ε)``. Any
        positive value works (blurs below a pixel included); the cost tends to
        the exact W_p^p as σ → 0, at the price of more iterations.
    scaling : float
        Factor by which σ shrinks per ε-scaling step (GeomLoss' ``scaling``).
    truncate : float, optional
        Pairs whose plan weight is below ``exp(−truncate)`` times both their row's
        and their column's largest are dropped from the kernel. Default 5 for
        p = 2 (measured on ``bench_transport``: 20% faster than 6, cost and
        gradient as close to the reference), 6 for p = 1, whose exponential
        kernel needs the wider support to converge at sub-pixel blurs.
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
        A coarser level also stops once its error has fallen by less than this
        fraction over the last 20 iterations (0: never). Far from convergence
        (Armadillo's first velocity against Suzanne at 1024²) the coarse levels'
        error stalls near ``inner_tol`` and each level ran into ``inner_iter``;
        0.1 halved that solve (0.92 → 0.37 s, cost +0.19% against the finest
        reference, smoothed-gradient cosine 0.9999) and leaves problems that
        converge normally unchanged (measured on ``bench_transport``).
    omega : float
        Over-relaxation of the target scaling, in [1, 2) (1: plain Sinkhorn); it
        drops to 1 at a level as soon as the error grows.
    target_cell : float, optional
        At the final ε (p = 2) the target stays binned on its coarsest grid level
        with cells of at most this size in pixels, and only the source goes down
        to its points; default ``2·blur`` (so 2 px cells at the default 1 px
        blur; blurs of 0.5 px or less use the target's points). 0 never bins.
        The returned plan splits each cell's share among the cell's points in
        proportion to their masses: a coupling of the given points with the
        same barycentres and gradient, whose cost (reported, exact for that
        plan) is the binned cost plus the cells' variance, an upper bound that
        the binning raises by at most ``Σ_j b_j |y_j − ŷ_cell(j)|²`` (≤ h²/2).
        Measured on the benchmarks: about half the time, cost within 0.1% and
        smoothed-gradient cosine ≥ 0.9999 of the unbinned solve.
    relative_blur : float
        Stop the ε-scaling early, at the first blur ``σ ≤ relative_blur · W̃``
        where ``W̃`` is the W_p of the latest level's plan (0, the default:
        always go down to ``blur``). Mass that travels far needs no fine blur:
        the entropic bias of the cost relative to itself is about (σ/W)², so
        0.05 keeps it near 0.25% (measured +0.2% on shapes 85 px apart, where
        it halves the time), but each sample's barycentre is then blurred by
        σ, coarser than ``blur``. The ε used is reported as ``epsilon``. With
        a dense source, combine it with ``source_cell``: otherwise the source
        is refined to its points from a coarse level, which can cost more than
        the blur saves (pixels → pixels at 1024²: 0.55 s against 0.54 s, and
        0.17 s with ``source_cell=2``). The Vertices and Centroids strategies
        pass 0.05 with ``source_cell=2``.
    source_cell : float
        As ``target_cell`` for the source, default 0 (the source's points); at
        most the target's cell. For dense sources such as pixel sets. The
        reported cost and the plan are those of the split coupling (the binned
        cost plus the source cells' variance); the gradient and barycentres
        move each point with its cell, ``ŷ_i = x_i + (ŷ_cell − x_cell)``: the
        binned solve's map applied as a translation per cell, leaving out the
        variance term's gradient, which would pull a cell's points together
        (so they are not the gradient of the reported cost, nor the returned
        plan's barycentres).
    warm_start : MultiscaleState, optional
        ``result.state`` of a previous solve. When it was solved against the same
        target (positions and masses) with the same ``cell``, the target's pyramid
        is reused; otherwise it is ignored. The result equals the cold solve's.
    return_plan : bool
        Form the sparse plan (N, M) in the caller's point order. It holds about
        ``N · 20 (σ/h)²`` entries for a final blur σ on a target of pixel
        spacing h: 10⁷–10⁸ (gigabytes) for 3·10⁵ points at a few pixels' blur,
        most of the time of such a solve. Cost, gradient and barycentres do
        not need it: pass False for large problems.

    Returns
    -------
    TransportResult
        ``cost`` is ``Σ P_ij |x_i − y_j|^p`` of the returned plan, ``error`` the L1
        error of its target marginal, ``converged`` whether ``error ≤ tol``,
        ``iterations`` the total number of Sinkhorn updates over all levels,
        ``epsilon`` the final ε (``blur**p``), ``state`` a :class:`MultiscaleState`.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> x = rng.uniform(0, 64, (500, 2))
    >>> r = solve_multiscale(x, None, x + [3.0, 4.0], None)
    >>> bool(np.allclose(r.barycenter, x + [3.0, 4.0], atol=0.5))
    True
    """
    t0 = time.perf_counter()
    if p not in (1, 2):
        raise ValueError(f"p must be 1 or 2, got {p}")
    if truncate is None:
        truncate = 5.0 if p == 2 else 6.0
    for name, val in (("tol", tol), ("blur", blur), ("cell", cell), ("truncate", truncate)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive number, got {val!r}")
    if not 0 < scaling < 1:
        raise ValueError(f"scaling must be in (0, 1), got {scaling}")
    if not 1.0 <= omega < 2.0:
        raise ValueError(f"omega must be in [1, 2), got {omega}")
    if warm_start is not None and not isinstance(warm_start, MultiscaleState):
        raise TypeError(
            f"warm_start must be a MultiscaleState (result.state), got {type(warm_start)}"
        )
    x, a = check_distribution(x, a, "source")
    y, b = check_distribution(y, b, "target")
    (xlo, xhi), (ylo, yhi) = _bounds(x), _bounds(y)
    lo, hi = np.floor(np.minimum(xlo, ylo)), np.maximum(xhi, yhi)
    diameter = max(float(np.hypot(*(hi - lo))), blur)
    target = _reusable_target(warm_start, y, b, cell)
    if target is None:
        target = _build_target(y, b, cell, np.floor(ylo), lo, hi, diameter, dense_size)
    sizes, tgt = target.sizes, target.pyramid
    src = _pyramid(x, a, sizes, np.floor(xlo))
    top = len(sizes)
    level, iters, eps_prev = top, 0, None
    g_levels: list = [None] * (top + 1)
    sup = _dense_support(src.levels[top].x, tgt.levels[top].x, p)
    f = np.zeros(len(src.levels[top].x))
    g = np.zeros(len(tgt.levels[top].x))
    sigmas = _schedule(diameter, blur, scaling, cell / coarsening)
    w_est = 0.0  # W_p of the latest level's plan, for the relative_blur stopping rule
    data = None  # the latest plan's data on ``sup`` (None until the first solve)
    for k, sigma in enumerate(sigmas):
        eps = sigma**p
        last = k == len(sigmas) - 1 or sigma <= relative_blur * w_est
        # at the final ε the target stays on its coarsest grid with cells ≤ target_cell (p = 2
        # only: the cost to a binned target splits exactly into the binned cost and the cells'
        # variance) and only the source goes down to its points
        t_cell = 2.0 * sigma if target_cell is None else target_cell
        t_last = sum(1 for h in sizes if h <= t_cell) if p == 2 else 0
        s_last = min(sum(1 for h in sizes if h <= source_cell) if p == 2 else 0, t_last)
        want = min(t_last, level) if last else sum(1 for h in sizes if h <= coarsening * sigma)
        while level > want:
            sup, f, g = _refine(
                sup,
                data,
                f,
                g,
                src.levels[level],
                tgt.levels[level],
                src.levels[level - 1],
                tgt.levels[level - 1],
                p,
                eps_prev,
                eps,
                truncate,
            )
            level -= 1
            data = None  # no plan on the refined support until it is solved
            eps_prev = eps
        s_level = level
        while last and s_level > s_last:
            sup, f, g = _refine_source(
                sup,
                data,
                f,
                g,
                src.levels[s_level],
                tgt.levels[level],
                src.levels[s_level - 1],
                p,
                eps_prev,
                eps,
                truncate,
            )
            s_level -= 1
            data = None
            eps_prev = eps
        sa, sb = src.levels[s_level].a, tgt.levels[level].a
        lu, lv, data, err, it = _sinkhorn(
            sup,
            sup.kernel(f, g, eps),
            sa,
            sb,
            tol if last else inner_tol,
            max_iter if last else inner_iter,
            omega,
            0.0 if last else inner_stall,
        )
        f, g = f + eps * lu, g + eps * lv
        g_levels[level] = g
        iters += it + 1
        eps_prev = eps
        if last:
            break
        if relative_blur > 0:
            w_est = _dot(data, sup.cost) ** (1 / p)
    return _finish(
        sup,
        data,
        err,
        iters,
        src,
        target,
        (s_level, level),
        g_levels,
        x,
        y,
        b,
        p,
        tol,
        eps,
        return_plan,
        t0,
    )


def _reusable_target(ws, y, b, cell) -> _Target | None:
    """The warm start's target pyramid, if it was built for this target and cell size."""
    if ws is None or ws.target.cell != cell or ws.y.shape != y.shape:
        return None
    if not (np.array_equal(ws.y, y) and np.array_equal(ws.b, b)):
        return None
    return ws.target


def _build_target(y, b, cell, origin, lo, hi, diameter, dense_size) -> _Target:
    sizes = [cell]
    while max(hi - lo) / sizes[-1] > np.sqrt(dense_size) and 2 * sizes[-1] <= diameter:
        sizes.append(sizes[-1] * 2)
    return _Target(_pyramid(y, b, sizes, origin), sizes, cell)


def _cells(pyramid: _Pyramid, level: int):
    """Which cell of ``level`` each point is in, and each cell's ``Σ a_i |x_i − x_cell|²``."""
    ptr = np.arange(len(pyramid.levels[level].x) + 1)
    for lv in range(level, 0, -1):
        ptr = pyramid.levels[lv].child_ptr[ptr]
    cell = np.repeat(np.arange(len(ptr) - 1), np.diff(ptr))
    pts = pyramid.levels[0]
    dev = pts.x - _rows(pyramid.levels[level].x, cell)
    spread = np.bincount(
        cell, weights=pts.a * np.einsum("ij,ij->i", dev, dev), minlength=len(ptr) - 1
    )
    return cell, spread


def _finish(
    sup, data, err, iters, src, target, levels, g_levels, x, y, b, p, tol, eps, return_plan, t0
):
    """Cost, gradient, barycentres and plan in the caller's order.

    ``levels = (s, t)`` are the source's and target's grid levels of the plan
    (0: the points). A binned side's plan is split within each cell in
    proportion to its points' masses: a coupling of the points with the same
    barycentres, whose cost is the binned plan's cost plus the cells'
    mass-weighted variance (p = 2).
    """
    tgt = target.pyramid
    s_level, t_level = levels
    xs, a_int = src.levels[0].x, src.levels[0].a
    ys = tgt.levels[t_level].x
    plan = sp.csr_matrix((data, sup.indices, sup.indptr), shape=sup.shape)
    py = np.column_stack([plan @ np.ascontiguousarray(ys[:, k]) for k in range(2)])
    mass = np.add.reduceat(data, sup.indptr[:-1])
    cost = _dot(data, sup.cost)
    if t_level:
        t_cell, spread = target.cells_of(t_level)
        got = np.bincount(sup.indices, weights=data, minlength=len(ys))  # the plan's column sums
        cost += _dot(got * _inverse(tgt.levels[t_level].a), spread)
    s_cell = None
    if s_level:
        s_cell, spread = _cells(src, s_level)
        share = a_int * _inverse(src.levels[s_level].a)[s_cell]  # each point's share of its cell
        cost += _dot(mass * _inverse(src.levels[s_level].a), spread)
        # each point moves with its cell: the cell's barycentre offset from the cell's centroid
        offset = xs - _rows(src.levels[s_level].x, s_cell)
        py, mass = _rows(py, s_cell) * share[:, None], mass[s_cell] * share
        py += mass[:, None] * offset
    if p == 2:
        grad = 2.0 * (a_int[:, None] * xs - py)
    else:
        w = np.divide(data, sup.cost, out=np.zeros_like(data), where=sup.cost > 0)
        wm = sp.csr_matrix((w, sup.indices, sup.indptr), shape=sup.shape)
        grad = xs * (wm @ np.ones(len(ys)))[:, None] - np.column_stack(
            [wm @ np.ascontiguousarray(ys[:, k]) for k in range(2)]
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        bary = np.where(mass[:, None] > 0, py / mass[:, None], xs)
    inv = np.empty_like(src.perm)
    inv[src.perm] = np.arange(len(inv))
    out_grad, out_bary = _rows(grad, inv), _rows(bary, inv)
    full = None
    if return_plan:
        indptr, cols = sup.indptr, sup.indices
        if t_level:  # split each target cell's share among its points
            t_ptr = np.concatenate([[0], np.cumsum(np.bincount(t_cell, minlength=len(ys)))])
            lens = np.diff(t_ptr)[cols]
            indptr = np.concatenate([[0], np.cumsum(lens)])[indptr]
            cols_c = cols
            cols = _ragged_arange(t_ptr[cols_c], lens)
            data = np.repeat(data / tgt.levels[t_level].a[cols_c], lens) * tgt.levels[0].a[cols]
        full = sp.csr_matrix((data, tgt.perm[cols], indptr), shape=(sup.shape[0], len(y)))
        if s_level:  # and each source cell's among its points
            full = sp.diags(share) @ full[s_cell]
        full = sp.csr_matrix(full[inv])
    state = MultiscaleState(y=y, b=b, p=p, eps=eps, target=target, g_levels=g_levels)
    return TransportResult(
        cost=cost,
        gradient=out_grad,
        barycenter=out_bary,
        plan=full,
        p=p,
        solver="multiscale",
        converged=bool(err <= tol),
        error=err,
        iterations=int(iters),
        seconds=time.perf_counter() - t0,
        state=state,
        epsilon=eps,
    )
