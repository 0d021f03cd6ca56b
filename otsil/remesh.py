"""Isotropic remeshing to a target edge length, and carrying vertex data across.

A morph that stretches a sphere into a leg or a finger ends with long, thin
faces that cannot bend further; Nicolet et al. (Large Steps) remesh at
intervals with the isotropic scheme of Botsch and Kobbelt (2004), and
Palfinger (2022) every step with a per-vertex target length. One iteration of
that scheme is

1. **split** every edge longer than ``split`` × its target at its midpoint;
2. **collapse** every edge shorter than ``collapse`` × its target into its
   midpoint (into its end, if that is a corner: see ``RemeshOptions.corner``),
   unless that would break the link condition (the mesh would stop being
   manifold), flip a face or make an edge longer than the split bound;
3. **flip** an edge when that brings its four vertices' valences closer to 6;
4. **relax** each vertex towards the centroid of its neighbours within its
   tangent plane, then **project** it back onto the input surface (closest
   point), so the shape is kept and only the sampling changes.

The target is a length in world units, a scalar or one value per input vertex
(:func:`image_edge_length` gives one that projects to a few pixels); at any
surface point it is the barycentric interpolation of the per-vertex values on
the input mesh. The operations keep a closed mesh closed, manifold and
consistently oriented, and keep its Euler characteristic (a split adds one
vertex, three edges and two faces, a collapse removes as many, a flip changes
none).

The topological operations are compiled loops on a corner table: face ``f``
owns the half-edges ``3f + k`` from corner ``k`` to corner ``k + 1`` (mod 3),
and ``twin[h]`` is the opposite half-edge. :func:`transfer` carries
per-vertex quantities (an optimiser's moments, a velocity) from a mesh to its
remeshed copy by closest point and barycentric interpolation.

References
----------
M. Botsch, L. Kobbelt, "A remeshing approach to multiresolution modeling",
SGP 2004. B. Nicolet, A. Jacobson, W. Jakob, "Large steps in inverse
rendering of geometry", SIGGRAPH Asia 2021. W. Palfinger, "Continuous
remeshing for inverse rendering", CAVW 2022.
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp
from numba import njit

from otsil.camera import Camera
from otsil.mesh import Mesh, face_areas, face_normals
from otsil.quality import corner_angles

__all__ = [
    "RemeshOptions",
    "remesh",
    "pinch",
    "image_edge_length",
    "face_budget",
    "transfer",
]


@dataclass(frozen=True)
class RemeshOptions:
    """Settings of :func:`remesh`.

    Attributes
    ----------
    iterations : int
        Rounds of split, collapse, flip, relax and project.
    split : float
        An edge longer than ``split`` × its target is split (Botsch and
        Kobbelt's 4/3).
    collapse : float
        An edge shorter than ``collapse`` × its target is collapsed (their 4/5).
    relax : bool
        Tangential relaxation after the flips (moves vertices within the
        surface; off, only the topology changes).
    corner : float
        A vertex whose angle deficit 2π − Σθ (the sum of its faces' angles
        there) exceeds this many radians is a corner, such as a cone's tip or
        a box's corner: relaxation leaves it in place and a collapse moves into
        it rather than to the edge's midpoint, so sharp tips are not worn
        down. The default, 0.4π, takes a box's corners (π/2) but not an
        icosahedron's (π/3); ``inf`` turns it off.
    project : bool
        Project the vertices back onto the input surface after relaxing (off,
        the relaxation's tangent steps alone: the surface slowly smooths).
    """

    iterations: int = 5
    split: float = 4.0 / 3.0
    collapse: float = 4.0 / 5.0
    relax: bool = True
    corner: float = 0.4 * np.pi
    project: bool = True

    def __post_init__(self) -> None:
        if int(self.iterations) != self.iterations or self.iterations < 0:
            raise ValueError(f"iterations must be a non-negative int, got {self.iterations!r}")
        if not (0 < self.collapse < 1 < self.split):
            raise ValueError(
                f"need 0 < collapse < 1 < split, got collapse={self.collapse}, split={self.split}"
            )
        if not self.corner > 0:
            raise ValueError(f"corner must be a positive angle in radians, got {self.corner}")


# --------------------------------------------------------------------------- corner table


def _half_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """``twin`` of every half-edge ``3f + k``; raises unless closed, manifold and oriented."""
    f = faces
    src = f.ravel()
    dst = f[:, [1, 2, 0]].ravel()
    key = src * n_vertices + dst
    order = np.argsort(key, kind="stable")
    sk = key[order]
    if np.any(sk[1:] == sk[:-1]):
        raise ValueError(
            "the mesh has an edge used twice in the same direction: it is non-manifold or "
            "not consistently oriented (fix with trimesh's repair.fix_winding)"
        )
    rev = dst * n_vertices + src
    pos = np.searchsorted(sk, rev)
    pos = np.minimum(pos, len(sk) - 1)
    if not np.all(sk[pos] == rev):
        raise ValueError(
            "the mesh is not closed (an edge has one face) or not consistently oriented; "
            "remeshing needs a closed, oriented, manifold triangle mesh"
        )
    return order[pos].astype(np.int64)


@njit(cache=True, nogil=True)
def _setup(faces, twin, n_vertices):
    """One outgoing half-edge per vertex and valences; -1 if a vertex is not a single fan."""
    n_he = 3 * len(faces)
    out = np.full(n_vertices, -1, dtype=np.int64)
    count = np.zeros(n_vertices, dtype=np.int64)
    for h in range(n_he):
        v = faces[h // 3, h % 3]
        count[v] += 1
        if out[v] < 0:
            out[v] = h
    for v in range(n_vertices):
        if out[v] < 0:
            continue
        # walk the fan: the next outgoing half-edge is the twin of the previous' prev
        h = out[v]
        n = 0
        while True:
            n += 1
            prev = 3 * (h // 3) + (h % 3 + 2) % 3
            h = twin[prev]
            if h == out[v] or n > count[v]:
                break
        if n != count[v]:
            return out, count, v
    return out, count, -1


@njit(cache=True, nogil=True)
def _nxt(h):
    return 3 * (h // 3) + (h % 3 + 1) % 3


@njit(cache=True, nogil=True)
def _prv(h):
    return 3 * (h // 3) + (h % 3 + 2) % 3


@njit(cache=True, nogil=True)
def _link(twin, x, y):
    """Make half-edges x and y each other's twin."""
    twin[x] = y
    twin[y] = x


@njit(cache=True, nogil=True)
def _org(F, h):
    return F[h // 3, h % 3]


@njit(cache=True, nogil=True)
def _dst(F, h):
    return F[h // 3, (h % 3 + 1) % 3]


@njit(cache=True, nogil=True)
def _dist(V, a, b):
    d0 = V[a, 0] - V[b, 0]
    d1 = V[a, 1] - V[b, 1]
    d2 = V[a, 2] - V[b, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True, nogil=True)
def _dot(u, w):
    return u[0] * w[0] + u[1] * w[1] + u[2] * w[2]


@njit(cache=True, nogil=True)
def _normal(p, q, r):
    """Unnormalised normal (twice the area) of the triangle p, q, r (3-vectors)."""
    u0, u1, u2 = q[0] - p[0], q[1] - p[1], q[2] - p[2]
    w0, w1, w2 = r[0] - p[0], r[1] - p[1], r[2] - p[2]
    return np.array([u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0])


@njit(cache=True, nogil=True)
def _split(V, T, P, F, twin, out, val, alive_f, nv, nf, split):
    """Split every edge longer than ``split`` × its target, repeatedly; returns (nv, nf, full)."""
    cap_v = len(V)
    cap_f = len(F)
    changed = True
    passes = 0
    while changed and passes < 1000:
        changed = False
        passes += 1
        h = 0
        while h < 3 * nf:
            t = twin[h]
            f0 = h // 3
            if not alive_f[f0] or h > t:
                h += 1
                continue
            a = _org(F, h)
            b = _dst(F, h)
            length = _dist(V, a, b)
            if length <= split * 0.5 * (T[a] + T[b]):
                h += 1
                continue
            # longest-edge bisection (Rivara): split an edge only where it is the longest of
            # both its faces, so no face degenerates; the others' turn comes in a later pass
            c = _dst(F, _nxt(h))
            d = _dst(F, _nxt(t))
            if (
                _dist(V, b, c) > length
                or _dist(V, c, a) > length
                or _dist(V, a, d) > length
                or _dist(V, d, b) > length
            ):
                # its turn comes once a longer neighbour is split: a later pass, if this
                # one splits anything (a pass that splits nothing is a fixed point, and
                # an edge blocked by a neighbour under its own bound stays as it is)
                h += 1
                continue
            if nv + 1 > cap_v or nf + 2 > cap_f:
                return nv, nf, True
            f1 = t // 3
            hn = _nxt(h)
            tn = _nxt(t)
            m = nv
            nv += 1
            for i in range(3):
                V[m, i] = 0.5 * (V[a, i] + V[b, i])
            T[m] = 0.5 * (T[a] + T[b])
            P[m] = False
            g0 = nf
            g1 = nf + 1
            nf += 2
            alive_f[g0] = True
            alive_f[g1] = True
            x_bc = twin[hn]
            y_ad = twin[tn]
            # f0 = (a, b, c) becomes (a, m, c); g0 = (m, b, c)
            F[f0, (h % 3 + 1) % 3] = m
            F[g0, 0] = m
            F[g0, 1] = b
            F[g0, 2] = c
            # f1 = (b, a, d) becomes (b, m, d); g1 = (m, a, d)
            F[f1, (t % 3 + 1) % 3] = m
            F[g1, 0] = m
            F[g1, 1] = a
            F[g1, 2] = d
            _link(twin, 3 * g0 + 1, x_bc)
            _link(twin, 3 * g0 + 2, hn)
            _link(twin, 3 * g1 + 1, y_ad)
            _link(twin, 3 * g1 + 2, tn)
            _link(twin, h, 3 * g1)
            _link(twin, t, 3 * g0)
            out[a] = h
            out[b] = t
            out[m] = 3 * g0
            val[m] = 4
            val[c] += 1
            val[d] += 1
            changed = True
            h += 1
    return nv, nf, False


@njit(cache=True, nogil=True)
def _ring(F, twin, out, v, buf):
    """Outgoing half-edges of ``v`` into ``buf``; returns their number."""
    h = out[v]
    n = 0
    while True:
        buf[n] = h
        n += 1
        h = twin[_prv(h)]
        if h == out[v] or n >= len(buf):
            break
    return n


@njit(cache=True, nogil=True)
def _collapse_ok(V, T, F, twin, out, val, stamp, tick, buf_a, buf_b, h, p, split):
    """Whether collapsing half-edge ``h`` into position ``p`` keeps the mesh valid."""
    t = twin[h]
    a = _org(F, h)
    b = _dst(F, h)
    c = _dst(F, _nxt(h))
    d = _dst(F, _nxt(t))
    if c == d or val[c] <= 3 or val[d] <= 3 or val[a] + val[b] - 4 < 3:
        return False
    na = _ring(F, twin, out, a, buf_a)
    nb = _ring(F, twin, out, b, buf_b)
    # link condition: a and b share exactly the neighbours c and d
    for i in range(na):
        stamp[_dst(F, buf_a[i])] = tick
    common = 0
    for i in range(nb):
        if stamp[_dst(F, buf_b[i])] == tick:
            common += 1
    if common != 2:
        return False
    tp = 0.5 * (T[a] + T[b])
    f0 = h // 3
    f1 = t // 3
    for side in range(2):
        n = na if side == 0 else nb
        for i in range(n):
            g = buf_a[i] if side == 0 else buf_b[i]
            fg = g // 3
            if fg == f0 or fg == f1:
                continue
            # the face (v, x, y) with v moving to p
            x = _dst(F, g)
            y = _dst(F, _nxt(g))
            v0 = V[_org(F, g)]
            n_old = _normal(v0, V[x], V[y])
            n_new = _normal(p, V[x], V[y])
            dot = n_old[0] * n_new[0] + n_old[1] * n_new[1] + n_old[2] * n_new[2]
            area2 = n_new[0] ** 2 + n_new[1] ** 2 + n_new[2] ** 2
            old2 = n_old[0] ** 2 + n_old[1] ** 2 + n_old[2] ** 2
            if area2 <= 1e-12 * old2 or area2 <= 1e-30:
                return False  # the face would degenerate
            # no face flipped or turned by more than 60 degrees, unless it was degenerate
            # already (then any orientation is better; it is what collapses are for)
            ref = (T[x] + T[y]) * (T[x] + T[y])
            if old2 > 1e-8 * ref * ref and dot <= 0.5 * np.sqrt(area2 * old2):
                return False
            e0 = np.sqrt((p[0] - V[x, 0]) ** 2 + (p[1] - V[x, 1]) ** 2 + (p[2] - V[x, 2]) ** 2)
            if e0 > split * 0.5 * (tp + T[x]):
                return False
    return True


@njit(cache=True, nogil=True)
def _collapse(V, T, P, F, twin, out, val, alive_f, alive_v, nv, nf, collapse, split):
    """Collapse edges shorter than ``collapse`` × target into their midpoints.

    An edge with one pinned end (``P``, a corner) collapses into that end; one
    with two is left alone.
    """
    stamp = np.zeros(nv, dtype=np.int64)
    tick = 0
    maxval = 0
    for v in range(nv):
        maxval = max(maxval, val[v])
    buf_a = np.empty(4 * maxval + 64, dtype=np.int64)
    buf_b = np.empty(4 * maxval + 64, dtype=np.int64)
    p = np.empty(3)
    for e in range(3 * nf):
        if not alive_f[e // 3] or e > twin[e]:
            continue
        h = e
        a = _org(F, h)
        b = _dst(F, h)
        if _dist(V, a, b) >= collapse * 0.5 * (T[a] + T[b]):
            continue
        if val[a] + val[b] > len(buf_a) // 2:
            continue  # an extreme valence: leave it
        if P[a] and P[b]:
            continue
        if P[a]:  # remove b instead, keeping the corner a
            h = twin[e]
            a, b = b, a
        t = twin[h]
        f0 = h // 3
        for i in range(3):
            p[i] = V[b, i] if P[b] else 0.5 * (V[a, i] + V[b, i])
        tick += 1
        if not _collapse_ok(V, T, F, twin, out, val, stamp, tick, buf_a, buf_b, h, p, split):
            continue
        f1 = t // 3
        hn = _nxt(h)
        hp = _prv(h)
        tn = _nxt(t)
        tp = _prv(t)
        c = _dst(F, hn)
        d = _dst(F, tn)
        na = _ring(F, twin, out, a, buf_a)
        # every corner at a becomes b
        for i in range(na):
            g = buf_a[i]
            F[g // 3, g % 3] = b
        x1 = twin[hn]
        x2 = twin[hp]
        _link(twin, x1, x2)
        y1 = twin[tn]
        y2 = twin[tp]
        _link(twin, y1, y2)
        alive_f[f0] = False
        alive_f[f1] = False
        alive_v[a] = False
        out[b] = x2
        out[c] = x1
        out[d] = y1
        val[b] = val[a] + val[b] - 4
        val[c] -= 1
        val[d] -= 1
        for i in range(3):
            V[b, i] = p[i]
        T[b] = 0.5 * (T[a] + T[b])


@njit(cache=True, nogil=True)
def _flip(V, F, twin, out, val, alive_f, nf):
    """Flip edges where that brings the valences of their four vertices closer to 6."""
    for h in range(3 * nf):
        f0 = h // 3
        if not alive_f[f0]:
            continue
        t = twin[h]
        if h > t:
            continue
        hn = _nxt(h)
        tn = _nxt(t)
        a = _org(F, h)
        b = _dst(F, h)
        c = _dst(F, hn)
        d = _dst(F, tn)
        if c == d or val[a] <= 3 or val[b] <= 3:
            continue
        before = abs(val[a] - 6) + abs(val[b] - 6) + abs(val[c] - 6) + abs(val[d] - 6)
        after = abs(val[a] - 7) + abs(val[b] - 7) + abs(val[c] - 5) + abs(val[d] - 5)
        if after >= before:
            continue
        # c and d must not be neighbours already (the flip would duplicate an edge)
        g = out[c]
        adjacent = False
        while True:
            if _dst(F, g) == d:
                adjacent = True
                break
            g = twin[_prv(g)]
            if g == out[c]:
                break
        if adjacent:
            continue
        n0 = _normal(V[a], V[b], V[c])
        n1 = _normal(V[b], V[a], V[d])
        m0 = _normal(V[a], V[d], V[c])
        m1 = _normal(V[d], V[b], V[c])
        l_n0 = np.sqrt(_dot(n0, n0))
        l_n1 = np.sqrt(_dot(n1, n1))
        l_m0 = np.sqrt(_dot(m0, m0))
        l_m1 = np.sqrt(_dot(m1, m1))
        if l_m0 <= 1e-12 * (l_n0 + l_n1) or l_m1 <= 1e-12 * (l_n0 + l_n1):
            continue
        s = n0 / max(l_n0, 1e-300) + n1 / max(l_n1, 1e-300)
        if _dot(m0, s) <= 0 or _dot(m1, s) <= 0:
            continue
        # no sharper crease than before, unless the new faces are within 60 degrees
        cos_new = _dot(m0, m1) / (l_m0 * l_m1)
        cos_old = _dot(n0, n1) / max(l_n0 * l_n1, 1e-300)
        if cos_new < 0.5 and cos_new < cos_old:
            continue
        x_bc = twin[hn]
        y_ad = twin[tn]
        # f0 = (a, b, c) becomes (a, d, c); f1 = (b, a, d) becomes (b, c, d)
        F[f0, (h % 3 + 1) % 3] = d
        f1 = t // 3
        F[f1, (t % 3 + 1) % 3] = c
        _link(twin, h, y_ad)
        _link(twin, t, x_bc)
        _link(twin, hn, tn)
        out[a] = h
        out[b] = t
        out[c] = _prv(h)
        out[d] = _prv(t)
        val[a] -= 1
        val[b] -= 1
        val[c] += 1
        val[d] += 1


@njit(cache=True, nogil=True)
def _thin_cycles(V, T, F, twin, out, val, collapse):
    """Every 3-cycle of edges that bounds no face and has all edges below the collapse bound.

    Returns ``(h, c)`` rows: the half-edge ``h`` from ``a`` to ``b`` and the
    third vertex ``c``, each cycle once (``c`` its largest vertex).
    """
    nv = len(V)
    maxval = 0
    for v in range(nv):
        maxval = max(maxval, val[v])
    buf = np.empty(maxval + 8, dtype=np.int64)
    stamp = np.full(nv, -1, dtype=np.int64)
    found = np.empty((16, 2), dtype=np.int64)
    n = 0
    for h in range(len(twin)):
        t = twin[h]
        if h > t:
            continue
        a = _org(F, h)
        b = _dst(F, h)
        if _dist(V, a, b) >= collapse * 0.5 * (T[a] + T[b]):
            continue
        c0 = _dst(F, _nxt(h))
        d0 = _dst(F, _nxt(t))
        na = _ring(F, twin, out, a, buf)
        for i in range(na):
            stamp[_dst(F, buf[i])] = h
        nb = _ring(F, twin, out, b, buf)
        for i in range(nb):
            c = _dst(F, buf[i])
            if stamp[c] != h or c == c0 or c == d0 or c < a or c < b:
                continue
            if _dist(V, b, c) >= collapse * 0.5 * (T[b] + T[c]):
                continue
            if _dist(V, c, a) >= collapse * 0.5 * (T[c] + T[a]):
                continue
            if n == len(found):
                grown = np.empty((2 * n, 2), dtype=np.int64)
                grown[:n] = found
                found = grown
            found[n, 0] = h
            found[n, 1] = c
            n += 1
    return found[:n]


@njit(cache=True, nogil=True)
def _part(F, twin, start, a, b, c, limit, seen, tick, queue):
    """Faces reached from face ``start`` without crossing an edge of the cycle (a, b, c).

    Marks them ``tick`` in ``seen`` and returns their number, or -1 once more
    than ``limit`` are reached.
    """
    seen[start] = tick
    queue[0] = start
    head = 0
    tail = 1
    while head < tail:
        f = queue[head]
        head += 1
        for k in range(3):
            h = 3 * f + k
            x = _org(F, h)
            y = _dst(F, h)
            if (x == a or x == b or x == c) and (y == a or y == b or y == c):
                continue  # an edge of the cycle
            g = twin[h] // 3
            if seen[g] == tick:
                continue
            if tail >= limit:
                return -1
            seen[g] = tick
            queue[tail] = g
            tail += 1
    return tail


@njit(cache=True, nogil=True)
def _pinch_parts(V, T, P, F, twin, cycles, thin):
    """The part each face is removed with (-1: kept), and the triangles closing the cuts.

    Part k is closed by ``caps[k]`` (see :func:`pinch`).

    Each cycle's smaller side (at most half the faces) is a candidate when,
    closed by its cut, it is a sphere (so the rest keeps its genus) flatter
    than ``thin`` (see :func:`pinch`) whose vertices beyond the cut are all
    ``P`` (the caller's ``where``); candidates go largest first, and
    one that shares a vertex with a part already removed waits for the next
    round (an enclosing part has taken it, or the cut is no longer there).
    """
    nf = len(F)
    nv = len(V)
    limit = nf // 2
    seen = np.full(nf, -1, dtype=np.int64)
    queue = np.empty(nf, dtype=np.int64)
    n_c = len(cycles)
    size = np.full(n_c, -1, dtype=np.int64)
    start = np.empty(n_c, dtype=np.int64)
    tick = 0
    for i in range(n_c):
        h = cycles[i, 0]
        a = _org(F, h)
        b = _dst(F, h)
        c = cycles[i, 1]
        for f0 in (h // 3, twin[h] // 3):
            tick += 1
            m = _part(F, twin, f0, a, b, c, limit, seen, tick, queue)
            if m > 0:
                size[i] = m
                start[i] = f0
                break
    part = np.full(nf, -1, dtype=np.int64)
    touched = np.zeros(nv, dtype=np.bool_)
    vstamp = np.full(nv, -1, dtype=np.int64)
    caps = np.empty((n_c, 3), dtype=np.int64)
    n_caps = 0
    for i in np.argsort(-size, kind="mergesort"):
        if size[i] <= 0:
            break
        h = cycles[i, 0]
        a = _org(F, h)
        b = _dst(F, h)
        c = cycles[i, 1]
        tick += 1
        m = _part(F, twin, start[i], a, b, c, limit, seen, tick, queue)
        ok = True
        area = 0.0
        volume = 0.0
        n_vert = 0
        for j in range(m):
            f = queue[j]
            for k in range(3):
                v = F[f, k]
                if touched[v] or not (P[v] or v == a or v == b or v == c):
                    ok = False  # outside ``where``
                if vstamp[v] != tick:
                    vstamp[v] = tick
                    n_vert += 1
            p, q, r = V[F[f, 0]], V[F[f, 1]], V[F[f, 2]]
            nrm = _normal(p, q, r)
            area += 0.5 * np.sqrt(_dot(nrm, nrm))
            volume += _dot(p, nrm) / 6.0
        if not ok:
            continue
        # the part's boundary runs a -> b when it holds h's face, b -> a when it holds the
        # twin's; the triangle closing the rest has the part's orientation, the one
        # closing the part the opposite
        x, y = (a, b) if start[i] == h // 3 else (b, a)
        nrm = _normal(V[y], V[x], V[c])
        area += 0.5 * np.sqrt(_dot(nrm, nrm))
        volume += _dot(V[y], nrm) / 6.0
        euler = n_vert - (3 * (m + 1)) // 2 + (m + 1)
        # mean thickness 2V/A against the radius of a round tube through the cut
        radius = (_dist(V, a, b) + _dist(V, b, c) + _dist(V, c, a)) / (2.0 * np.pi)
        if euler != 2 or 2.0 * abs(volume) >= thin * radius * area:
            continue
        for j in range(m):
            f = queue[j]
            part[f] = n_caps
            for k in range(3):
                touched[F[f, k]] = True
        caps[n_caps, 0] = x
        caps[n_caps, 1] = y
        caps[n_caps, 2] = c
        n_caps += 1
    return part, caps[:n_caps]


# --------------------------------------------------------------------------- geometry


def _barycentric(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N, 3) of ``points`` in triangles ``tri`` (N, 3, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, den, 1.0)
    w1 = np.where(ok, (d11 * d20 - d01 * d21) / safe, 0.0)
    w2 = np.where(ok, (d00 * d21 - d01 * d20) / safe, 0.0)
    w = np.column_stack([1.0 - w1 - w2, w1, w2])
    # a degenerate face: the nearest of its corners
    if not ok.all():
        bad = np.flatnonzero(~ok)
        dist = np.linalg.norm(tri[bad] - points[bad, None, :], axis=2)
        w[bad] = 0.0
        w[bad, np.argmin(dist, axis=1)] = 1.0
    return np.clip(w, 0.0, 1.0) / np.clip(w, 0.0, 1.0).sum(axis=1, keepdims=True)


def _closest(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray):
    """Closest points on the surface (vertices, faces): (points, face index, barycentrics)."""
    _, idx, closest = igl.point_mesh_squared_distance(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64),
    )
    idx = np.asarray(idx, dtype=np.int64)
    return closest, idx, _barycentric(closest, vertices[faces[idx]])


def _angle_deficit(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """2π minus the sum of the face angles at each vertex (its discrete Gaussian curvature)."""
    angle = corner_angles(v, f)
    return 2 * np.pi - np.bincount(f.ravel(), weights=angle.ravel(), minlength=len(v))


def _relax(v: np.ndarray, f: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Tangential relaxation: each vertex towards its neighbours' centroid, in its tangent plane.

    The centroid weighs each neighbour by ``weight`` (the inverse squared
    target), so vertices drift towards where the target asks for more of them.
    """
    n = len(v)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    adj = sp.csr_matrix((weight[e[:, 1]], (e[:, 0], e[:, 1])), shape=(n, n))
    centroid = (adj @ v) / np.asarray(adj.sum(axis=1))
    fn = face_normals(v, f, unit=False)
    vn = np.column_stack(
        [np.bincount(f.ravel(), weights=np.repeat(fn[:, i], 3), minlength=n) for i in range(3)]
    )
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    step = centroid - v
    step -= np.einsum("ij,ij->i", step, vn)[:, None] * vn
    return v + step


def _unfolded(old: np.ndarray, new: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``new`` with the vertices of every face that flipped or degenerated set back to ``old``."""
    n_old = face_normals(old, f, unit=False)
    new = new.copy()
    for _ in range(20):
        n_new = face_normals(new, f, unit=False)
        dot = np.einsum("ij,ij->i", n_old, n_new)
        scale = np.einsum("ij,ij->i", n_old, n_old)
        bad = dot <= 0.1 * scale  # turned by more than ~84 degrees or shrunk to a tenth
        if not bad.any():
            break
        idx = np.unique(f[bad])
        new[idx] = old[idx]
    return new


def _targets(target_length, n_vertices: int) -> np.ndarray:
    t = np.asarray(target_length, dtype=np.float64)
    if t.ndim == 0:
        t = np.full(n_vertices, float(t))
    if t.shape != (n_vertices,):
        raise ValueError(
            f"target_length must be a scalar or one value per vertex ({n_vertices}), "
            f"got shape {t.shape}"
        )
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise ValueError("target_length must be finite and positive everywhere")
    return t


def remesh(mesh: Mesh, target_length, *, options: RemeshOptions = RemeshOptions()) -> Mesh:
    """Isotropic remeshing of a closed, manifold, oriented triangle mesh (Botsch–Kobbelt).

    Parameters
    ----------
    mesh : Mesh
        Closed (every edge has two faces), manifold (every vertex a single fan)
        and consistently oriented.
    target_length : float or array_like, shape (V,)
        Desired edge length in world units: one value, or one per vertex of
        ``mesh`` (interpolated barycentrically over the input surface and
        averaged over an edge's two ends).
    options : RemeshOptions

    Returns
    -------
    Mesh
        A new mesh on the input surface (its vertices lie on it when
        ``options.project``), closed, manifold, with the input's orientation
        and Euler characteristic, whose edges are mostly between ``collapse``
        and ``split`` times their target. Same input, same output.

    Raises
    ------
    ValueError
        If the mesh is open, non-manifold or inconsistently oriented, or a
        target is not positive and finite.
    TypeError
        If ``mesh`` is not an :class:`otsil.mesh.Mesh`.

    Examples
    --------
    >>> from otsil import shapes
    >>> m = remesh(shapes.sphere(2), 0.1)
    >>> bool(m.n_faces > shapes.sphere(2).n_faces)
    True
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be an otsil.mesh.Mesh, got {type(mesh).__name__}")
    v0 = mesh.vertices
    f0 = mesh.faces
    t0 = _targets(target_length, mesh.n_vertices)
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[f0.ravel()] = True
    if not used.all():
        raise ValueError(
            f"{int((~used).sum())} vertices belong to no face; remove them before remeshing"
        )
    repeated = (f0[:, 0] == f0[:, 1]) | (f0[:, 1] == f0[:, 2]) | (f0[:, 2] == f0[:, 0])
    if repeated.any():
        raise ValueError(
            f"{int(repeated.sum())} faces repeat a vertex (first: face "
            f"{int(np.argmax(repeated))}); remove them before remeshing"
        )
    twin0 = _half_edges(f0, mesh.n_vertices)
    _, _, bad = _setup(f0, twin0, mesh.n_vertices)
    if bad >= 0:
        raise ValueError(f"vertex {bad} is non-manifold (its faces form more than one fan)")

    v = v0.copy()
    f = f0.copy()
    t = t0.copy()
    for _ in range(int(options.iterations)):
        pinned = _angle_deficit(v, f) > options.corner
        v, f, t, pinned = _topology(v, f, t, pinned, options)
        moved = _relax(v, f, 1.0 / t**2) if options.relax else v.copy()
        moved[pinned] = v[pinned]
        if options.project:
            moved, idx, w = _closest(moved, v0, f0)
            t = np.einsum("ij,ij->i", w, t0[f0[idx]])
        v = _unfolded(v, moved, f)
    return Mesh(v, f)


def _topology(v, f, t, pinned, options: RemeshOptions):
    """One round of splits, collapses and flips: compact (vertices, faces, targets, pins)."""
    nv, nf = len(v), len(f)
    twin = _half_edges(f, nv)
    out, val, _ = _setup(f, twin, nv)
    # room for the splits: an edge of length L gets about L / target pieces
    lengths = np.linalg.norm(v[f] - v[f[:, [1, 2, 0]]], axis=2)
    target = 0.5 * (t[f] + t[f[:, [1, 2, 0]]])
    grow = int(np.sum(np.ceil((lengths / target) ** 2)))
    while True:
        cap_v = nv + grow + 16
        cap_f = nf + 2 * grow + 32
        V = np.zeros((cap_v, 3))
        V[:nv] = v
        T = np.ones(cap_v)
        T[:nv] = t
        P = np.zeros(cap_v, dtype=bool)
        P[:nv] = pinned
        F = np.zeros((cap_f, 3), dtype=np.int64)
        F[:nf] = f
        tw = np.zeros(3 * cap_f, dtype=np.int64)
        tw[: 3 * nf] = twin
        o = np.full(cap_v, -1, dtype=np.int64)
        o[:nv] = out
        va = np.zeros(cap_v, dtype=np.int64)
        va[:nv] = val
        alive_f = np.zeros(cap_f, dtype=bool)
        alive_f[:nf] = True
        n_v, n_f, full = _split(V, T, P, F, tw, o, va, alive_f, nv, nf, options.split)
        if not full:
            break
        grow *= 2
    alive_v = np.zeros(cap_v, dtype=bool)
    alive_v[:n_v] = True
    _collapse(V, T, P, F, tw, o, va, alive_f, alive_v, n_v, n_f, options.collapse, options.split)
    _flip(V, F, tw, o, va, alive_f, n_f)
    keep_v = np.flatnonzero(alive_v[:n_v])
    new_index = np.full(n_v, -1, dtype=np.int64)
    new_index[keep_v] = np.arange(len(keep_v))
    faces = new_index[F[:n_f][alive_f[:n_f]]]
    return V[keep_v], faces, T[keep_v], P[keep_v]


# --------------------------------------------------------------------------- pinching


def pinch(
    mesh: Mesh,
    target_length,
    *,
    camera=None,
    target=None,
    thin: float = 0.25,
    collapse: float = 0.8,
) -> Mesh:
    """Pinch off the flat parts of a closed mesh that are thinner than its edges.

    A tube or a fin that a morph squeezes below the edge length ends, after
    an isotropic remesh, as a tube of three edges around: no edge collapse can
    shorten it without breaking the link condition (its two ends would share
    more than two neighbours), so its faces stay slivers of almost no area,
    remesh after remesh. Such a part is cut off by three edges that bound no
    face; this removes it and closes the cut with one triangle, when

    - each of the three edges is shorter than ``collapse`` × its target (the
      tube is thinner than the mesh can resolve),
    - the part is at most half the faces and, closed by that triangle, a
      sphere (so the rest keeps its genus and Euler characteristic),
    - it is flat: its mean thickness (twice its enclosed volume over its
      area) is below ``thin`` × the radius of a round tube through the cut
      (the cut's perimeter / 2π); a round tube scores 1, a cone 2/3, one of
      triangular section about 0.4,
    - and, with ``camera``, removing it leaves the silhouette as it is.

    Nested parts go largest first; one that shares a vertex with a part
    already removed is left for the next call.

    Parameters
    ----------
    mesh : Mesh
        Closed, manifold and consistently oriented.
    target_length : float or array_like, shape (V,)
        The edge length the mesh was remeshed to (as :func:`remesh` takes it).
    camera : Camera or sequence of Camera, optional
        Keep every part whose removal changes what one of these cameras sees
        (the rendered mask): the parts are removed, the masks compared, and
        the parts that project near a changed pixel (within one target edge)
        are restored, until no pixel changes. A morph passes its view, so a
        pinch only ever removes surface the silhouette does not show; a thin
        spike's tip, which can be flat to this test once it is thinner than
        its edges, is kept where it shows. None: no such check.
    target : ndarray (H, W) bool, or sequence of them, optional
        One target mask per camera: then a part may go when it changes at
        least as many pixels towards the target (uncovered outside it, or
        covered inside it) as away from it, so the pixels that disagree with
        the target never grow in number. None: no pixel may change.
    thin : float
        See above; 0 pinches nothing.
    collapse : float
        See above (:class:`RemeshOptions`' collapse bound), in (0, 1).

    Returns
    -------
    Mesh
        ``mesh`` itself when nothing is pinched, else a new closed, manifold,
        oriented mesh with the same Euler characteristic, the kept vertices
        unmoved.

    Raises
    ------
    ValueError
        If the mesh is open, non-manifold or inconsistently oriented, a target
        is not positive and finite, or ``thin`` or ``collapse`` is out of range.

    Examples
    --------
    >>> from otsil import shapes
    >>> m = shapes.sphere(2)
    >>> pinch(m, 0.1) is m  # nothing thinner than its edges
    True
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be an otsil.mesh.Mesh, got {type(mesh).__name__}")
    if not (np.isfinite(thin) and thin >= 0):
        raise ValueError(f"thin must be a non-negative number, got {thin!r}")
    if not 0 < collapse < 1:
        raise ValueError(f"collapse must be in (0, 1), got {collapse!r}")
    cameras = [] if camera is None else [camera] if isinstance(camera, Camera) else list(camera)
    if not all(isinstance(c, Camera) for c in cameras):
        raise TypeError("camera must be an otsil.camera.Camera or a sequence of them")
    if target is None:
        goals = [None] * len(cameras)
    else:
        goals = [target] if isinstance(target, np.ndarray) and target.ndim == 2 else list(target)
        goals = [np.asarray(g, dtype=bool) for g in goals]
        if len(goals) != len(cameras) or any(
            g.shape != (c.height, c.width) for g, c in zip(goals, cameras, strict=False)
        ):
            raise ValueError("target must give one mask per camera, each of the camera's size")
    nv = mesh.n_vertices
    t = _targets(target_length, nv)
    v, f = mesh.vertices, mesh.faces
    twin = _half_edges(f, nv)
    out, val, bad = _setup(f, twin, nv)
    if bad >= 0:
        raise ValueError(f"vertex {bad} is non-manifold (its faces form more than one fan)")
    cycles = _thin_cycles(v, t, f, twin, out, val, collapse) if thin > 0 else np.empty((0, 2))
    allowed = np.ones(nv, dtype=bool)
    seen = [_mask(mesh, c) for c in cameras]
    while len(cycles):
        part, caps = _pinch_parts(v, t, allowed, f, twin, cycles, thin)
        if len(caps) == 0:
            break
        kept = part < 0
        faces = np.concatenate([f[kept], caps])
        keep = np.zeros(nv, dtype=bool)
        keep[faces.ravel()] = True
        pinched = Mesh(v[keep], (np.cumsum(keep) - 1)[faces])
        # what each part changes: pixels its removed faces covered that are now empty,
        # and pixels its cap covers that were empty; away from the target (every change
        # without one) or towards it
        n = len(caps)
        away, towards = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        blame = np.zeros(len(f), dtype=bool)  # the faces to keep if their part must stay
        cap_part = np.concatenate([np.full(int(kept.sum()), -1), np.arange(n)])
        for c, before, goal in zip(cameras, seen, goals, strict=True):
            after = _mask(pinched, c)
            lost, won = before & ~after, after & ~before
            bad_lost, bad_won = (lost, won) if goal is None else (lost & goal, won & ~goal)
            away += _pixels_by(mesh, c, bad_lost, part, n)
            away += _pixels_by(pinched, c, bad_won, cap_part, n)
            towards += _pixels_by(mesh, c, lost & ~bad_lost, part, n)
            towards += _pixels_by(pinched, c, won & ~bad_won, cap_part, n)
            blame[_covering(mesh, c, bad_lost, part)] = True
            for k in cap_part[_covering(pinched, c, bad_won, cap_part)]:
                blame[(part == k) & np.isin(f, caps[k]).any(axis=1)] = True
        stays = away > towards  # a part may move pixels away as long as it moves more back
        if not stays.any():
            return pinched
        # keep the blamed faces' vertices, so no part through them goes; the others are
        # tried again
        allowed[f[blame & np.isin(part, np.flatnonzero(stays))].ravel()] = False
    return mesh


def _mask(mesh: Mesh, camera: Camera) -> np.ndarray:
    from otsil.raster import rasterize_mask

    return rasterize_mask(mesh, camera)


def _pixels_by(mesh: Mesh, camera: Camera, pixels: np.ndarray, label: np.ndarray, n: int):
    """How many of ``pixels`` the faces of each label 0 … n − 1 (``label[face]``) cover."""
    from otsil.raster import rasterize

    if not pixels.any():
        return np.zeros(n, dtype=np.int64)
    frags = rasterize(mesh, camera, fragments=True).fragments
    hit = pixels.ravel()[frags.pixel] & (label[frags.face] >= 0)
    pairs = np.unique(label[frags.face[hit]] * pixels.size + frags.pixel[hit])
    return np.bincount(pairs // pixels.size, minlength=n)


def _covering(mesh: Mesh, camera: Camera, pixels: np.ndarray, label: np.ndarray) -> np.ndarray:
    """The faces with ``label[face]`` ≥ 0 whose projection covers one of ``pixels``."""
    from otsil.raster import rasterize

    if not pixels.any():
        return np.empty(0, dtype=np.int64)
    frags = rasterize(mesh, camera, fragments=True).fragments
    hit = pixels.ravel()[frags.pixel] & (label[frags.face] >= 0)
    return np.unique(frags.face[hit])


# --------------------------------------------------------------------------- image-space targets


def image_edge_length(mesh: Mesh, camera: Camera, pixels: float) -> np.ndarray:
    """Per-vertex world length that projects to about ``pixels`` pixels in ``camera``.

    A segment of world length ℓ facing a perspective camera at depth Z spans
    f ℓ / Z pixels (``otsil.camera``: ``u = f X / Z + cx``), so the length is
    ``pixels · Z / f``; an orthographic camera's ``focal`` is pixels per world
    unit, so it is ``pixels / f`` everywhere. Use it as the ``target_length``
    of :func:`remesh` to refine where the projection needs detail.

    Parameters
    ----------
    mesh : Mesh
    camera : otsil.camera.Camera
    pixels : float
        Desired projected edge length, positive.

    Returns
    -------
    ndarray, shape (V,)

    Raises
    ------
    ValueError
        If ``pixels`` is not positive or a vertex lies behind a perspective camera.

    Examples
    --------
    >>> from otsil import shapes
    >>> cam = Camera.look_at((0, 0, 3), resolution=64, orthographic=True, extent=2.0)
    >>> float(image_edge_length(shapes.sphere(1), cam, 4.0)[0])
    0.125
    """
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be an otsil.camera.Camera, got {type(camera).__name__}")
    pixels = float(pixels)
    if not (np.isfinite(pixels) and pixels > 0):
        raise ValueError(f"pixels must be a positive number, got {pixels}")
    if camera.orthographic:
        return np.full(mesh.n_vertices, pixels / camera.focal)
    depth = camera.to_camera(mesh.vertices)[:, 2]
    if depth.min() <= camera.near:
        raise ValueError(
            f"{int(np.sum(depth <= camera.near))} vertices lie at or behind the camera; "
            "a perspective length is defined only in front of it"
        )
    return pixels * depth / camera.focal


def face_budget(mesh: Mesh, target_length, max_faces: int) -> np.ndarray:
    """``target_length`` scaled up uniformly so a remesh makes about ``max_faces`` faces at most.

    An isotropic remesh to edge length ℓ tiles a face of area A with about
    A / (√3/4 · ℓ²) equilateral triangles; when the sum over the faces of
    ``mesh`` (ℓ the mean of the face's corner targets) exceeds ``max_faces``,
    every target is multiplied by √(estimate / max_faces), which brings the
    estimate down to ``max_faces``. Otherwise the targets are returned as they are.

    Parameters
    ----------
    mesh : Mesh
    target_length : float or array_like, shape (V,)
        Per-vertex target lengths, as :func:`remesh` takes them.
    max_faces : int
        Positive.

    Returns
    -------
    ndarray, shape (V,)

    Examples
    --------
    >>> from otsil import shapes
    >>> m = shapes.sphere(3)
    >>> t = face_budget(m, 0.01, 2000)
    >>> bool(t[0] > 0.01)
    True
    """
    if isinstance(max_faces, bool) or int(max_faces) != max_faces or max_faces < 1:
        raise ValueError(f"max_faces must be a positive integer, got {max_faces!r}")
    t = _targets(target_length, mesh.n_vertices)
    area = face_areas(mesh.vertices, mesh.faces)
    estimate = float(np.sum(area / (np.sqrt(3) / 4 * t[mesh.faces].mean(axis=1) ** 2)))
    return t * np.sqrt(estimate / max_faces) if estimate > max_faces else t


# --------------------------------------------------------------------------- transfer


def transfer(values, old_mesh: Mesh, new_mesh: Mesh) -> np.ndarray:
    """Carry per-vertex values of ``old_mesh`` to the vertices of ``new_mesh``.

    Each new vertex takes the barycentric interpolation of ``values`` at its
    closest point on the old surface (libigl's AABB query), so a quantity
    linear over each old face is reproduced exactly at new vertices that lie on
    the old surface.

    Parameters
    ----------
    values : array_like, shape (V_old,) or (V_old, ...)
        One value (or row) per old vertex: an optimiser's moments, a velocity.
    old_mesh, new_mesh : Mesh

    Returns
    -------
    ndarray, shape (V_new,) or (V_new, ...), float64

    Examples
    --------
    >>> from otsil import shapes
    >>> old = shapes.sphere(1)
    >>> new = remesh(old, 0.3)
    >>> x = transfer(old.vertices[:, 0], old, new)
    >>> bool(np.allclose(x, new.vertices[:, 0]))
    True
    """
    if not isinstance(old_mesh, Mesh) or not isinstance(new_mesh, Mesh):
        raise TypeError("old_mesh and new_mesh must be otsil.mesh.Mesh objects")
    vals = np.asarray(values, dtype=np.float64)
    if vals.ndim == 0 or vals.shape[0] != old_mesh.n_vertices:
        raise ValueError(
            f"values must have one row per old vertex ({old_mesh.n_vertices}), "
            f"got shape {vals.shape}"
        )
    _, idx, w = _closest(new_mesh.vertices, old_mesh.vertices, old_mesh.faces)
    corners = vals[old_mesh.faces[idx]]  # (V_new, 3, ...)
    return np.einsum("ij,ij...->i...", w, corners)
