"""W1 transport (cost |x − y|, p = 1) for the pixel strategy (paper Eq. 9–10).

Two facts make large W1 problems between pixel sets tractable:

1. **Common-mass reduction (exact).** For a metric cost, the shared mass
   ``min(a_i, b_j)`` at coincident points ``x_i = y_j`` can stay in place in some
   optimal plan: W1(μ, ν) = W1((μ − ν)₊, (ν − μ)₊). *Proof:* W1 depends only on
   μ − ν (Kantorovich–Rubinstein duality, W1 = sup over 1-Lipschitz φ of ∫φ d(μ − ν)),
   and μ − ν = (μ − ν)₊ − (ν − μ)₊; an optimal plan of the remainder plus the kept
   diagonal is a plan of (μ, ν) with the same cost. The kept diagonal costs zero
   and, by the convention ``(x_i − y_j)/|x_i − y_j| := 0`` at ``x_i = y_j``, adds
   zero gradient. Near convergence only the symmetric difference of the two
   silhouettes (plus, when the per-pixel masses differ, a uniform excess on
   their intersection) is left to transport.
2. **Adaptive multiscale exact solves.** The remainder is binned on nested
   square grids (cells of 2^k pixels at their mass centroids). The coarsest
   level is solved exactly (``ot.emd``); each finer level halves the cell size and
   splits only the cells of that size whose mass travels less than ``kappa`` cell
   sizes (far transport is already
   accurate at the coarse level: binning errors are second order in
   cell/distance there), and is solved exactly by POT's sparse network simplex
   restricted to the children of the coarser plan's support, with column
   generation: the solve's dual potentials price neighbouring pairs and pairs
   with negative reduced cost are added (all pairs are priced on small levels,
   which are then exact). A level that is refined further gets ``level_rounds``
   such rounds, the finest ``max_rounds`` (a budget: the plan stays feasible).
   The finest nodes' plan is spread over their pixels proportionally to mass.

The returned plan (when formed) is feasible, with exact marginals, so its
cost is an upper bound on W1; the reported cost equals it up to the
second-order error of evaluating node pairs kept coarse against the target
node's centroid. Speed and accuracy against a certified exact reference are
in ``benchmarks/RESULTS.md`` (``benchmarks/bench_w1.py``).

The reported cost is Σ P_ij |x_i − y_j| (W1 itself; for p = 1, W_p^p = W_p).
Gradients are the plan-fixed ones of :mod:`otsil.ot.gradient`,
``Σ_j P_ij (x_i − y_j)/|x_i − y_j|``; W1 plans are massively non-unique where
shapes overlap, so compare gradients after a 1.5 px smoothing, or compare costs.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from otsil.errors import SolverError
from otsil.ot.gradient import barycenter, gradient_p1, unit_weights
from otsil.ot.grid import cell_index, pack_keys, ragged_arange
from otsil.ot.options import make_options
from otsil.ot.result import TransportResult, check_distribution, marginal_error_of_sums

__all__ = [
    "MassReduction",
    "W1Options",
    "W1_EXACT_MAX_ENTRIES",
    "common_mass_reduction",
    "solve_w1",
    "transport_w1",
]

#: Remainders with n·m at most this are solved by dense ``ot.emd`` (exact): where
#: it costs about as much as the multiscale path (timings in ``benchmarks/RESULTS.md``).
W1_EXACT_MAX_ENTRIES = 300_000

#: Bits of each coordinate of a cell in a packed key, and of a node's level.
_CELL_BITS, _LEVEL_BITS = 25, 13


@dataclass(frozen=True)
class W1Options:
    """Options of the W1 solver (see :func:`transport_w1` for each one)."""

    atol: float = 1e-6
    exact_max_entries: int = W1_EXACT_MAX_ENTRIES
    coarse_max_entries: int = 200_000
    kappa: float = 4.0
    plan_max_entries: int = 1_000_000
    full_pricing_entries: int = 200_000
    neighbours: int = 4
    dilate: int = 0
    level_rounds: int = 2
    max_rounds: int = 3
    max_nodes: int = 40_000

    def __post_init__(self):
        if not (np.isfinite(self.atol) and self.atol > 0):
            raise ValueError(f"atol must be a positive number of pixels, got {self.atol!r}")
        if self.kappa <= 0:
            raise ValueError(f"kappa must be positive, got {self.kappa!r}")
        for name in ("level_rounds", "max_rounds", "max_nodes"):
            if not (isinstance(getattr(self, name), int | np.integer) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")


@dataclass(frozen=True, eq=False)
class MassReduction:
    """Split of a W1 problem into mass kept in place and a remainder (see module docstring).

    Attributes
    ----------
    kept_source, kept_target : ndarray of int
        Sample indices of the kept (diagonal) plan entries.
    kept_mass : ndarray
        Mass kept in place by each entry.
    source, target : ndarray of int
        Indices of the samples with remaining mass.
    source_mass, target_mass : ndarray
        Their remaining masses (both sum to the same total, ``remainder``).
    remainder : float
        Mass left to transport, ``½‖μ − ν‖₁`` (in units of the normalised masses).
    """

    kept_source: np.ndarray
    kept_target: np.ndarray
    kept_mass: np.ndarray
    source: np.ndarray
    target: np.ndarray
    source_mass: np.ndarray
    target_mass: np.ndarray
    remainder: float


def common_mass_reduction(x, a, y, b, atol: float = 1e-6) -> MassReduction:
    """Keep ``min(a_i, b_j)`` in place at coincident points; the rest is the W1 remainder.

    Parameters
    ----------
    x, y : ndarray, shape (N, 2), (M, 2)
        Positions in pixels.
    a, b : ndarray
        Masses with equal totals.
    atol : float
        Points are coincident when they fall in the same ``atol``-sized bin
        (``round(x / atol)`` equal), so positions computed by different float
        paths still match; each matched pair changes the cost by at most
        ``atol`` × its kept mass. Several samples at one position are merged
        (their masses add up) and the kept mass is shared proportionally.

    Returns
    -------
    MassReduction

    Examples
    --------
    >>> import numpy as np
    >>> r = common_mass_reduction(np.array([[0.5, 0.5], [1.5, 0.5]]), np.array([0.5, 0.5]),
    ...                           np.array([[0.5, 0.5], [9.5, 0.5]]), np.array([0.5, 0.5]))
    >>> r.source.tolist(), r.target.tolist(), r.remainder
    ([1], [1], 0.5)
    """
    n = len(x)
    loc = _locations(np.concatenate([x, y]), atol)
    nloc = int(loc.max()) + 1
    ls, lt = loc[:n], loc[n:]
    A = np.bincount(ls, weights=a, minlength=nloc)
    B = np.bincount(lt, weights=b, minlength=nloc)
    kept = np.minimum(A, B)
    fa = np.divide(kept, A, out=np.zeros(nloc), where=A > 0)  # kept fraction per location
    fb = np.divide(kept, B, out=np.zeros(nloc), where=B > 0)
    ra = a * (1.0 - fa[ls])
    rb = b * (1.0 - fb[lt])
    # float round-off leaves ~1e-17 crumbs where the masses agree: drop them
    thr = 1e-12 * max(float(a.max()), float(b.max()))
    ra[ra <= thr] = 0.0
    rb[rb <= thr] = 0.0
    # kept entries: all (source, target) sample pairs sharing a location
    both = np.flatnonzero(kept > 0)
    si = np.flatnonzero(np.isin(ls, both))
    tj = np.flatnonzero(np.isin(lt, both))
    tj = tj[np.argsort(lt[tj], kind="stable")]
    ptr = np.searchsorted(lt[tj], np.arange(nloc + 1))
    cnt = ptr[ls[si] + 1] - ptr[ls[si]]
    ks = np.repeat(si, cnt)
    kt = tj[ragged_arange(ptr[ls[si]], cnt)]
    l_k = ls[ks]
    km = kept[l_k] * (a[ks] / A[l_k]) * (b[kt] / B[lt[kt]])
    src, tgt = np.flatnonzero(ra > 0), np.flatnonzero(rb > 0)
    ma, mb = ra[src], rb[tgt]
    total = float(ma.sum())
    if len(tgt) and mb.sum() > 0:
        mb = mb * (total / mb.sum())  # the two totals agree to round-off; make them equal
    return MassReduction(ks, kt, km, src, tgt, ma, mb, total)


def _locations(p: np.ndarray, atol: float) -> np.ndarray:
    """A location number per point: equal for points in the same ``atol``-sized bin."""
    q = np.round(p / atol)
    q -= q.min(axis=0)
    span = q.max(axis=0) + 1
    if span[0] * span[1] < 2.0**62:  # one int64 key per point: a fast 1D unique
        key = q[:, 0].astype(np.int64) * int(span[1]) + q[:, 1].astype(np.int64)
        _, loc = np.unique(key, return_inverse=True)
    else:
        _, loc = np.unique(q.astype(np.int64), axis=0, return_inverse=True)
    return loc.ravel()


def _cell_key(cell: np.ndarray) -> np.ndarray:
    return pack_keys([cell[:, 0], cell[:, 1]], [_CELL_BITS, _CELL_BITS])


def _dist(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean distances of (K, 2) arrays (hypot: no (K, 2) temporaries squared)."""
    return np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1])


