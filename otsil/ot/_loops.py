"""Compiled loops of the multiscale solver (see :mod:`otsil.ot.multiscale`).

Most are the refinement's; :func:`inverse`, :func:`column_error` and
:func:`relaxed_columns` are the vector operations of a sparse Sinkhorn sweep
(:class:`otsil.ot.sinkhorn.SparseKernel`), one pass each instead of several
numpy temporaries, which weigh on a sweep when the kernel has few pairs per
column (timings in ``benchmarks/RESULTS.md``).

Carrying a truncated kernel one grid level down touches every candidate pair
a few times: its cost, its kernel value, its row and column sums and maxima,
and whether it survives truncation. Written as numpy passes that is about
25 pattern-sized temporaries per level; here it is three compiled passes and
one vectorised ``exp`` (numpy's, faster than a scalar ``exp`` in a loop;
timings in ``benchmarks/RESULTS.md``). The results are those of the numpy
formulation kept in ``tests/multiscale_reference.py`` (the tests compare the
two) up to rounding.

Conventions: a pattern is CSR (``ptr``, ``cols``), the cost of a pair is
``|x_i − y_j|^p``, the log-kernel ``(f_i + g_j − C_ij)/ε`` is clipped at 300
before ``exp`` (a guard: well-scaled potentials keep it ≲ 10), and a pair is
*kept* when its weight ``a_i K_ij b_j`` is at least ``cut`` times its row's or
its column's largest, with strictly positive masses ``a``, ``b`` (see
``otsil.ot.multiscale._positive``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from otsil.ot._numba_cache import announce_compile, ensure_cache_dir

ensure_cache_dir(Path(__file__).parent)  # before numba reads its configuration

try:
    from numba import njit
except ImportError as e:  # a hard dependency: say what to install, never fall back silently
    raise ImportError(
        "otsil's multiscale transport solver needs numba, which is not installed: "
        "pip install 'numba>=0.60'"
    ) from e

__all__ = [
    "grid_cells",
    "group_by",
    "prune",
    "refine_pairs",
    "refine_source_pairs",
    "column_error",
    "inverse",
    "relaxed_columns",
    "support_c_transform",
    "unbin_moments",
]


@njit(cache=True, nogil=True)
def _row_counts(ptr, s_ptr):
    """CSR pointer of the pattern in which each child row (``s_ptr``) copies its parent's."""
    n = s_ptr[-1]
    out = np.empty(n + 1, dtype=np.int64)
    out[0] = 0
    for big in range(len(s_ptr) - 1):
        span = ptr[big + 1] - ptr[big]
        for i in range(s_ptr[big], s_ptr[big + 1]):
            out[i + 1] = out[i] + span
    return out


@njit(cache=True, nogil=True, inline="always")
def _pair(xi, yj, scale):
    """Cost and clipped log-kernel of one pair: ``xi = (x0, x1, f_i)``, ``yj = (y0, y1, g_j)``,
    ``scale = (1/ε, p)``."""
    x0, x1, f = xi
    y0, y1, g = yj
    inv_eps, p = scale
    d0 = x0 - y0
    d1 = x1 - y1
    c = d0 * d0 + d1 * d1
    if p != 2:
        c = np.sqrt(c)
    return c, min((f + g - c) * inv_eps, 300.0)


@njit(cache=True, nogil=True)
def _inherit(ptr, cols, s_ptr, src, tgt, scale):
    """Each child row takes its parent's columns: (pointer, columns, costs, log-kernel).

    ``src = (x0, x1, f)`` and ``tgt = (y0, y1, g)`` are arrays, ``scale = (1/ε, p)``."""
    x0, x1, f = src
    y0, y1, g = tgt
    out_ptr = _row_counts(ptr, s_ptr)
    total = out_ptr[-1]
    out_cols = np.empty(total, dtype=np.int64)
    cost = np.empty(total)
    s = np.empty(total)
    for big in range(len(s_ptr) - 1):
        for i in range(s_ptr[big], s_ptr[big + 1]):
            t = out_ptr[i]
            for k in range(ptr[big], ptr[big + 1]):
                j = cols[k]
                out_cols[t] = j
                cost[t], s[t] = _pair((x0[i], x1[i], f[i]), (y0[j], y1[j], g[j]), scale)
                t += 1
    return out_ptr, out_cols, cost, s


