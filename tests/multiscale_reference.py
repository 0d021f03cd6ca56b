"""The multiscale solver's refinement written as numpy passes: the reference
that ``otsil.ot._loops``'s compiled loops are tested against.

Each ``*_args`` function has the signature and meaning of its namesake in
``otsil.multiscale`` at the commit that introduced the compiled loops;
``_converged_coarse``, ``_refine`` and ``_refine_source`` adapt them to the
signatures of :mod:`otsil.ot.multiscale` (a ``_Refinement`` step).
``_kernel_of`` and ``_select`` stand in for two methods of its ``_Support``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from otsil.ot.grid import ragged_arange as _ragged_arange
from otsil.ot.multiscale import _MID_MARGIN, _cost, _slopes, _Support
from otsil.ot.sinkhorn import _log_safe


def _kernel_of(sup, f, g, eps):
    s = f[sup.rows] + g[sup.indices] - sup.cost
    s *= 1.0 / eps
    np.minimum(s, 300.0, out=s)
    np.exp(s, out=s)
    return sp.csr_matrix((s, sup.indices, sup.indptr), shape=sup.shape)


def _select(sup, keep):
    idx = np.flatnonzero(keep)
    return _Support(
        np.searchsorted(idx, sup.indptr),
        sup.indices.take(idx),
        sup.rows.take(idx),
        sup.cost.take(idx),
        sup.shape,
    )


def _converged_coarse_args(sup, plan, f, g, src_c, tgt_c, p, eps_c, truncate):
    """The coarse level's support pruned under its converged plan, and the Taylor slopes.

    ``plan`` is the Sinkhorn plan's data on ``sup``, or None after a refinement
    (then the kernel of ``f``, ``g`` at ``eps_c`` scaled by the masses stands in).
    """
    if plan is None:
        plan = _weighted(sup, _kernel_of(sup, f, g, eps_c).data, src_c.a, tgt_c.a)
    keep = _keep(sup, plan, truncate)
    if not keep.all():
        sup = _select(sup, keep)
        plan = plan[keep]
    P = sp.csr_matrix((plan, sup.indices, sup.indptr), shape=sup.shape)
    return (sup, *_slopes(sup, P, src_c.x, tgt_c.x, p))


def _refine_args(sup, plan, f, g, src_c, tgt_c, src, tgt, p, eps_c, eps, truncate):
    """Carry the support and potentials one level down (coarse ``*_c`` to fine)."""
    sup, sx, sy = _converged_coarse_args(sup, plan, f, g, src_c, tgt_c, p, eps_c, truncate)
    sptr, tptr = src_c.child_ptr, tgt_c.child_ptr
    scnt, tcnt = np.diff(sptr), np.diff(tptr)
    spar = np.repeat(np.arange(len(scnt)), scnt)
    tpar = np.repeat(np.arange(len(tcnt)), tcnt)
    fbar = f[spar] + np.einsum("ij,ij->i", sx[spar], src.x - src_c.x[spar])
    gbar = g[tpar] + np.einsum("ij,ij->i", sy[tpar], tgt.x - tgt_c.x[tpar])
    # step 1: each fine source point against its parent's coarse partners, pruned with a
    # margin (the partners' children spread around them); each coarse target keeps its best
    n, m = len(spar), len(tpar)
    rlen = np.diff(sup.indptr)[spar]
    mid = _Support(
        np.concatenate([[0], np.cumsum(rlen)]),
        sup.indices[_ragged_arange(sup.indptr[spar], rlen)],
        np.repeat(np.arange(n), rlen),
        None,
        (n, len(tcnt)),
    )
    mid.cost = _cost(src.x, tgt_c.x, mid.rows, mid.indices, p)
    kmid = _kernel_of(mid, fbar, g, eps)
    mid = _select(
        mid, _keep(mid, _weighted(mid, kmid.data, src.a, tgt_c.a), _MID_MARGIN * truncate)
    )
    # step 2: expand the kept coarse targets into their children
    lens = tcnt[mid.indices]
    cl = np.concatenate([[0], np.cumsum(lens)])
    indptr = cl[mid.indptr]
    cols = _ragged_arange(tptr[mid.indices], lens)
    rows = np.repeat(mid.rows, lens)
    fine = _Support(indptr, cols, rows, _cost(src.x, tgt.x, rows, cols, p), (n, m))
    del mid, kmid, cols, rows
    kern = _kernel_of(fine, fbar, gbar, eps)
    df = -eps * _log_safe(kern @ tgt.a)
    dg = -eps * _log_safe(kern.T @ src.a)
    # keep a pair if its plan weight is within exp(−truncate) of its row's or its column's
    # largest (the potential updates are per-row/per-column constants, so K decides)
    keep = _keep(fine, _weighted(fine, kern.data, src.a, tgt.a), truncate)
    del kern
    return _select(fine, keep), fbar + df, gbar + dg


def _refine_source_args(sup, plan, f, g, src_c, tgt_c, src, p, eps_c, eps, truncate):
    """Carry the source side one level down, the target level staying as it is.

    Each fine source point takes its parent's partners (pruned to those within
    ``exp(−truncate)`` of its best, as the coarse plan kept them), its potential
    the parent's Taylor expansion followed by one exact c-transform.
    """
    sup, sx, _ = _converged_coarse_args(sup, plan, f, g, src_c, tgt_c, p, eps_c, truncate)
    # the children's partners lie within the parent's at the new ε, with a margin for their
    # offsets from the parent (a narrower set than the parent's own at eps_c)
    near = _weighted(sup, _kernel_of(sup, f, g, eps).data, src_c.a, tgt_c.a)
    near = _keep(sup, near, _MID_MARGIN * truncate)
    if not near.all():
        sup = _select(sup, near)
    scnt = np.diff(src_c.child_ptr)
    spar = np.repeat(np.arange(len(scnt)), scnt)
    fbar = f[spar] + np.einsum("ij,ij->i", sx[spar], src.x - src_c.x[spar])
    n = len(spar)
    rlen = np.diff(sup.indptr)[spar]
    rows = np.repeat(np.arange(n), rlen)
    cols = sup.indices[_ragged_arange(sup.indptr[spar], rlen)]
    fine = _Support(np.concatenate([[0], np.cumsum(rlen)]), cols, rows, None, (n, sup.shape[1]))
    fine.cost = _cost(src.x, tgt_c.x, rows, cols, p)
    kern = _kernel_of(fine, fbar, g, eps)
    fbar -= eps * _log_safe(kern @ tgt_c.a)
    keep = _keep(fine, _weighted(fine, kern.data, src.a, tgt_c.a), _MID_MARGIN * truncate)
    return _select(fine, keep), fbar, g


def _keep(sup: _Support, w: np.ndarray, truncate: float) -> np.ndarray:
    """Pairs whose plan weight ``w`` is within exp(−truncate) of their row's or column's largest.

    Potential updates are per-row or per-column constants, so a kernel scaled by
    the masses (``a_i K_ij b_j``) decides as well as the plan. Written to hold few
    pattern-sized temporaries at once (memory peak).
    """
    cut = np.exp(-truncate)
    rmax = np.maximum.reduceat(w, sup.indptr[:-1])
    keep = w >= np.repeat(cut * rmax, np.diff(sup.indptr))
    cmax = np.zeros(sup.shape[1])
    np.maximum.at(cmax, sup.indices, w)
    keep |= w >= (cut * cmax)[sup.indices]
    return keep


def _weighted(sup: _Support, kdata: np.ndarray, a, b) -> np.ndarray:
    """``a_i K_ij b_j`` on the pattern (the plan of the kernel's scalings, for :func:`_keep`).

    Zero masses count as tiny positive ones, so that a massless row or column is
    still pruned by its own kernel rather than kept whole.
    """
    a, b = (np.where(m > 0, m, 1e-12 * m.max()) if m.min() <= 0 else m for m in (a, b))
    w = b[sup.indices]
    w *= kdata
    w *= a[sup.rows]
    return w


def _converged_coarse(step, p, truncate):
    s = step
    return _converged_coarse_args(s.sup, s.plan, s.f, s.g, s.src_c, s.tgt_c, p, s.eps_c, truncate)


def _refine(step, p, eps, truncate):
    s = step
    return _refine_args(
        s.sup, s.plan, s.f, s.g, s.src_c, s.tgt_c, s.src, s.tgt, p, s.eps_c, eps, truncate
    )


def _refine_source(step, p, eps, truncate):
    s = step
    return _refine_source_args(
        s.sup, s.plan, s.f, s.g, s.src_c, s.tgt_c, s.src, p, s.eps_c, eps, truncate
    )