def _occupied(cell: np.ndarray) -> np.ndarray:
    """The distinct rows of integer cells (K, 2)."""
    key = np.unique(_cell_key(cell))
    return np.column_stack([key >> _CELL_BITS, key & ((1 << _CELL_BITS) - 1)])


@dataclass(frozen=True, eq=False)
class _Nodes:
    """One side's grid nodes: node of each point, node masses, centroids, cell sizes."""

    of_point: np.ndarray
    mass: np.ndarray
    centroid: np.ndarray
    size: np.ndarray


def _nodes(p, w, size_of_point, cell_of_point) -> _Nodes:
    """Group points by (size, cell) into nodes."""
    level = np.log2(size_of_point).astype(np.int64)
    key = pack_keys([level, _cell_key(cell_of_point)], [_LEVEL_BITS, 2 * _CELL_BITS])
    _, node = np.unique(key, return_inverse=True)
    node = node.ravel()
    k = int(node.max()) + 1
    mass = np.bincount(node, weights=w, minlength=k)
    cen = np.column_stack([np.bincount(node, weights=w * p[:, d], minlength=k) for d in range(2)])
    size = np.zeros(k, dtype=np.int64)
    size[node] = size_of_point
    return _Nodes(node, mass, cen / mass[:, None], size)


def _children(old_node, new_node, n_old):
    """CSR lists of the new nodes inside each old node."""
    pairs = np.unique(old_node * (int(new_node.max()) + 1) + new_node)
    par, ch = pairs // (int(new_node.max()) + 1), pairs % (int(new_node.max()) + 1)
    ptr = np.searchsorted(par, np.arange(n_old + 1))
    return ptr, ch