@njit(cache=True, nogil=True)
def _mid_log_weights(ptr, cols, s_ptr, src, tgt, scale):
    """Each child row against its parent's columns: the pairs' log-weights
    ``log aw_i + s_ij + log bw_j`` (``s`` the clipped log-kernel of :func:`_pair`), and
    their row and column maxima; ``src = (x0, x1, f, log aw)``, ``tgt = (y0, y1, g, log bw)``,
    the pairs laid out as :func:`_inherit` lays them out (pointer returned)."""
    x0, x1, f, la = src
    y0, y1, g, lb = tgt
    out_ptr = _row_counts(ptr, s_ptr)
    lw = np.empty(out_ptr[-1])
    rmax = np.full(s_ptr[-1], -np.inf)
    cmax = np.full(len(g), -np.inf)
    for big in range(len(s_ptr) - 1):
        for i in range(s_ptr[big], s_ptr[big + 1]):
            t = out_ptr[i]
            m = -np.inf
            for k in range(ptr[big], ptr[big + 1]):
                j = cols[k]
                _, s = _pair((x0[i], x1[i], f[i]), (y0[j], y1[j], g[j]), scale)
                w = la[i] + s + lb[j]
                lw[t] = w
                m = max(m, w)
                if w > cmax[j]:
                    cmax[j] = w
                t += 1
            rmax[i] = m
    return out_ptr, lw, rmax, cmax


@njit(cache=True, nogil=True)
def _expand_kept(mid, s_ptr, t_ptr, sides, scale, log_cut):
    """The kept pairs of :func:`_mid_log_weights` (log-weight within ``log_cut`` of their
    row's or column's largest) replaced by the children of their columns (``t_ptr``):
    ``(ptr, cols, cost, log-kernel)`` of the fine pairs, as :func:`_inherit` returns them.

    ``mid = (ptr, cols, mptr, lw, rmax, cmax)``, ``sides = ((x0, x1, f), (y0, y1, g))``.
    The kernel's exponential is left to numpy (a vectorised pass, much faster than a
    scalar call per pair here).
    """
    ptr, cols, mptr, lw, lrmax, lcmax = mid
    (x0, x1, f), (y0, y1, g) = sides
    n = len(mptr) - 1
    out_ptr = np.empty(n + 1, dtype=np.int64)
    out_ptr[0] = 0
    for big in range(len(s_ptr) - 1):  # count the children of the kept pairs
        for i in range(s_ptr[big], s_ptr[big + 1]):
            cnt = 0
            t = mptr[i]
            for k in range(ptr[big], ptr[big + 1]):
                if lw[t] >= log_cut + lrmax[i] or lw[t] >= log_cut + lcmax[cols[k]]:
                    cnt += t_ptr[cols[k] + 1] - t_ptr[cols[k]]
                t += 1
            out_ptr[i + 1] = out_ptr[i] + cnt
    total = out_ptr[n]
    out_cols = np.empty(total, dtype=np.int64)
    cost = np.empty(total)
    s = np.empty(total)
    for big in range(len(s_ptr) - 1):
        for i in range(s_ptr[big], s_ptr[big + 1]):
            o = out_ptr[i]
            t = mptr[i]
            for k in range(ptr[big], ptr[big + 1]):
                jc = cols[k]
                if lw[t] >= log_cut + lrmax[i] or lw[t] >= log_cut + lcmax[jc]:
                    for j in range(t_ptr[jc], t_ptr[jc + 1]):
                        out_cols[o] = j
                        cost[o], s[o] = _pair((x0[i], x1[i], f[i]), (y0[j], y1[j], g[j]), scale)
                        o += 1
                t += 1
    return out_ptr, out_cols, cost, s


