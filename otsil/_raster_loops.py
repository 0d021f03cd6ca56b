"""Compiled loops of the strategies' lifts: footprint overlaps, the cone lift, the point lift.

:func:`footprint_pairs` (behind :func:`otsil.raster.footprint_overlaps`):
each face's bounding-box pixels are visited once; the area of the triangle
inside a unit square is integrated in closed form along its three edges
(Green's theorem), so no polygon is clipped. :func:`cone_weights`,
:func:`cone_pool` and :func:`cone_spread`: the cone lift of
``Pixels(footprint="cone")`` (Eq. 10) and its adjoint applied straight from
the (sample, face, area) triples, with no sparse matrix built.
:func:`point_pool` and :func:`point_spread`: the lift of the vertex and
centroid strategies (Eq. 12, 14) and its adjoint, each sample's vector
backprojected by its own Jacobian and added to its vertices;
:func:`project_points`: the points' pixel positions, depths and Jacobians
in one pass (behind :meth:`otsil.Camera.project_jacobian`). Loaded on
first use, so that ``import otsil`` and the CLI's ``--help`` do not load numba.
"""

from __future__ import annotations

from pathlib import Path

from otsil.ot._numba_cache import ensure_cache_dir

ensure_cache_dir(Path(__file__).parent)  # before numba reads its configuration

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

__all__ = [
    "MIN_OVERLAP",
    "cone_pool",
    "cone_spread",
    "cone_weights",
    "footprint_pairs",
    "point_pool",
    "point_spread",
    "project_points",
    "square_overlap",
]

#: Overlaps below this many square pixels are rounding noise of an edge along a pixel side.
MIN_OVERLAP = 1e-10