def _pairs_of_children(ei, ej, s_children, t_children):
    """All (child of ei) × (child of ej) pairs for each edge (ei, ej); children as CSR."""
    (ps, cs), (pt, ct) = s_children, t_children
    ns, nt = ps[ei + 1] - ps[ei], pt[ej + 1] - pt[ej]
    cnt = ns * nt
    e = np.repeat(np.arange(len(ei)), cnt)
    off = ragged_arange(np.zeros_like(cnt), cnt)
    return cs[ps[ei][e] + off // nt[e]], ct[pt[ej][e] + off % nt[e]]


def _emd(ma, mb, C, duals=False):
    import ot  # POT (not this sub-package), on first use: slow to load, multiscale needs none

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="numItermax reached", category=UserWarning)
        G, log = ot.emd(ma, mb, C, numItermax=10**9, log=True)
    if log["result_code"] != 1:
        raise SolverError(f"W1 network simplex failed: {log['warning']}")
    return (G, np.asarray(log["u"]), np.asarray(log["v"])) if duals else G


@dataclass(frozen=True, eq=False)
class _Pricing:
    """How a sparse level prices pairs: all of them (``full``), or the support dilated by
    each node's ``nb_s``/``nb_t`` nearest same-side nodes; ``thr`` the violation threshold."""

    full: bool
    nb_s: np.ndarray | None
    nb_t: np.ndarray | None
    thr: float


