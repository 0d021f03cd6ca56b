"""Structural measures of a deformed mesh against its start, and silhouette jaggedness.

The paper (§4.1, Fig. 4) says the differentiable-rasterization baseline
"collapses non-overlapping regions ... into thin, self-intersecting geometry"
while the transport strategies keep the shape coherent. These measures make
that claim checkable on a final mesh that shares its faces with the start:

- **collapsed share**: the share of faces whose area fell below 10% of its
  start area (a collapsed limb is many such faces);
- **edge-length ratios** final/start, as percentiles 5, 50, 95 (a crushed
  region shows as a low 5th percentile, stretching as a high 95th);
- **self-intersections**: the number of pairs of faces that share no vertex
  and intersect (a grid broad phase, then an exact-predicate
  triangle–triangle test);
- **volume ratio**: enclosed volume final/start by the divergence theorem.

and, for a binary silhouette, :func:`silhouette_jaggedness` (Fig. 5: the
pixel strategy without filtering "shows jagged silhouette edges").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from otsil.mesh import Mesh, edges, face_areas

__all__ = [
    "MeshQuality",
    "mesh_quality",
    "collapsed_share",
    "edge_length_ratios",
    "signed_volume",
    "is_closed",
    "intersecting_pairs",
    "count_self_intersections",
    "silhouette_jaggedness",
    "small_face_share",
    "corner_angles",
    "min_angles",
]


@dataclass(frozen=True)
class MeshQuality:
    """Structural measures of a deformed mesh relative to its start (same faces).

    Attributes
    ----------
    collapsed_share : float
        Share of faces whose area is below ``collapse_threshold`` (10%) of its
        start area. Faces that start with zero area are left out.
    edge_ratio_p5, edge_ratio_p50, edge_ratio_p95 : float
        Percentiles 5, 50, 95 of final/start edge length over the unique edges
        (edges of zero start length are left out).
    self_intersections : int
        Pairs of faces sharing no vertex that intersect in the final mesh.
    start_self_intersections : int
        The same count on the start mesh, so a count inherited from the input
        is not blamed on the deformation.
    volume_ratio : float
        Signed enclosed volume final/start (:func:`signed_volume`). Meaningful
        as "enclosed volume" only when ``closed``; see :func:`signed_volume`.
    closed : bool
        Every edge has exactly two faces (no boundary, manifold).
    """

    collapsed_share: float
    edge_ratio_p5: float
    edge_ratio_p50: float
    edge_ratio_p95: float
    self_intersections: int
    start_self_intersections: int
    volume_ratio: float
    closed: bool

    def row(self) -> dict:
        """The measures as a flat dict (for tables)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _check_pair(start: Mesh, final: Mesh) -> None:
    if not isinstance(start, Mesh) or not isinstance(final, Mesh):
        raise TypeError("start and final must be otsil.mesh.Mesh objects")
    if start.faces.shape != final.faces.shape or not np.array_equal(start.faces, final.faces):
        raise ValueError(
            "start and final meshes must share their faces (a deformed copy of the start); "
            "pass MorphResult.mesh_at(0) and MorphResult.mesh"
        )
    if start.vertices.shape != final.vertices.shape:
        raise ValueError(
            f"start and final differ in vertex count: {len(start.vertices)} vs "
            f"{len(final.vertices)}"
        )


def collapsed_share(start: Mesh, final: Mesh, threshold: float = 0.1) -> float:
    """Share of faces whose area fell below ``threshold`` times its start area.

    Parameters
    ----------
    start, final : Mesh
        The same faces at the start and at the end.
    threshold : float
        Fraction of the start area below which a face counts as collapsed.

    Returns
    -------
    float in [0, 1]

    Examples
    --------
    >>> from otsil import shapes
    >>> m = shapes.sphere(1)
    >>> collapsed_share(m, m.with_vertices(0.3 * m.vertices))  # every area x 0.09
    1.0
    """
    _check_pair(start, final)
    if not 0 < threshold < 1:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    a0 = face_areas(start.vertices, start.faces)
    a1 = face_areas(final.vertices, final.faces)
    ok = a0 > 0
    if not ok.any():
        return float("nan")
    return float(np.mean(a1[ok] < threshold * a0[ok]))


def edge_length_ratios(start: Mesh, final: Mesh) -> np.ndarray:
    """Final/start length of every unique edge with non-zero start length, shape (E,)."""
    _check_pair(start, final)
    e = edges(start.faces)
    l0 = np.linalg.norm(start.vertices[e[:, 0]] - start.vertices[e[:, 1]], axis=1)
    l1 = np.linalg.norm(final.vertices[e[:, 0]] - final.vertices[e[:, 1]], axis=1)
    ok = l0 > 0
    return l1[ok] / l0[ok]