@njit(cache=True, nogil=True)
def footprint_pairs(uv, faces, live, h, w):
    """Every (pixel, face, area) overlap above ``MIN_OVERLAP``, as three arrays.

    Face f's candidates are the ``live`` pixels (a flat (H·W,) bool array) of
    its bounding box, clipped to the image: columns j with ``[j, j + 1]``
    meeting the face's x range, likewise rows. A face inside one pixel
    overlaps it by its whole area (most faces of a dense mesh at a coarse
    render); the others go through :func:`square_overlap`. One pass counts
    the candidates, the second fills them.
    """
    n_f = faces.shape[0]
    box = np.empty((n_f, 4), dtype=np.int64)  # c0, c1 (exclusive), r0, r1 (exclusive)
    bound = 0
    for f in range(n_f):
        x0 = min(uv[faces[f, 0], 0], uv[faces[f, 1], 0], uv[faces[f, 2], 0])
        x1 = max(uv[faces[f, 0], 0], uv[faces[f, 1], 0], uv[faces[f, 2], 0])
        y0 = min(uv[faces[f, 0], 1], uv[faces[f, 1], 1], uv[faces[f, 2], 1])
        y1 = max(uv[faces[f, 0], 1], uv[faces[f, 1], 1], uv[faces[f, 2], 1])
        box[f, 0] = min(max(np.floor(x0), 0.0), w)
        box[f, 1] = min(max(np.ceil(x1), 0.0), w)
        box[f, 2] = min(max(np.floor(y0), 0.0), h)
        box[f, 3] = min(max(np.ceil(y1), 0.0), h)
        bound += max(box[f, 1] - box[f, 0], 0) * max(box[f, 3] - box[f, 2], 0)
    pixel = np.empty(bound, dtype=np.int64)
    face = np.empty(bound, dtype=np.int64)
    area = np.empty(bound)
    k = 0
    for f in range(n_f):
        ax, ay = uv[faces[f, 0], 0], uv[faces[f, 0], 1]
        bx, by = uv[faces[f, 1], 0], uv[faces[f, 1], 1]
        cx, cy = uv[faces[f, 2], 0], uv[faces[f, 2], 1]
        a2 = abs((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
        if a2 == 0.0:
            continue
        c0, c1, r0, r1 = box[f, 0], box[f, 1], box[f, 2], box[f, 3]
        single = c1 - c0 == 1 and r1 - r0 == 1
        for i in range(r0, r1):
            for j in range(c0, c1):
                p = i * w + j
                if not live[p]:
                    continue
                a = 0.5 * a2 if single else square_overlap(ax, ay, bx, by, cx, cy, j, i)
                if a > MIN_OVERLAP:  # not rounding noise of an edge along the square's side
                    pixel[k], face[k], area[k] = p, f, a
                    k += 1
    return pixel[:k].copy(), face[:k].copy(), area[:k].copy()


@njit(cache=True, nogil=True)
def square_overlap(ax, ay, bx, by, cx, cy, col, row):
    """Area of triangle abc inside the unit square ``[col, col+1] × [row, row+1]``.

    Green's theorem with ``F = (clamp(x, col, col + 1) − col) · 1[row ≤ y ≤ row + 1]``,
    whose ``∂F/∂x`` is the square's indicator: the area is ``|∮ F dy|`` over
    the triangle's boundary, a sum over its three edges.
    """
    return abs(
        edge_integral(ax, ay, bx, by, col, row)
        + edge_integral(bx, by, cx, cy, col, row)
        + edge_integral(cx, cy, ax, ay, col, row)
    )


@njit(cache=True, nogil=True)
def edge_integral(xa, ya, xb, yb, col, row):
    """``∫ F dy`` along the edge a → b (see :func:`square_overlap`).

    Along the edge ``x`` is affine in ``y``; on its part inside the row the
    integral is the height covered times the mean of ``clamp(u, 0, 1)`` for
    ``u = x − col`` uniform between its two end values — closed form.
    """
    dy = yb - ya
    lo = max(min(ya, yb), row)
    hi = min(max(ya, yb), row + 1.0)
    if dy == 0.0 or hi <= lo:
        return 0.0
    slope = (xb - xa) / dy
    u0 = (xa - col) + (lo - ya) * slope
    u1 = (xa - col) + (hi - ya) * slope
    a, b = min(u0, u1), max(u0, u1)
    m0, m1 = min(max(a, 0.0), 1.0), min(max(b, 0.0), 1.0)
    if b - a > 1e-9:
        # ∫ clamp(u, 0, 1) du over [a, b]: the part in [0, 1], plus 1 per unit above 1
        mean = (0.5 * (m1 - m0) * (m0 + m1) + max(b - max(a, 1.0), 0.0)) / (b - a)
    else:  # u constant along the part: its clamp
        mean = min(max(0.5 * (a + b), 0.0), 1.0)
    return (hi - lo) * mean if dy > 0 else -(hi - lo) * mean


@njit(cache=True, nogil=True)
def cone_weights(face, area, faces, n_vertices, face_mean, all_faces):
    """Each fragment's weight and each vertex's 1 / (faces it averages over), for Eq. 10.

    Parameters
    ----------
    face, area : ndarray, shape (K,)
        Each (pixel, face) overlap's face and area.
    faces : ndarray, shape (F, 3)
        The mesh's faces.
    n_vertices : int
    face_mean : bool
        True: a fragment weighs ``area / (its face's total area)`` (a face
        takes the mean over its cone); False: ``area`` (a face sums).
    all_faces : bool
        True: a vertex divides by its number of faces |T|; False: by its
        number of faces that received any fragment.

    Returns
    -------
    weight : ndarray, shape (K,)
    inv_count : ndarray, shape (V,)
        Zero at a vertex with nothing to divide by (it receives nothing).
    """
    n_f = faces.shape[0]
    total = np.zeros(n_f)
    for k in range(face.size):
        total[face[k]] += area[k]
    weight = np.empty(face.size)
    for k in range(face.size):
        weight[k] = area[k] / total[face[k]] if face_mean else area[k]
    count = np.zeros(n_vertices)
    for f in range(n_f):
        if all_faces or total[f] > 0.0:
            for c in range(3):
                count[faces[f, c]] += 1.0
    inv_count = np.zeros(n_vertices)
    for v in range(n_vertices):
        if count[v] > 0.0:
            inv_count[v] = 1.0 / count[v]
    return weight, inv_count


@njit(cache=True, nogil=True)
def cone_pool(sample, face, weight, faces, inv_count, jac, pinv, x):
    """The cone lift: per-pixel image vectors ``x`` (N, 2) to vertex velocities (V, 3).

    Each fragment adds ``weight · x[sample]`` to its face's three corners;
    each vertex scales its sum by ``inv_count`` and backprojects it with its
    own projection Jacobian ``jac`` (V, 2, 3): ``J⁺ = Jᵀ (J Jᵀ)⁻¹`` when
    ``pinv``, else ``Jᵀ`` (:func:`otsil.camera.backprojection_matrices`).
    """
    n_v = inv_count.size
    acc = np.zeros((n_v, 2))
    for k in range(sample.size):
        s, w = sample[k], weight[k]
        x0, x1 = w * x[s, 0], w * x[s, 1]
        for c in range(3):
            v = faces[face[k], c]
            acc[v, 0] += x0
            acc[v, 1] += x1
    out = np.zeros((n_v, 3))
    for v in range(n_v):
        if inv_count[v] == 0.0:
            continue  # no fragment reaches v
        w0, w1 = _image_weights(jac, v, pinv, inv_count[v] * acc[v, 0], inv_count[v] * acc[v, 1])
        for i in range(3):
            out[v, i] = jac[v, 0, i] * w0 + jac[v, 1, i] * w1
    return out


@njit(cache=True, nogil=True)
def cone_spread(sample, face, weight, faces, inv_count, jac, pinv, y, n_samples):
    """The adjoint of :func:`cone_pool`: vertex vectors ``y`` (V, 3) to pixels (N, 2)."""
    n_v = inv_count.size
    t = np.zeros((n_v, 2))
    for v in range(n_v):
        if inv_count[v] == 0.0:
            continue
        # (J⁺)ᵀ y = (J Jᵀ)⁻¹ J y: the symmetric 2×2 factor after J
        u0 = jac[v, 0, 0] * y[v, 0] + jac[v, 0, 1] * y[v, 1] + jac[v, 0, 2] * y[v, 2]
        u1 = jac[v, 1, 0] * y[v, 0] + jac[v, 1, 1] * y[v, 1] + jac[v, 1, 2] * y[v, 2]
        w0, w1 = _image_weights(jac, v, pinv, u0, u1)
        t[v, 0], t[v, 1] = inv_count[v] * w0, inv_count[v] * w1
    out = np.zeros((n_samples, 2))
    for k in range(sample.size):
        s, w = sample[k], weight[k]
        for c in range(3):
            v = faces[face[k], c]
            out[s, 0] += w * t[v, 0]
            out[s, 1] += w * t[v, 1]
    return out


@njit(cache=True, nogil=True)
def _image_weights(jac, v, pinv, u0, u1):
    """``(J Jᵀ)⁻¹ u`` at vertex v when ``pinv`` (``J⁺ u = Jᵀ`` of it), else ``u``."""
    if not pinv:
        return u0, u1
    a = jac[v, 0, 0] ** 2 + jac[v, 0, 1] ** 2 + jac[v, 0, 2] ** 2
    b = jac[v, 0, 0] * jac[v, 1, 0] + jac[v, 0, 1] * jac[v, 1, 1] + jac[v, 0, 2] * jac[v, 1, 2]
    d = jac[v, 1, 0] ** 2 + jac[v, 1, 1] ** 2 + jac[v, 1, 2] ** 2
    det = a * d - b * b
    return (d * u0 - b * u1) / det, (a * u1 - b * u0) / det


@njit(cache=True, nogil=True)
def point_pool(jac, pinv, corners, weight, x, n_vertices):
    """Per-sample image vectors ``x`` (N, 2) to vertex velocities (V, 3).

    Sample i's vector is backprojected at the sample with its own projection
    Jacobian ``jac[i]`` (2, 3) — ``J⁺ = Jᵀ (J Jᵀ)⁻¹`` when ``pinv``, else ``Jᵀ``
    (:func:`otsil.camera.backprojection_matrices`) — and added to the vertices
    ``corners[i]`` (G per sample) with the weights ``weight[i]``.
    """
    out = np.zeros((n_vertices, 3))
    for i in range(x.shape[0]):
        w0, w1 = _image_weights(jac, i, pinv, x[i, 0], x[i, 1])
        b0 = jac[i, 0, 0] * w0 + jac[i, 1, 0] * w1
        b1 = jac[i, 0, 1] * w0 + jac[i, 1, 1] * w1
        b2 = jac[i, 0, 2] * w0 + jac[i, 1, 2] * w1
        for c in range(corners.shape[1]):
            v, s = corners[i, c], weight[i, c]
            out[v, 0] += s * b0
            out[v, 1] += s * b1
            out[v, 2] += s * b2
    return out


@njit(cache=True, nogil=True)
def point_spread(jac, pinv, corners, weight, y):
    """The adjoint of :func:`point_pool`: vertex vectors ``y`` (V, 3) to samples (N, 2)."""
    n = jac.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        t0, t1, t2 = 0.0, 0.0, 0.0
        for c in range(corners.shape[1]):
            v, s = corners[i, c], weight[i, c]
            t0 += s * y[v, 0]
            t1 += s * y[v, 1]
            t2 += s * y[v, 2]
        # (J⁺)ᵀ t = (J Jᵀ)⁻¹ J t: the symmetric 2×2 factor after J
        u0 = jac[i, 0, 0] * t0 + jac[i, 0, 1] * t1 + jac[i, 0, 2] * t2
        u1 = jac[i, 1, 0] * t0 + jac[i, 1, 1] * t1 + jac[i, 1, 2] * t2
        out[i, 0], out[i, 1] = _image_weights(jac, i, pinv, u0, u1)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def project_points(points, eye, rotation, focal, cx, cy, orthographic, uv, depth, jac):
    """Pixel positions ``uv`` (N, 2), depths (N,) and Jacobians (N, 2, 3), written in place.

    The operations of :meth:`otsil.Camera.project` and
    :meth:`otsil.Camera.jacobian` in their order, so the values are theirs
    bit for bit; one pass instead of a dozen (N, 3) temporaries. A depth of
    zero gives infinities (the caller checks the depths).
    """
    r = rotation
    for i in range(points.shape[0]):
        d0 = points[i, 0] - eye[0]
        d1 = points[i, 1] - eye[1]
        d2 = points[i, 2] - eye[2]
        x = d0 * r[0, 0] + d1 * r[0, 1] + d2 * r[0, 2]
        y = d0 * r[1, 0] + d1 * r[1, 1] + d2 * r[1, 2]
        z = d0 * r[2, 0] + d1 * r[2, 1] + d2 * r[2, 2]
        depth[i] = z
        if orthographic:
            uv[i, 0] = focal * x + cx
            uv[i, 1] = focal * y + cy
            for k in range(3):
                jac[i, 0, k] = focal * r[0, k]
                jac[i, 1, k] = focal * r[1, k]
        else:
            uv[i, 0] = focal * x / z + cx
            uv[i, 1] = focal * y / z + cy
            inv_z = 1.0 / z
            a = focal * inv_z
            xz = x * inv_z
            yz = y * inv_z
            for k in range(3):
                jac[i, 0, k] = a * (r[0, k] - xz * r[2, k])
                jac[i, 1, k] = a * (r[1, k] - yz * r[2, k])