def _pricing(S: _Nodes, T: _Nodes, opt: W1Options) -> _Pricing:
    from scipy.spatial import cKDTree

    n, m = len(S.mass), len(T.mass)
    sc, tc = S.centroid, T.centroid
    full = n * m <= opt.full_pricing_entries
    nb_s = nb_t = None
    if not full:
        kk = min(opt.neighbours, n), min(opt.neighbours, m)
        nb_s = cKDTree(sc).query(sc, k=kk[0])[1].reshape(n, -1)
        nb_t = cKDTree(tc).query(tc, k=kk[1])[1].reshape(m, -1)
    scale = float(np.linalg.norm(sc.max(0) - sc.min(0)) + np.linalg.norm(tc.max(0) - tc.min(0)))
    return _Pricing(full, nb_s, nb_t, -1e-9 * max(scale, 1.0))


def _sparse_level(S: _Nodes, T: _Nodes, r, c, opt: W1Options, max_rounds: int):
    """Exact OT between nodes by sparse network simplex, with column generation.

    Starts from the candidate edges (r, c); after each solve the dual potentials
    (u, v) price the pairs in a pricing set and edges with negative reduced cost
    ``|X_i − Y_j| − u_i − v_j`` are added, until none is left or after
    ``max_rounds`` solves. The pricing set is all pairs when
    ``n·m ≤ full_pricing_entries`` (then the level is solved exactly), else the
    support dilated by each node's ``neighbours`` nearest same-side nodes (local
    optimality only). Returns the edges ``(ei, ej, w)``, the candidate edges
    ``(r, c)`` (including the violators of the last solve, so a later call resumes
    the generation) and whether no violator was left.
    """
    n, m = len(S.mass), len(T.mass)
    sc, tc = S.centroid, T.centroid
    pr = _pricing(S, T, opt)
    if not pr.full and opt.dilate > 0:  # start from dilated candidates: fewer pricing rounds
        d0, d1 = min(opt.dilate, pr.nb_s.shape[1]), min(opt.dilate, pr.nb_t.shape[1])
        r, c = (
            np.concatenate([r, np.repeat(r, d1), pr.nb_s[r, :d0].ravel()]),
            np.concatenate([c, pr.nb_t[c, :d1].ravel(), np.repeat(c, d0)]),
        )
    key = np.unique(r * m + c)
    r, c = key // m, key % m
    for _ in range(max_rounds):
        cost = _dist(sc[r], tc[c])
        M = sp.coo_matrix((cost + 1e-300, (r, c)), shape=(n, m))
        G, u, v = _emd(S.mass, T.mass, M, duals=True)
        G = sp.coo_matrix(G)
        keep = G.data > 0
        ei, ej, w = G.row[keep], G.col[keep], G.data[keep]
        nr, nc = (_violators_all if pr.full else _violators_near)(S, T, (ei, ej), (u, v), pr)
        # an edge already offered has reduced cost >= 0 at the optimum (dual
        # feasibility), so violators are new edges
        new = np.unique(nr * m + nc)
        if len(new) == 0:
            return ei, ej, w, (r, c), True
        r, c = np.concatenate([r, new // m]), np.concatenate([c, new % m])
    return ei, ej, w, (r, c), False


def _violators_all(S: _Nodes, T: _Nodes, edges, duals, pr: _Pricing):
    """The most violated pair of every row and of every column (all pairs priced)."""
    from scipy.spatial.distance import cdist

    sc, tc = S.centroid, T.centroid
    u, v = duals
    n, m = len(sc), len(tc)
    row_j = np.empty(n, np.int64)
    row_v = np.empty(n)
    col_i = np.zeros(m, np.int64)
    col_v = np.full(m, np.inf)
    step = max(1, 2**20 // m)
    for s0 in range(0, n, step):
        D = cdist(sc[s0 : s0 + step], tc)
        D -= u[s0 : s0 + step, None]
        D -= v[None, :]
        jj = D.argmin(axis=1)
        row_j[s0 : s0 + step] = jj
        row_v[s0 : s0 + step] = D[np.arange(len(jj)), jj]
        ii = D.argmin(axis=0)
        dv = D[ii, np.arange(m)]
        better = dv < col_v
        col_i[better], col_v[better] = ii[better] + s0, dv[better]
    rows, cols = np.flatnonzero(row_v < pr.thr), np.flatnonzero(col_v < pr.thr)
    return np.concatenate([rows, col_i[cols]]), np.concatenate([row_j[rows], cols])


def _violators_near(S: _Nodes, T: _Nodes, edges, duals, pr: _Pricing):
    """Violated pairs among the support's edges dilated by nearest same-side nodes."""
    (ei, ej), (u, v) = edges, duals
    nr = np.concatenate([np.repeat(ei, pr.nb_t.shape[1]), pr.nb_s[ei].ravel()])
    nc = np.concatenate([pr.nb_t[ej].ravel(), np.repeat(ej, pr.nb_s.shape[1])])
    rc = _dist(S.centroid[nr], T.centroid[nc]) - u[nr] - v[nc]
    return nr[rc < pr.thr], nc[rc < pr.thr]


@dataclass(frozen=True, eq=False)
class _NodePlan:
    """The remainder's plan between nodes: edges ``(ei, ej, w)`` and the two sides' nodes."""

    S: _Nodes
    T: _Nodes
    ei: np.ndarray
    ej: np.ndarray
    w: np.ndarray
    levels: int
    exact: bool


def _solve_remainder(xs, A, ys, B, opt: W1Options) -> _NodePlan:
    """Plan of the remainder between nodes: one exact solve when small, else coarse to fine.

    The coarsest grid small enough for a dense exact solve is solved first;
    then, one cell size at a time, every node of that size whose mass travels
    less than ``kappa`` cell sizes is split (a node holding a single point has
    nothing to split) and the level is solved again, restricted to the
    children of the coarser plan's edges, until no node splits or the next
    level would exceed ``max_nodes``.
    """
    from scipy.spatial.distance import cdist

    n, m = len(xs), len(ys)
    if n * m <= opt.exact_max_entries:
        G = _emd(A, B, cdist(xs, ys))
        i, j = np.nonzero(G)
        S = _Nodes(np.arange(n), A, xs, np.ones(n, np.int64))
        T = _Nodes(np.arange(m), B, ys, np.ones(m, np.int64))
        return _NodePlan(S, T, i, j, G[i, j], 1, True)
    origin = np.minimum(xs.min(axis=0), ys.min(axis=0))
    size = 1
    # coarsest level small enough for a dense exact solve: each side's occupied cells
    # at twice the size are its cells at this size halved (floor(floor(q) / 2) =
    # floor(q / 2), and division by a power of two is exact), so only the first
    # size reads every point
    cells = [_occupied(cell_index(p, origin, size)) for p in (xs, ys)]
    while len(cells[0]) * len(cells[1]) > opt.coarse_max_entries:
        cells = [_occupied(c // 2) for c in cells]
        size *= 2
    s_size, t_size = np.full(n, size, np.int64), np.full(m, size, np.int64)
    S = _nodes(xs, A, s_size, cell_index(xs, origin, size))
    T = _nodes(ys, B, t_size, cell_index(ys, origin, size))
    G = _emd(S.mass, T.mass, cdist(S.centroid, T.centroid))
    ei, ej = np.nonzero(G)
    w, levels, settled = G[ei, ej], 1, True
    while size > 1:
        # one pass per cell size: only the nodes of the current size may split,
        # a node kept coarse stays so (a cascade of re-splits after each re-solve
        # cost many levels that each split a handful of nodes)
        split_s, split_t = _to_split(S, T, (ei, ej), opt.kappa, size)
        if not (split_s.any() or split_t.any()):
            break
        s_new = np.where(split_s[S.of_point], s_size // 2, s_size)
        t_new = np.where(split_t[T.of_point], t_size // 2, t_size)
        S2 = _nodes(xs, A, s_new, cell_index(xs, origin, s_new[:, None]))
        T2 = _nodes(ys, B, t_new, cell_index(ys, origin, t_new[:, None]))
        if len(S2.mass) + len(T2.mass) > opt.max_nodes:
            break  # the finer level would be too large: keep this one (see max_nodes)
        s_ch = _children(S.of_point, S2.of_point, int(S.of_point.max()) + 1)
        t_ch = _children(T.of_point, T2.of_point, int(T.of_point.max()) + 1)
        r, c = _pairs_of_children(ei, ej, s_ch, t_ch)
        S, T, size, s_size, t_size = S2, T2, size // 2, s_new, t_new
        # a level that will be refined only guides the next one's candidates: a
        # few pricing rounds do (its children are priced again there)
        ei, ej, w, cand, settled = _sparse_level(S, T, r, c, opt, opt.level_rounds)
        levels += 1
    if not settled:  # the last level is the answer: finish its column generation
        ei, ej, w, _, _ = _sparse_level(S, T, *cand, opt, opt.max_rounds)
    return _NodePlan(S, T, ei, ej, w, levels, False)


def _to_split(S: _Nodes, T: _Nodes, edges, kappa: float, size: int):
    """Nodes of cell ``size`` whose mass travels less than ``kappa`` cell sizes and hold
    several points."""
    ei, ej = edges
    d = _dist(S.centroid[ei], T.centroid[ej])
    ds = np.full(len(S.mass), np.inf)
    np.minimum.at(ds, ei, d)
    dt = np.full(len(T.mass), np.inf)
    np.minimum.at(dt, ej, d)
    count_s = np.bincount(S.of_point, minlength=len(S.mass))
    count_t = np.bincount(T.of_point, minlength=len(T.mass))
    split_s = (S.size == size) & (ds < kappa * size) & (count_s > 1)
    split_t = (T.size == size) & (dt < kappa * size) & (count_t > 1)
    return split_s, split_t


class _Moments:
    """Per-sample sums of a plan given edge by edge: ``Σ_j P_ij y_j``, ``Σ_j W_ij`` and
    ``Σ_j W_ij y_j`` with ``W = P / |x − y|`` (:mod:`otsil.ot.gradient`), and its cost."""

    def __init__(self, x: np.ndarray):
        self.x = x
        self.py, self.wsum, self.wy = np.zeros_like(x), np.zeros(len(x)), np.zeros_like(x)
        self.cost = 0.0

    def add(self, i: np.ndarray, yj: np.ndarray, w: np.ndarray) -> None:
        """Edges from samples ``i`` to positions ``yj`` with masses ``w``."""
        d = self.x[i] - yj
        dist = np.hypot(d[:, 0], d[:, 1])
        self.cost += float(w @ dist)
        unit = unit_weights(w, dist)
        self.wsum += np.bincount(i, weights=unit, minlength=len(self.x))
        _scatter(self.wy, i, unit[:, None] * yj)
        _scatter(self.py, i, w[:, None] * yj)


def _scatter(out: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """``out[index] += values`` with repeated indices (bincount: much faster than add.at)."""
    for k in range(out.shape[1]):
        out[:, k] += np.bincount(index, weights=values[:, k], minlength=len(out))


def _members(node, k):
    order = np.argsort(node, kind="stable")
    return np.searchsorted(node[order], np.arange(k + 1)), order


def _radius(p, mass, node, cen):
    """Mass-weighted mean distance of each node's points to its centroid."""
    d = _dist(p, cen[node])
    k = len(cen)
    tot = np.bincount(node, weights=mass, minlength=k)
    return np.bincount(node, weights=mass * d, minlength=k) / tot


def transport_w1(x, a, y, b, *, warm_start=None, **options) -> TransportResult:
    """W1 optimal transport (cost |x − y|) by common-mass reduction and multiscale exact solves.

    Parameters
    ----------
    x, a, y, b
        Source and target positions (pixels) and masses (None = uniform; masses are
        normalised as in :func:`otsil.ot.check_distribution`).
    warm_start : object
        Accepted for interface compatibility with :func:`otsil.ot.transport`
        and ignored: every solve is cold (the reduction already makes near-converged
        problems small).
    **options
        :class:`W1Options`:

        atol : float
            Coincidence tolerance of :func:`common_mass_reduction` in pixels.
        exact_max_entries : int
            Remainders with n·m at most this are solved exactly by dense ``ot.emd``
            (``solver="w1-exact"``).
        coarse_max_entries : int
            Size of the coarsest dense level of the multiscale path (``"w1-multiscale"``).
        kappa : float
            A cell is split while the mass it sends or receives travels less than
            ``kappa`` cell sizes; larger is more accurate and slower.
        plan_max_entries : int
            The multiscale path returns its pixel-level plan (sparse) when it has at
            most this many entries, else ``plan=None``; gradients never need it.
        full_pricing_entries : int
            Levels with (source nodes)·(target nodes) at most this are priced on all
            pairs, so they are solved exactly; larger levels are priced on the
            support dilated by ``neighbours`` nearest nodes (local optimality).
        neighbours : int
            Size of that dilation (nearest same-side nodes of each support edge's ends).
        dilate : int
            Nearest neighbours added to the candidate edges before the first solve
            of a level (0: pricing adds what is missing).
        level_rounds : int
            Pricing rounds (sparse solves) of a level that is refined further: its
            plan only proposes the next level's candidate edges, which are priced
            again there.
        max_rounds : int
            Pricing rounds of the finest level, resumed from where its first
            ``level_rounds`` stopped (it stops earlier when no pair is violated).
            The plan is feasible whatever the rounds, so its cost bounds W1 from
            above; more rounds bring it down to the local optimum. Accuracy
            against the certified exact reference: ``benchmarks/RESULTS.md``.
        max_nodes : int
            Refinement stops before a level with more nodes than this (both sides
            together); the pixels of the nodes kept coarse are spread as for far
            pairs (the ``cost_error_bound`` accounts for them). It bounds the time
            when the two sides share no pixel positions and everything is near.

    Returns
    -------
    TransportResult
        ``cost`` = W1 of the returned plan (pixels), ``gradient`` the plan-fixed
        one (zero on kept mass), ``barycenter``, ``plan`` (CSR, N × M, or None),
        ``p = 1``, ``solver`` ``"w1-exact"`` or ``"w1-multiscale"``, ``error``
        the L1 marginal error of the (pixel-level) plan, ``cost_error_bound``
        0 for the exact path and for the multiscale path ``Σ_edges w·(r_I + r_J)``
        with r the mass-weighted mean distance of a node's pixels to its
        centroid, summed over the node pairs kept coarser than one pixel (a
        bound on the binning error of those pairs, not on the restriction of
        the candidate edges), ``converged`` True, ``iterations = -1``,
        ``levels`` the number of grid levels solved, ``state`` None.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[0.5, 0.5], [1.5, 0.5]])
    >>> r = transport_w1(x, None, x + [[3.0, 0.0]], None)
    >>> r.cost, r.solver
    (3.0, 'w1-exact')
    """
    return solve_w1(x, a, y, b, 1, make_options(W1Options, options, "w1"), warm_start=warm_start)


def solve_w1(
    x, a, y, b, p: int, options: W1Options, *, warm_start=None, return_plan: bool = True
) -> TransportResult:
    """:func:`transport_w1` with its options as a :class:`W1Options` (``p`` must be 1).

    ``return_plan=False`` (what the pixel strategy passes unless it lifts the
    relay plan) skips assembling the pixel-level plan of the multiscale path:
    ``plan`` is None, the cost, gradient and marginals are the same.
    """
    t0 = time.perf_counter()
    if p != 1:
        raise ValueError(f"the w1 solver is for p = 1, got p={p!r}; use solver='auto'")
    x, a = check_distribution(x, a, "source")
    y, b = check_distribution(y, b, "target")
    n, m = len(x), len(y)
    red = common_mass_reduction(x, a, y, b, options.atol)
    mom = _Moments(x)
    _scatter(mom.py, red.kept_source, red.kept_mass[:, None] * y[red.kept_target])
    kept = (red.kept_source, red.kept_target, red.kept_mass)
    rows = np.bincount(red.kept_source, weights=red.kept_mass, minlength=n).astype(float)
    cols = np.bincount(red.kept_target, weights=red.kept_mass, minlength=m).astype(float)
    if len(red.source) == 0 or len(red.target) == 0:
        plan = sp.csr_matrix((kept[2], (kept[0], kept[1])), shape=(n, m))
        fields = dict(solver="w1-exact", levels=0, cost_error_bound=0.0)
    else:
        res = _solve_remainder(
            x[red.source], red.source_mass, y[red.target], red.target_mass, options
        )
        budget = options.plan_max_entries if return_plan else -1  # -1: no plan formed
        plan, bound = _spread(res, red, (mom, y, budget), (rows, cols))
        solver = "w1-exact" if res.exact else "w1-multiscale"
        fields = dict(solver=solver, levels=res.levels, cost_error_bound=bound)
    return TransportResult(
        cost=float(mom.cost),
        gradient=gradient_p1(x, mom.wsum, mom.wy),
        barycenter=barycenter(x, a, mom.py),
        plan=plan,
        p=1,
        converged=True,
        error=marginal_error_of_sums(rows, cols, a, b),
        iterations=-1,
        seconds=time.perf_counter() - t0,
        state=None,
        epsilon=0.0,
        **fields,
    )


def _spread(res: _NodePlan, red: MassReduction, acc, sums):
    """Spread the node plan over the pixels, proportionally to their masses.

    Node pairs with few pixel pairs become exact pixel pairs; larger ones are
    far apart (the ``kappa`` rule), so their source pixels go to the target
    node's centroid (exact barycentre, second-order cost and direction error).
    Accumulates into ``acc = (moments, y, plan_max_entries)`` and the marginal
    ``sums = (rows, cols)``; returns ``(plan or None, cost error bound)``.
    """
    mom, y, plan_max_entries = acc
    S, T, ei, ej, w = res.S, res.T, res.ei, res.ej, res.w
    ys = y[red.target]
    s_ch, t_ch = _members(S.of_point, len(S.mass)), _members(T.of_point, len(T.mass))
    fs = red.source_mass / S.mass[S.of_point]  # each pixel's share of its node's mass
    ft = red.target_mass / T.mass[T.of_point]
    ns, nt = s_ch[0][ei + 1] - s_ch[0][ei], t_ch[0][ej + 1] - t_ch[0][ej]
    triplets = []
    fine = (ns * nt) <= 64  # small products: exact pixel pairs
    if fine.any():
        r, c = _pairs_of_children(ei[fine], ej[fine], s_ch, t_ch)
        ww = w[np.repeat(np.flatnonzero(fine), (ns * nt)[fine])] * fs[r] * ft[c]
        mom.add(red.source[r], ys[c], ww)
        triplets.append((red.source[r], red.target[c], ww))
    big = np.flatnonzero(~fine)
    plan_ok = 0 <= plan_max_entries and int(((ns * nt)[big]).sum()) <= plan_max_entries
    bound = 0.0
    if len(big):
        e = np.repeat(big, ns[big])
        r = s_ch[1][ragged_arange(s_ch[0][ei[big]], ns[big])]
        mom.add(red.source[r], T.centroid[ej[e]], w[e] * fs[r])
        rad_s = _radius(mom.x[red.source], red.source_mass, S.of_point, S.centroid)
        rad_t = _radius(ys, red.target_mass, T.of_point, T.centroid)
        bound = float(w[big] @ (rad_s[ei[big]] + rad_t[ej[big]]))
        if plan_ok:
            r, c = _pairs_of_children(ei[big], ej[big], s_ch, t_ch)
            eb = np.repeat(big, (ns * nt)[big])
            triplets.append((red.source[r], red.target[c], w[eb] * fs[r] * ft[c]))
    rows, cols = sums
    rows[red.source] += fs * np.bincount(ei, weights=w, minlength=len(S.mass))[S.of_point]
    cols[red.target] += ft * np.bincount(ej, weights=w, minlength=len(T.mass))[T.of_point]
    plan = None
    if plan_ok:
        kept = (red.kept_source, red.kept_target, red.kept_mass)
        i, j, v = (np.concatenate(parts) for parts in zip(kept, *triplets, strict=True))
        plan = sp.csr_matrix((v, (i, j)), shape=(len(mom.x), len(y)))
    return plan, (0.0 if res.exact else bound)