def signed_volume(vertices: np.ndarray, faces: np.ndarray, origin=None) -> float:
    """Signed volume enclosed by a triangle mesh, by the divergence theorem.

    V = (1/6) Σ_f (a_f − o) · ((b_f − o) × (c_f − o)): the sum of the signed
    volumes of the tetrahedra joining a reference point o to every face. For a
    closed, consistently oriented mesh this is the enclosed volume (positive
    for outward normals) and does not depend on o. For an open mesh (holes,
    or separate open parts) it is the volume of the cones from
    o to the surface, which changes with o: a ratio of two such values is only
    a rough size indicator, and :class:`MeshQuality` says ``closed=False``.

    Parameters
    ----------
    vertices : ndarray (V, 3)
    faces : ndarray (F, 3) int
    origin : array-like (3,), optional
        Reference point o; defaults to the origin.

    Returns
    -------
    float

    Examples
    --------
    >>> round(signed_volume(*_unit_cube()), 12)
    1.0
    """
    v = np.asarray(vertices, dtype=np.float64)
    if origin is not None:
        v = v - np.asarray(origin, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def _unit_cube() -> tuple[np.ndarray, np.ndarray]:
    """The unit cube [0, 1]³ as 12 outward-oriented triangles (for examples and tests)."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(f, dtype=np.int64)


def is_closed(faces: np.ndarray) -> bool:
    """True when every undirected edge belongs to exactly two faces."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    n = int(f.max()) + 1
    _, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    return bool(np.all(counts == 2))


# --------------------------------------------------------------------------- one mesh alone


def small_face_share(mesh: Mesh, threshold: float = 0.1) -> float:
    """Share of faces whose area is below ``threshold`` times the median face area.

    The collapse measure for a mesh that does not share its faces with the
    start (after remeshing, :func:`collapsed_share` does not apply).

    Parameters
    ----------
    mesh : Mesh
    threshold : float
        Fraction of the median face area, in (0, 1).

    Returns
    -------
    float in [0, 1]

    Examples
    --------
    >>> from otsil import shapes
    >>> small_face_share(shapes.sphere(2))
    0.0
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be an otsil.mesh.Mesh, got {type(mesh).__name__}")
    if not 0 < threshold < 1:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    a = face_areas(mesh.vertices, mesh.faces)
    return float(np.mean(a < threshold * np.median(a)))


def corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Interior angle of every face at each of its corners, in radians, shape (F, 3).

    Column k is the angle at vertex ``faces[:, k]``; a row sums to π.
    """
    p = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    u = np.roll(p, -1, axis=1) - p  # corner k to corner k + 1
    w = np.roll(p, 1, axis=1) - p  # corner k to corner k - 1
    cross = np.linalg.norm(np.cross(u, w), axis=2)
    return np.arctan2(cross, np.einsum("fkd,fkd->fk", u, w))


def min_angles(mesh: Mesh) -> np.ndarray:
    """Smallest interior angle of every face, in degrees, shape (F,).

    60 for an equilateral triangle, 0 for a degenerate one; its distribution
    (e.g. percentiles 1, 5, 50) measures how well shaped the faces are.

    Examples
    --------
    >>> from otsil.mesh import Mesh
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> min_angles(m).round(6).tolist()
    [45.0]
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be an otsil.mesh.Mesh, got {type(mesh).__name__}")
    return np.degrees(corner_angles(mesh.vertices, mesh.faces).min(axis=1))


# --------------------------------------------------------------------------- self-intersections


def _candidate_pairs(lo: np.ndarray, hi: np.ndarray, max_entries: int) -> np.ndarray:
    """Pairs (i < j) of boxes that share a cell of a uniform grid and whose boxes overlap.

    The cell size starts at the median box extent (so a typical triangle
    touches a few cells) and doubles until the (box, cell) incidence fits in
    ``max_entries``.
    """
    n = len(lo)
    extent = np.max(hi - lo, axis=1)
    h = float(np.median(extent)) or float(np.max(extent)) or 1.0
    origin = lo.min(axis=0)
    while True:
        c0 = np.floor((lo - origin) / h).astype(np.int64)
        c1 = np.floor((hi - origin) / h).astype(np.int64)
        span = c1 - c0 + 1
        count = np.prod(span, axis=1)
        if count.sum() <= max_entries:
            break
        h *= 2.0
    # Enumerate the cells of every box: entry k of box i is cell c0_i + unravel(k, span_i).
    box = np.repeat(np.arange(n), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    sx, sy = span[box, 0], span[box, 1]
    cx = c0[box, 0] + k % sx
    cy = c0[box, 1] + (k // sx) % sy
    cz = c0[box, 2] + k // (sx * sy)
    dims = c1.max(axis=0) + 2
    cell = (cx * dims[1] + cy) * dims[2] + cz
    order = np.lexsort((box, cell))
    cell, box = cell[order], box[order]
    # All pairs inside each run of equal cells.
    starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    sizes = np.diff(np.r_[starts, len(cell)])
    run_end = np.repeat(starts + sizes, sizes)  # exclusive end of each entry's run
    partners = run_end - np.arange(len(cell)) - 1  # entries after this one in its run
    first = np.repeat(np.arange(len(cell)), partners)
    offs = np.arange(partners.sum()) - np.repeat(np.cumsum(partners) - partners, partners)
    second = first + 1 + offs
    i, j = box[first], box[second]
    keep = i != j
    key = np.unique(np.minimum(i, j)[keep] * n + np.maximum(i, j)[keep])
    i, j = key // n, key % n
    overlap = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    return np.column_stack([i[overlap], j[overlap]])


def _orient(a, b, c, d) -> np.ndarray:
    """Sign-carrying orientation determinant det[b−a, c−a, d−a] (rows of points)."""
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))


def _segments_cross(p, q, a, b, c) -> np.ndarray:
    """Segment pq passes strictly through the interior of triangle abc (non-coplanar)."""
    s_p, s_q = _orient(a, b, c, p), _orient(a, b, c, q)
    straddle = s_p * s_q < 0
    e1, e2, e3 = _orient(p, q, a, b), _orient(p, q, b, c), _orient(p, q, c, a)
    inside = ((e1 > 0) & (e2 > 0) & (e3 > 0)) | ((e1 < 0) & (e2 < 0) & (e3 < 0))
    return straddle & inside


def _triangles_intersect(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """For each row k, whether triangles t[k] (3, 3) and u[k] (3, 3) intersect.

    Two non-coplanar triangles intersect exactly when an edge of one passes
    through the other (their intersection is a segment whose ends lie on
    edges). The predicates are the signs of orientation determinants in
    float64, strict: touching contacts and coplanar overlaps count as no
    intersection (both have measure zero under generic deformations).
    """
    # Plane rejection first: all of u strictly on one side of t's plane (or vice versa).
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    su = np.stack([_orient(a, b, c, u[:, k]) for k in range(3)], axis=1)
    reject = np.all(su > 0, axis=1) | np.all(su < 0, axis=1)
    a2, b2, c2 = u[:, 0], u[:, 1], u[:, 2]
    st = np.stack([_orient(a2, b2, c2, t[:, k]) for k in range(3)], axis=1)
    reject |= np.all(st > 0, axis=1) | np.all(st < 0, axis=1)
    hit = np.zeros(len(t), dtype=bool)
    idx = np.flatnonzero(~reject)
    if idx.size == 0:
        return hit
    t, u = t[idx], u[idx]
    found = np.zeros(len(idx), dtype=bool)
    for x, y in ((t, u), (u, t)):
        for k in range(3):
            p, q = x[:, k], x[:, (k + 1) % 3]
            found |= _segments_cross(p, q, y[:, 0], y[:, 1], y[:, 2])
    hit[idx] = found
    return hit


def intersecting_pairs(
    vertices: np.ndarray, faces: np.ndarray, chunk: int = 1_000_000
) -> np.ndarray:
    """Pairs of faces that share no vertex and intersect, shape (K, 2), ``i < j``, sorted.

    Broad phase: the faces' bounding boxes are binned on a uniform grid and
    only pairs sharing a cell with overlapping boxes are tested. Narrow phase:
    a vectorised triangle–triangle test on float64 orientation determinants
    (see ``_triangles_intersect``). Faces sharing a vertex are never counted:
    neighbours always touch, and a fold across a shared vertex shows up in
    the collapsed-share and edge-ratio measures instead.

    Parameters
    ----------
    vertices : ndarray (V, 3)
    faces : ndarray (F, 3) int
    chunk : int
        Candidate pairs tested at once (bounds memory).

    Returns
    -------
    ndarray (K, 2) int64

    Examples
    --------
    >>> v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0],
    ...               [0.5, 0.5, -1], [0.5, 0.5, 1], [3, 3, 0]], float)
    >>> intersecting_pairs(v, np.array([[0, 1, 2], [3, 4, 5]])).tolist()
    [[0, 1]]
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError("vertices must be (V, 3) and faces (F, 3)")
    if len(f) < 2:
        return np.empty((0, 2), dtype=np.int64)
    tri = v[f]  # (F, 3, 3)
    pairs = _candidate_pairs(tri.min(axis=1), tri.max(axis=1), max_entries=max(8 * len(f), 10**6))
    fi, fj = f[pairs[:, 0]], f[pairs[:, 1]]
    shares = np.any(fi[:, :, None] == fj[:, None, :], axis=(1, 2))
    pairs = pairs[~shares]
    hits = [
        pairs[s : s + chunk][_triangles_intersect(tri[pairs[s : s + chunk, 0]],
                                                  tri[pairs[s : s + chunk, 1]])]
        for s in range(0, len(pairs), chunk)
    ]  # fmt: skip
    out = np.concatenate(hits) if hits else np.empty((0, 2), dtype=np.int64)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def count_self_intersections(mesh: Mesh) -> int:
    """Number of face pairs of ``mesh`` that share no vertex and intersect."""
    return int(len(intersecting_pairs(mesh.vertices, mesh.faces)))