@njit(cache=True, nogil=True)
def _sums_and_weights(pattern, kern, masses, weights, ncols):
    """Row sums ``Σ_j K_ij b_j``, column sums ``Σ_i K_ij a_i``; ``kern`` becomes the weights
    ``bw_j K_ij aw_i``, and their row and column maxima are returned too
    (``pattern = (ptr, cols)``, ``masses = (a, b)``, ``weights = (aw, bw)``)."""
    ptr, cols = pattern
    a, b = masses
    aw, bw = weights
    n = len(ptr) - 1
    rsum = np.zeros(n)
    csum = np.zeros(ncols)
    rmax = np.zeros(n)
    cmax = np.zeros(ncols)
    for i in range(n):
        r = 0.0
        m = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            j = cols[k]
            kv = kern[k]
            r += kv * b[j]
            csum[j] += kv * a[i]
            w = bw[j] * kv * aw[i]
            kern[k] = w
            m = max(m, w)
            if w > cmax[j]:
                cmax[j] = w
        rsum[i] = r
        rmax[i] = m
    return rsum, csum, rmax, cmax


@njit(cache=True, nogil=True)
def _maxima(ptr, cols, w, ncols):
    n = len(ptr) - 1
    rmax = np.zeros(n)
    cmax = np.zeros(ncols)
    for i in range(n):
        m = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            v = w[k]
            m = max(m, v)
            if v > cmax[cols[k]]:
                cmax[cols[k]] = v
        rmax[i] = m
    return rmax, cmax


@njit(cache=True, nogil=True)
def _compact(pattern, cost, w, maxima, cut):
    """The kept pairs: ``(ptr, cols, rows, cost, w)`` (views of arrays sized for all pairs:
    one pass, no count first); ``pattern = (ptr, cols)``, ``maxima = (rmax, cmax)``."""
    ptr, cols = pattern
    rmax, cmax = maxima
    n = len(ptr) - 1
    size = len(w)
    out_ptr = np.empty(n + 1, dtype=np.int64)
    out_cols = np.empty(size, dtype=np.int64)
    out_rows = np.empty(size, dtype=np.int64)
    out_cost = np.empty(size)
    out_w = np.empty(size)
    t = 0
    out_ptr[0] = 0
    for i in range(n):
        r = cut * rmax[i]
        for k in range(ptr[i], ptr[i + 1]):
            if w[k] >= r or w[k] >= cut * cmax[cols[k]]:
                out_cols[t] = cols[k]
                out_rows[t] = i
                out_cost[t] = cost[k]
                out_w[t] = w[k]
                t += 1
        out_ptr[i + 1] = t
    return out_ptr, out_cols[:t], out_rows[:t], out_cost[:t], out_w[:t]


def prune(ptr, cols, cost, w, ncols: int, cut: float):
    """The pairs whose weight ``w`` is at least ``cut`` times their row's or column's
    largest: ``(ptr, cols, rows, cost, w)`` of the kept ones."""
    return _compact((ptr, cols), cost, w, _maxima(ptr, cols, w, ncols), cut)