# --------------------------------------------------------------------------- the summary


def mesh_quality(
    start: Mesh,
    final: Mesh,
    collapse_threshold: float = 0.1,
    start_self_intersections: int | None = None,
) -> MeshQuality:
    """All structural measures of ``final`` against ``start`` (same faces).

    Parameters
    ----------
    start, final : Mesh
        The mesh before and after a deformation (``result.mesh_at(0)``,
        ``result.mesh`` of a :class:`otsil.morph.MorphResult`).
    collapse_threshold : float
        Area fraction below which a face counts as collapsed.
    start_self_intersections : int, optional
        The start mesh's count, if already known (it is computed otherwise);
        saves the work when measuring many meshes against one start.

    Returns
    -------
    MeshQuality

    Examples
    --------
    >>> from otsil import shapes
    >>> m = shapes.sphere(2)
    >>> q = mesh_quality(m, m.with_vertices(2 * m.vertices))
    >>> q.collapsed_share, round(q.edge_ratio_p50, 6), round(q.volume_ratio, 6), q.closed
    (0.0, 2.0, 8.0, True)
    """
    _check_pair(start, final)
    ratios = edge_length_ratios(start, final)
    p5, p50, p95 = np.percentile(ratios, [5, 50, 95]) if ratios.size else (np.nan,) * 3
    origin = start.vertices.mean(axis=0)  # one reference point for both (matters if open)
    v0 = signed_volume(start.vertices, start.faces, origin)
    v1 = signed_volume(final.vertices, final.faces, origin)
    return MeshQuality(
        collapsed_share=collapsed_share(start, final, collapse_threshold),
        edge_ratio_p5=float(p5),
        edge_ratio_p50=float(p50),
        edge_ratio_p95=float(p95),
        self_intersections=count_self_intersections(final),
        start_self_intersections=(
            count_self_intersections(start)
            if start_self_intersections is None
            else int(start_self_intersections)
        ),
        volume_ratio=float(v1 / v0) if v0 != 0 else float("nan"),
        closed=is_closed(start.faces),
    )


# --------------------------------------------------------------------------- silhouettes


def silhouette_jaggedness(mask, sigma: float = 2.0) -> float:
    """How much longer a silhouette's outline is than its smoothed outline, minus one.

    J = L(mask) / L(G_σ * mask) − 1, where L is the total length of the
    iso-0.5 contours (``skimage.measure.find_contours``, marching squares on
    the zero-padded mask) and G_σ * mask the mask blurred by a Gaussian of
    ``sigma`` pixels. Staircase noise and spikes at scales below σ add length
    to the raw outline that the blurred one does not have, so J grows with
    jaggedness; a clean, smooth outline gives J of a few percent (marching
    squares' 45° corner cuts on a digitised curve). J depends on σ and on the
    resolution: compare masks of one size with one σ.

    Parameters
    ----------
    mask : ndarray (H, W) bool
    sigma : float
        Smoothing scale in pixels.

    Returns
    -------
    float (NaN for an empty mask)

    Examples
    --------
    >>> yy, xx = np.mgrid[:128, :128]
    >>> disc = (xx - 64) ** 2 + (yy - 64) ** 2 < 40 ** 2
    >>> 0 <= silhouette_jaggedness(disc) < 0.1
    True
    """
    from scipy.ndimage import gaussian_filter
    from skimage.measure import find_contours

    from otsil.metrics import check_mask

    m = check_mask(mask, "mask")
    if sigma <= 0:
        raise ValueError(f"sigma must be positive (pixels), got {sigma}")
    if not m.any():
        return float("nan")
    pad = int(np.ceil(4 * sigma)) + 1
    m = np.pad(m, pad).astype(np.float64)

    def length(img: np.ndarray) -> float:
        return float(
            sum(np.linalg.norm(np.diff(c, axis=0), axis=1).sum() for c in find_contours(img, 0.5))
        )

    smooth = length(gaussian_filter(m, sigma))
    return length(m) / smooth - 1.0 if smooth > 0 else float("nan")