def refine_pairs(ptr, cols, s_ptr, t_ptr, src, tgt, *, f, coarse, gc, g, eps, p, cut_mid, cut):
    """Both sides one level down: the fine pattern, its costs, and the c-transform sums.

    Each fine source point ``i`` (a child of coarse source ``I``: ``s_ptr``)
    is tried against ``I``'s coarse partners ``J`` (``ptr``, ``cols``) with its
    Taylor potential ``f_i``; the partners within ``cut_mid`` of its or their
    best are expanded into their children ``j`` (``t_ptr``), whose kernel at
    ``f_i + g_j`` gives the row sums ``Σ_j K_ij b_j`` and the column sums
    ``Σ_i K_ij a_i`` (one symmetric c-transform) and is truncated at ``cut``.

    ``src``, ``coarse`` and ``tgt`` are ``(x0, x1, masses, positive masses)`` of
    the fine source, the coarse target and the fine target.
    Returns ``(ptr, cols, rows, cost, row_sums, col_sums)``.
    """
    x0, x1, a, aw = src
    yc0, yc1, _, bcw = coarse
    y0, y1, b, bw = tgt
    scale = (1.0 / eps, p)
    # the partners' selection compares log-weights: no kernel value is formed for them
    lsrc, ltgt = (x0, x1, f, np.log(aw)), (yc0, yc1, gc, np.log(bcw))
    mptr, lw, lrmax, lcmax = _mid_log_weights(ptr, cols, s_ptr, lsrc, ltgt, scale)
    mid = (ptr, cols, mptr, lw, lrmax, lcmax)
    fine = _expand_kept(mid, s_ptr, t_ptr, ((x0, x1, f), (y0, y1, g)), scale, np.log(cut_mid))
    fptr, fcols, cost, kern = fine
    del mid, lw
    np.exp(kern, out=kern)
    rsum, csum, rmax, cmax = _sums_and_weights((fptr, fcols), kern, (a, b), (aw, bw), len(g))
    out_ptr, out_cols, out_rows, out_cost, _ = _compact(
        (fptr, fcols), cost, kern, (rmax, cmax), cut
    )
    return out_ptr, out_cols, out_rows, out_cost, rsum, csum


def refine_source_pairs(ptr, cols, s_ptr, src, coarse, *, f, gc, eps, p, cut):
    """The source side one level down against the same target cells.

    Each fine source point takes its parent's partners; returns the pattern
    truncated at ``cut`` (weights at the Taylor potential ``f``) with its
    costs, and the row sums ``Σ_j K_ij bc_j`` of the c-transform:
    ``(ptr, cols, rows, cost, row_sums)``. ``src`` and ``coarse`` are as in
    :func:`refine_pairs`.
    """
    x0, x1, a, aw = src
    yc0, yc1, bc, bcw = coarse
    scale = (1.0 / eps, p)
    fptr, fcols, cost, kern = _inherit(ptr, cols, s_ptr, (x0, x1, f), (yc0, yc1, gc), scale)
    np.exp(kern, out=kern)
    rsum, _, rmax, cmax = _sums_and_weights((fptr, fcols), kern, (a, bc), (aw, bcw), len(gc))
    kept = _compact((fptr, fcols), cost, kern, (rmax, cmax), cut)
    out_ptr, out_cols, out_rows, out_cost, _ = kept
    return out_ptr, out_cols, out_rows, out_cost, rsum


@njit(cache=True, nogil=True)
def grid_cells(x0, x1, a, h, o0, o1):
    """Cells of a grid of size ``h`` at origin ``(o0, o1)`` holding the points, numbered in
    row-major order of the occupied ones: ``(inverse, masses, Σ a·x, Σ a·y, counts)``, or
    an empty inverse when the grid's bounding box exceeds ``8 n + 1024`` cells."""
    n = len(x0)
    ix = np.empty(n, dtype=np.int64)
    iy = np.empty(n, dtype=np.int64)
    w = 0
    for k in range(n):
        # a coarse centroid of points stacked on the origin can round one ulp below it
        ix[k] = max(np.int64(np.floor((x0[k] - o0) / h)), 0)
        iy[k] = max(np.int64(np.floor((x1[k] - o1) / h)), 0)
        w = max(w, ix[k] + 1)
    span = 0
    for k in range(n):
        ix[k] += iy[k] * w
        span = max(span, ix[k] + 1)
    empty = np.empty(0, dtype=np.int64)
    if span > 8 * n + 1024:
        return empty, np.empty(0), np.empty(0), np.empty(0), empty
    lookup = np.zeros(span, dtype=np.int64)
    for k in range(n):
        lookup[ix[k]] = 1
    cells = 0
    for s in range(span):
        if lookup[s]:
            lookup[s] = cells
            cells += 1
    inv = np.empty(n, dtype=np.int64)
    m = np.zeros(cells)
    sx = np.zeros(cells)
    sy = np.zeros(cells)
    cnt = np.zeros(cells, dtype=np.int64)
    for k in range(n):
        c = lookup[ix[k]]
        inv[k] = c
        m[c] += a[k]
        sx[c] += a[k] * x0[k]
        sy[c] += a[k] * x1[k]
        cnt[c] += 1
    return inv, m, sx, sy, cnt


@njit(cache=True, nogil=True)
def group_by(par, n_groups):
    """Stable order of ``par`` by value (a counting sort) and the groups' CSR pointer."""
    ptr = np.zeros(n_groups + 1, dtype=np.int64)
    for k in range(len(par)):
        ptr[par[k] + 1] += 1
    for g in range(n_groups):
        ptr[g + 1] += ptr[g]
    pos = ptr[:-1].copy()
    order = np.empty(len(par), dtype=np.int64)
    for k in range(len(par)):
        order[pos[par[k]]] = k
        pos[par[k]] += 1
    return order, ptr


@njit(cache=True, nogil=True)
def inverse(r, a, ar):
    """``1 / r`` in place, 0 where ``r`` is 0 (an empty row), and ``a r`` into ``ar`` (the
    next mat-vec's input); returns the maximum of ``r`` (taken in a second loop, which
    keeps the first one free of reductions). Arrays go out through the arguments: a
    returned array is boxed by a call back into Python, where a signal handler may raise."""
    for i in range(len(r)):
        r[i] = 1.0 / r[i] if r[i] > 0 else 0.0
        ar[i] = a[i] * r[i]
    hi = 0.0
    for i in range(len(r)):
        hi = max(hi, r[i])
    return hi


@njit(cache=True, nogil=True)
def column_error(b, v, c):
    """L1 error ``Σ_j |b_j v_j c_j − b_j|`` of a plan's column marginal (``c``: column sums
    of the row-scaled kernel, so the plan's column sums are ``b v c``)."""
    err = 0.0
    for j in range(len(b)):
        err += abs(b[j] * v[j] * c[j] - b[j])
    return err


@njit(cache=True, nogil=True)
def relaxed_columns(v, c, w, b, out, bout):
    """The column scaling over-relaxed from ``v``: ``v r^w`` with ``r = (1/c) / v`` clipped
    to [1e-100, 1e100] (``r = 1`` for an empty column, ``c = 0``), ``r^1.5`` as
    ``r √r``, into ``out``, and its product with ``b`` into ``bout`` (the next mat-vec's
    input); returns its minimum and maximum (arrays go out through the arguments, as
    for :func:`inverse`).

    ``r`` is formed as ``1 / (c v)``, one division instead of two (the division's
    throughput bounds this loop); a product ``c v`` that underflows is a ratio above
    the clip. The extremes are taken in a second loop, which keeps the first one
    free of reductions.
    """
    for j in range(len(v)):
        if w == 1.0:  # plain: the exact scaling
            out[j] = 1.0 / c[j] if c[j] > 0 else v[j]
            bout[j] = b[j] * out[j]
            continue
        if c[j] > 0:
            cv = c[j] * v[j]
            r = 1.0 / cv if cv > 0 else 1e100
        else:
            r = 1.0
        r = min(max(r, 1e-100), 1e100)
        r = r * np.sqrt(r) if w == 1.5 else r**w
        out[j] = r * v[j]
        bout[j] = b[j] * out[j]
    lo, hi = np.inf, 0.0
    for j in range(len(v)):
        lo = min(lo, out[j])
        hi = max(hi, out[j])
    return lo, hi


@njit(cache=True, nogil=True)
def unbin_moments(s_ptr, pts, cells, moments, perm):
    """A binned source's plan moments per point, in the caller's order (p = 2).

    Cell ``c`` holds the points ``s_ptr[c]:s_ptr[c + 1]`` (``pts = (x0, x1, a)``, internal
    order); ``cells = (cx0, cx1, ca)`` are the cells' centroids and masses, ``moments =
    (py0, py1, mass)`` their ``Σ_j P_cj y_j`` and plan mass. Each point takes its share
    ``a_i / ca_c`` of its cell's moments, moved with its offset ``x_i − x_c`` from the
    cell's centroid (``mass_i (x_i − x_c)`` added to ``py``). Returns the gradient
    ``2 (a_i x_i − py_i)``, the barycentre ``py_i / mass_i`` (``x_i`` for an empty row),
    both written at ``perm[i]``, and each cell's ``Σ a_i |x_i − x_c|²``.
    """
    x0, x1, a = pts
    cx0, cx1, ca = cells
    py0, py1, cm = moments
    grad = np.empty((len(a), 2))
    bary = np.empty((len(a), 2))
    spread = np.zeros(len(ca))
    for c in range(len(ca)):
        inv_a = 1.0 / ca[c] if ca[c] > 0 else 0.0
        for i in range(s_ptr[c], s_ptr[c + 1]):
            share = a[i] * inv_a
            o0 = x0[i] - cx0[c]
            o1 = x1[i] - cx1[c]
            spread[c] += a[i] * (o0 * o0 + o1 * o1)
            m = cm[c] * share
            p0 = py0[c] * share + m * o0
            p1 = py1[c] * share + m * o1
            q = perm[i]
            grad[q, 0] = 2.0 * (a[i] * x0[i] - p0)
            grad[q, 1] = 2.0 * (a[i] * x1[i] - p1)
            if m > 0:
                bary[q, 0], bary[q, 1] = p0 / m, p1 / m
            else:
                bary[q, 0], bary[q, 1] = x0[i], x1[i]
    return grad, bary, spread


@njit(cache=True, nogil=True)
def support_c_transform(pattern, s_range, t_range, src, tgt, p):
    """``φ_i = min_j |x_i − y_j|^p − ψ_j`` over the points ``j`` of the cells paired with
    point ``i``'s cell.

    ``pattern = (ptr, cols)`` pairs source cells with target cells (CSR);
    the points of source cell ``I`` are ``s_range[I]:s_range[I + 1]`` (and
    likewise ``t_range`` for target cells): the pyramids keep each cell's
    points contiguous. ``src = (x0, x1)``, ``tgt = (y0, y1, ψ)``. A point
    whose cell has no pair gets ``+inf``.
    """
    ptr, cols = pattern
    x0, x1 = src
    y0, y1, psi = tgt
    phi = np.empty(s_range[-1])
    for big in range(len(ptr) - 1):
        for i in range(s_range[big], s_range[big + 1]):
            best = np.inf
            for k in range(ptr[big], ptr[big + 1]):
                jc = cols[k]
                for j in range(t_range[jc], t_range[jc + 1]):
                    d0 = x0[i] - y0[j]
                    d1 = x1[i] - y1[j]
                    c = d0 * d0 + d1 * d1
                    if p != 2:
                        c = np.sqrt(c)
                    best = min(best, c - psi[j])
            phi[i] = best
    return phi


#: The compiled kernels a default transport calls, and about how long compiling them all
#: takes (CPU seconds, more on a loaded machine). The first-use notice looks at these only:
#: a kernel that only an option calls (:data:`OPTIONAL_KERNELS`) would otherwise never be
#: cached by a default run and announce a compile at every start.
KERNELS = (
    _row_counts,
    _inherit,
    _mid_log_weights,
    _expand_kept,
    _sums_and_weights,
    _maxima,
    _compact,
    grid_cells,
    group_by,
    inverse,
    column_error,
    relaxed_columns,
)
#: Kernels of options that are off by default (``error_bound=True``; ``source_cell > 0``,
#: which the deformation loop's point strategies pass, and :func:`otsil.ot.warm_up` loads).
OPTIONAL_KERNELS = (support_c_transform, unbin_moments)
COMPILE_SECONDS = 10.0

announce_compile(KERNELS, COMPILE_SECONDS, sys.stderr)
