"""Scanline rasterization of triangle meshes into exact binary silhouettes.

Coverage rule
-------------
Pixel (row ``i``, column ``j``) has its centre at ``c = (j + 0.5, i + 0.5)``
(x right, y down). A triangle covers the pixel when ``c + (δ, δ²)`` lies in
the triangle's interior for every small enough ``δ > 0``. For a centre off
the triangle's boundary this is the ordinary inside test; for a centre on an
edge it is the *top-left fill rule*: the centre belongs to the triangle that
lies to its right (larger x) or, for a horizontal edge, below it (larger y).
Because every centre is decided as if it were a generic nearby point, a
closed mesh covers each centre an even number of times, triangles sharing an
edge or a vertex never both claim a centre on it, and a planar tiling covers
each interior centre exactly once. Both orientations rasterize; triangles of
zero area cover nothing.

Exactness
---------
Each (triangle, row) pair gets a span of columns from the intersections of
the row with the triangle's edge lines, computed in floating point with an
a-priori error bound ``tol`` (about 12 ε times the largest coordinate of the
face plus the image size; 64 ε is used). Columns farther than ``tol`` inside
both span ends are inside for certain; the (at most one) column within
``tol`` of each end is decided by exact edge-function signs: a
floating-point filter with Shewchuk's error bound, then exact arithmetic
when the filter is unsure (the float evaluation itself for coordinates on a
1/1024-pixel grid, Python fractions otherwise). The inside set of a row is an
interval, so the two end tests settle the whole span. Faces whose bounding
box holds a single pixel centre take that one exact test; spans whose bound
exceeds a quarter pixel (a corner more than ~10¹³ pixels away) are tested
column by column. The fraction fallback runs in Python, one point at a time:
inputs with very many centres exactly on edges at non-dyadic coordinates
are slow, never wrong.

Depth is the camera depth ``z`` of the face's plane at the pixel centre: for a
perspective camera ``1/z`` is affine in screen position and is interpolated,
for an orthographic one ``z`` itself. The front-most face of a pixel has the
smallest depth; exact ties go to the smallest face index. Depth is
floating-point: on a sliver its error grows like ε·(depth range)·(length /
width), about 1e-9 of the depth range for a face 10 pixels long and 1e-6
pixel wide; a sliver whose float area rounds to zero (while its exact
area does not) gets the constant depth of its first corner.

Mask only
---------
:func:`rasterize_mask` returns the same mask with no depths, face ids or
fragments, from the same exact spans counted by running sums along the rows.
On faces forming a closed, consistently oriented surface
(:func:`mask_topology`; self-intersections allowed) it counts the faces of
one screen orientation only — every covered centre is covered by both
orientations, the projection's degree being zero — and on a 2-manifold
scans just the contour edges between the two orientations, as winding
numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from otsil.camera import Camera
from otsil.mesh import Mesh

if TYPE_CHECKING:  # scipy.sparse is imported where used, so the CLI starts without it
    import scipy.sparse as sp

__all__ = [
    "Footprints",
    "Fragments",
    "MaskTopology",
    "Raster",
    "footprint_overlaps",
    "is_closed_oriented",
    "mask_topology",
    "rasterize",
    "rasterize_mask",
    "rasterize_mask_screen",
    "rasterize_screen",
]

_EPS = 2.0**-53
# Shewchuk's bound for the floating-point 2D orientation determinant.
_CCW_ERRBOUND = (3.0 + 16.0 * _EPS) * _EPS
# Relative error bound on a row/edge-line intersection (about 12 ε are needed).
_SPAN_TOL = 64.0 * _EPS
# Coordinates on this dyadic grid and below _GRID_LIMIT in size give exact
# floating-point orientation determinants (26-bit differences, 52-bit products).
_GRID = 1024.0
_GRID_LIMIT = 2.0**24
# Spans whose error bound reaches this many pixels are tested column by column.
_WIDE_TOL = 0.25


@dataclass(frozen=True, eq=False)
class Fragments:
    """Every (pixel centre, face) pair where the face's projection covers the centre.

    Front and back faces alike (a pixel's "visual cone"). Pairs are ordered
    by face, then by pixel.

    Attributes
    ----------
    pixel : ndarray, shape (K,)
        Flat pixel index ``i * W + j``, int64.
    face : ndarray, shape (K,)
        Face index, int64.
    depth : ndarray, shape (K,)
        Camera depth of the face's plane at the pixel centre, float64.
    shape : (H, W)
        Image size.
    n_faces : int
        Number of faces of the rasterized mesh.
    """

    pixel: np.ndarray
    face: np.ndarray
    depth: np.ndarray
    shape: tuple[int, int]
    n_faces: int

    def incidence(self) -> sp.csr_matrix:
        """The (H·W, F) pixel-by-face 0/1 matrix, float64.

        Row ``p`` holds a one for every face covering the centre of flat
        pixel ``p``; ``incidence().T @ v`` sums per-pixel values ``v`` into
        the faces of each pixel's visual cone.
        """
        import scipy.sparse as sp

        h, w = self.shape
        ones = np.ones(self.pixel.size)
        shape = (h * w, self.n_faces)
        if np.any(np.diff(self.face) < 0):  # not built by rasterize: no face order to use
            return sp.csr_matrix((ones, (self.pixel, self.face)), shape=shape)
        counts = np.bincount(self.face, minlength=self.n_faces)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        return sp.csc_matrix((ones, self.pixel, indptr), shape=shape).tocsr()


@dataclass(frozen=True, eq=False)
class Raster:
    """A rendered silhouette.

    Attributes
    ----------
    mask : ndarray, shape (H, W)
        True where some face covers the pixel centre.
    face_id : ndarray, shape (H, W)
        Front-most face (smallest depth, then smallest index); -1 on background.
    depth : ndarray, shape (H, W)
        Camera depth of the front-most face at the pixel centre; ``inf`` on background.
    fragments : Fragments or None
        All covering (pixel, face) pairs, when asked for.
    """

    mask: np.ndarray
    face_id: np.ndarray
    depth: np.ndarray
    fragments: Fragments | None


def rasterize(mesh: Mesh, camera: Camera, *, fragments: bool = False) -> Raster:
    """Render the silhouette, front-most faces and depth of a mesh.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera
        Perspective or orthographic; its resolution sets the image size.
    fragments : bool
        Also return every covering (pixel, face) pair, back faces included.

    Returns
    -------
    Raster

    Raises
    ------
    ValueError
        If a vertex lies at or behind a perspective camera (from :meth:`Camera.project`).

    Examples
    --------
    >>> from otsil import Camera, Mesh
    >>> tri = Mesh([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> r = rasterize(tri, Camera.look_at((0, 0, 3), resolution=32))
    >>> bool(r.mask[16, 16]), int(r.face_id[16, 16]), round(float(r.depth[16, 16]), 6)
    (True, 0, 3.0)
    """
    uv, depth, shape, perspective = screen_input(mesh, camera)
    return rasterize_screen(
        uv, depth, mesh.faces, shape, perspective=perspective, fragments=fragments
    )


def screen_input(mesh: Mesh, camera: Camera):
    """Check the pair and project: ``(uv, depth, (H, W), perspective)`` for screen passes."""
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be an otsil.Mesh, got {type(mesh).__name__}")
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be an otsil.Camera, got {type(camera).__name__}")
    uv, depth = camera.project(mesh.vertices)
    return uv, depth, (camera.height, camera.width), not camera.orthographic


def rasterize_screen(
    uv,
    depth,
    faces,
    shape: tuple[int, int],
    *,
    perspective: bool = True,
    fragments: bool = False,
) -> Raster:
    """Rasterize triangles given by projected vertex positions and depths.

    Parameters
    ----------
    uv : array_like, shape (V, 2)
        Vertex positions in pixels (x right, y down, centres at half-integers).
    depth : array_like, shape (V,)
        Vertex camera depths; positive when ``perspective``.
    faces : array_like, shape (F, 3)
        Vertex indices per triangle, either orientation.
    shape : (H, W)
        Image size in pixels.
    perspective : bool
        Interpolate ``1/depth`` (perspective) or ``depth`` (orthographic)
        affinely in screen space.
    fragments : bool
        Also return every covering (pixel, face) pair.

    Returns
    -------
    Raster

    Examples
    --------
    A square on pixel centres split along its diagonal: the top-left rule
    gives each of the 4 × 4 centres it owns to exactly one triangle.

    >>> uv = [[0.5, 0.5], [4.5, 0.5], [4.5, 4.5], [0.5, 4.5]]
    >>> r = rasterize_screen(uv, [1.0] * 4, [[0, 1, 2], [0, 2, 3]], (6, 6), fragments=True)
    >>> int(r.mask.sum()), r.fragments.pixel.size
    (16, 16)
    """
    uv, depth, faces, h, w = _check_screen_input(uv, depth, faces, shape, perspective)
    n_faces = len(faces)
    keep, x3, y3, s, (r0, r1, c0, c1), bbox = _face_setup(uv, faces, h, w)
    z3 = depth[_cols(faces.T, keep)]
    wv = 1.0 / z3 if perspective else z3  # affine in screen position on each face

    # Faces whose bounding box holds a single pixel centre (most faces at low
    # resolution) take one exact test; the others are scanned row by row.
    one = (r0 == r1) & (c0 == c1)
    a = np.flatnonzero(one)
    a = a[_inside_exact(_cols(x3, a), _cols(y3, a), s[a], c0[a] + 0.5, r0[a] + 0.5)]
    wa, ga, gb = _plane_gradient(_cols(x3, a), _cols(y3, a), _cols(wv, a))
    a_w = wa + ga * (c0[a] + 0.5 - x3[0, a]) + gb * (r0[a] + 0.5 - y3[0, a])
    b = np.flatnonzero(~one)
    b_pixel, b_local, b_w = _span_fragments(
        _cols(x3, b), _cols(y3, b), _cols(wv, b), s[b], r0[b], r1[b], *(t[b] for t in bbox), h, w
    )
    f_pixel = np.concatenate([r0[a] * w + c0[a], b_pixel])
    f_face = np.concatenate([keep[a], keep[b][b_local]])
    f_w = np.concatenate([a_w, b_w])
    bad = np.flatnonzero(~np.isfinite(f_w))
    if bad.size:  # overflow on a sliver far thinner than a pixel: use its mean corner value
        f_w[bad] = (1.0 / depth if perspective else depth)[faces[f_face[bad]]].mean(axis=1)

    # Front-most: smallest depth, i.e. largest 1/z; ties to the smallest face.
    key = -f_w if perspective else f_w
    kbuf = np.full(h * w, np.inf)
    np.minimum.at(kbuf, f_pixel, key)
    win = key == kbuf[f_pixel]
    fbuf = np.full(h * w, n_faces, dtype=np.int64)
    np.minimum.at(fbuf, f_pixel[win], f_face[win])
    covered = fbuf < n_faces
    face_id = np.where(covered, fbuf, -1).reshape(h, w)
    zbuf = np.full(h * w, np.inf)
    zbuf[covered] = -1.0 / kbuf[covered] if perspective else kbuf[covered]

    frag = None
    if fragments:
        # Two runs, each ordered by face then pixel: a stable sort merges them.
        order = np.argsort(f_face, kind="stable")
        f_pixel, f_face, f_w = f_pixel[order], f_face[order], f_w[order]
        f_depth = 1.0 / f_w if perspective else f_w
        frag = Fragments(f_pixel, f_face, f_depth, (h, w), n_faces)
    return Raster(covered.reshape(h, w), face_id, zbuf.reshape(h, w), frag)


@dataclass(frozen=True, eq=False)
class Footprints:
    """Every (pixel square, face) pair whose interiors overlap, with the overlap's area.

    The pixel footprint of row ``i``, column ``j`` is the closed square
    ``[j, j + 1] × [i, i + 1]``; a face's projection, either orientation,
    overlaps it when the intersection has positive area. Pairs are ordered
    by face, then by pixel.

    Attributes
    ----------
    pixel, face : ndarray, shape (K,)
        Flat pixel index ``i * W + j`` and face index, int64.
    area : ndarray, shape (K,)
        Area of the intersection in square pixels, float64 (a square inside
        a face has area 1; the areas of one face sum to its projected area
        when all its pixels are listed).
    shape : (H, W)
    n_faces : int
    """

    pixel: np.ndarray
    face: np.ndarray
    area: np.ndarray
    shape: tuple[int, int]
    n_faces: int


def footprint_overlaps(uv, faces, shape: tuple[int, int], *, pixels=None) -> Footprints:
    """The overlap of each face's projection with each pixel's square footprint.

    The area is integrated in closed form along the triangle's edges
    (Green's theorem, :func:`otsil._raster_loops.square_overlap`; a compiled loop over the
    pixels of each face's bounding box) in floating point: not exact
    like :func:`rasterize_screen`'s coverage, and a pair whose float area is
    below 1e-10 square pixels — rounding noise of an edge along a pixel
    side — is left out. This is a pixel's visual *cone* (its whole square),
    where :class:`Fragments` samples the ray through the pixel centre.

    Parameters
    ----------
    uv, faces, shape
        As for :func:`rasterize_mask_screen`.
    pixels : array_like of bool, shape (H, W), optional
        Only these pixels are listed (e.g. the silhouette); all when None.

    Returns
    -------
    Footprints

    Examples
    --------
    A right triangle of legs 2 from a pixel corner covers one pixel fully
    and half of two others:

    >>> fp = footprint_overlaps([[1, 1], [3, 1], [1, 3]], [[0, 1, 2]], (4, 4))
    >>> fp.pixel.tolist(), fp.area.round(6).tolist()
    ([5, 6, 9], [1.0, 0.5, 0.5])
    """
    uv, _, faces, h, w = _check_screen_input(uv, None, faces, shape, False)
    if pixels is not None:
        pixels = np.asarray(pixels, dtype=bool)
        if pixels.shape != (h, w):
            raise ValueError(f"pixels must be a bool mask of shape {(h, w)}, got {pixels.shape}")
    live = np.ones(h * w, dtype=bool) if pixels is None else pixels.ravel()
    from otsil._raster_loops import footprint_pairs  # numba: loaded on first use

    uv = np.ascontiguousarray(uv, dtype=np.float64)
    pixel, face, area = footprint_pairs(uv, np.ascontiguousarray(faces, np.int64), live, h, w)
    return Footprints(pixel, face, area, (h, w), len(faces))


@dataclass(frozen=True, eq=False)
class MaskTopology:
    """What :func:`rasterize_mask` may assume about a face array; see :func:`mask_topology`.

    Attributes
    ----------
    kind : {"manifold", "closed", "open"}
        ``"manifold"``: a closed, consistently oriented 2-manifold (every
        directed edge a→b once, its reverse b→a once, no face repeating a
        corner); the mask is scanned from the contour edges alone.
        ``"closed"``: the directed edges cancel (:func:`is_closed_oriented`)
        but some edge has more than two faces or a face repeats a corner;
        the faces of one screen orientation are rasterized.
        ``"open"``: every face is rasterized.
    n_faces : int
        Number of faces described.
    tail, head, left, right : ndarray, shape (E,)
        ``"manifold"`` only (empty otherwise): each undirected edge, traversed
        tail → head by face ``left`` and head → tail by face ``right``.
    """

    kind: str
    n_faces: int
    tail: np.ndarray
    head: np.ndarray
    left: np.ndarray
    right: np.ndarray


def mask_topology(faces) -> MaskTopology:
    """Classify a face array for :func:`rasterize_mask` (one sort of its 3F edges).

    Build it once and pass it to every :func:`rasterize_mask` of meshes with
    these faces (the vertices may move).

    Parameters
    ----------
    faces : array_like, shape (F, 3)
        Vertex indices per triangle.

    Returns
    -------
    MaskTopology

    Examples
    --------
    >>> from otsil import shapes
    >>> mask_topology(shapes.sphere(1).faces).kind, mask_topology([[0, 1, 2]]).kind
    ('manifold', 'open')
    """
    f = _check_faces(faces)
    none = np.zeros(0, dtype=np.int64)
    if not is_closed_oriented(f):
        return MaskTopology("open", len(f), none, none, none, none)
    n = int(f.max()) + 1 if f.size else 1
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    key = tail * n + head
    order = np.argsort(key, kind="stable")
    ks = key[order]
    if f.size == 0 or np.any(tail == head) or np.any(ks[1:] == ks[:-1]):
        return MaskTopology("closed", len(f), none, none, none, none)
    # Balanced and every directed edge once: each reverse exists exactly once.
    face = np.repeat(np.arange(len(f)), 3)
    fwd = np.flatnonzero(tail < head)
    rev = order[np.searchsorted(ks, head[fwd] * n + tail[fwd])]
    return MaskTopology("manifold", len(f), tail[fwd], head[fwd], face[fwd], face[rev])


def rasterize_mask(
    mesh: Mesh, camera: Camera, *, topology: MaskTopology | None = None
) -> np.ndarray:
    """The silhouette alone: ``rasterize(mesh, camera).mask``, pixel for pixel, faster.

    No depths, face ids or fragments are computed. The number of faces
    covering each centre is a running sum along its row of +1 where a
    face's span starts and −1 after it ends.

    On a closed, consistently oriented surface only the faces of one screen
    orientation (front or back facing) count. This is exact, self-
    intersections included: the signed number of faces covering a generic
    point — the degree of the projection — is zero, being zero far away and
    unchanged across a projected edge, whose two directed copies a→b and
    b→a cancel. So a point covered by some face is covered by faces of both
    orientations, and the coverage rule decides every centre as a generic
    point (``c + (δ, δ²)``). The number of positively oriented faces around
    a point is then the winding number of their union's boundary: on a
    2-manifold (``topology.kind == "manifold"``) the running sums need only
    the row crossings of the contour edges, those between a positive face
    and a non-positive one.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera
    topology : MaskTopology, optional
        :func:`mask_topology` of ``mesh.faces``, computed when None (a sort
        of the 3F edges). Pass one built once when rasterizing the same
        faces many times; one built for other faces gives wrong masks.

    Returns
    -------
    ndarray, shape (H, W), bool

    Raises
    ------
    ValueError
        If a vertex lies at or behind a perspective camera (from
        :meth:`Camera.project`), or ``topology`` has another face count.

    Examples
    --------
    >>> from otsil import Camera, shapes
    >>> sphere, cam = shapes.sphere(), Camera.default(64)
    >>> bool((rasterize_mask(sphere, cam) == rasterize(sphere, cam).mask).all())
    True
    """
    uv, _, shape, _ = screen_input(mesh, camera)
    return rasterize_mask_screen(uv, mesh.faces, shape, topology=topology)


def rasterize_mask_screen(
    uv, faces, shape: tuple[int, int], *, topology: MaskTopology | None = None
) -> np.ndarray:
    """The coverage mask of triangles given by projected vertex positions.

    Equal to ``rasterize_screen(uv, depth, faces, shape).mask`` for any
    depths; see :func:`rasterize_mask` for ``topology``.

    Parameters
    ----------
    uv : array_like, shape (V, 2)
        Vertex positions in pixels (x right, y down, centres at half-integers).
    faces : array_like, shape (F, 3)
        Vertex indices per triangle, either orientation.
    shape : (H, W)
        Image size in pixels.
    topology : MaskTopology, optional
        :func:`mask_topology` of ``faces``; computed when None.

    Returns
    -------
    ndarray, shape (H, W), bool

    Examples
    --------
    >>> uv = [[0.5, 0.5], [4.5, 0.5], [4.5, 4.5], [0.5, 4.5]]
    >>> int(rasterize_mask_screen(uv, [[0, 1, 2], [0, 2, 3]], (6, 6)).sum())
    16
    """
    uv, _, faces, h, w = _check_screen_input(uv, None, faces, shape, False)
    if topology is None:
        topology = mask_topology(faces)
    elif not isinstance(topology, MaskTopology):
        raise TypeError(
            f"topology must be a MaskTopology from mask_topology(faces), "
            f"got {type(topology).__name__}"
        )
    if topology.n_faces != len(faces):
        raise ValueError(
            f"topology describes {topology.n_faces} faces, not {len(faces)}; "
            "build it with mask_topology(faces) for these faces"
        )
    if topology.kind == "manifold":
        mask = _contour_mask(uv, faces, topology, h, w)
        if mask is not None:
            return mask
    return _span_mask(uv, faces, h, w, cull=topology.kind != "open")


def is_closed_oriented(faces) -> bool:
    """True when the faces' directed edges cancel: each a→b has as many b→a.

    This holds for a closed, consistently oriented surface (every edge shared
    by two faces traversing it in opposite directions), self-intersecting or
    not, and for unions of such surfaces: the condition under which
    :func:`rasterize_mask` rasterizes one orientation only.

    Parameters
    ----------
    faces : array_like, shape (F, 3)
        Vertex indices per triangle.

    Returns
    -------
    bool

    Examples
    --------
    >>> is_closed_oriented([[0, 1, 2], [0, 2, 1]]), is_closed_oriented([[0, 1, 2], [0, 1, 2]])
    (True, False)
    """
    f = _check_faces(faces)
    if f.size == 0:
        return True
    n = int(f.max()) + 1
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    return bool(np.array_equal(np.sort(tail * n + head), np.sort(head * n + tail)))


def _check_faces(faces) -> np.ndarray:
    f = np.asarray(faces)
    if f.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise TypeError(f"faces must be integer vertex indices, got dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.min() < 0:
        raise ValueError("face indices must be non-negative; fix the faces array")
    return f


def _span_mask(uv, faces, h, w, cull: bool) -> np.ndarray:
    """Coverage from every (face, row) span; with ``cull``, of one orientation only."""
    _, x3, y3, s, (r0, r1, c0, c1), bbox = _face_setup(uv, faces, h, w, cull=cull)
    one = (r0 == r1) & (c0 == c1)
    a = np.flatnonzero(one)
    a = a[_inside_exact(_cols(x3, a), _cols(y3, a), s[a], c0[a] + 0.5, r0[a] + 0.5)]
    b = np.flatnonzero(~one)
    p_local, p_row, jl, jr, wide_pair, wide_col = _spans(
        _cols(x3, b), _cols(y3, b), s[b], r0[b], r1[b], *(t[b] for t in bbox), h, w
    )
    live = np.flatnonzero(jl <= jr)
    stride = w + 1  # a spare column takes the -1 of spans ending at the last column
    start = p_row[live] * stride + jl[live]
    stop = p_row[live] * stride + jr[live] + 1
    n = h * stride
    count = np.bincount(start, minlength=n) - np.bincount(stop, minlength=n)
    mask = np.cumsum(count.reshape(h, stride), axis=1)[:, :w] > 0
    flat = mask.reshape(-1)
    flat[r0[a] * w + c0[a]] = True
    flat[p_row[wide_pair] * w + wide_col] = True
    return mask


def _contour_mask(uv, faces, topo: MaskTopology, h, w) -> np.ndarray | None:
    """Coverage of a closed oriented 2-manifold from its contour edges (winding numbers).

    A centre c is decided as q = c + (δ, δ²). The ray from q to the left
    crosses edge a→b (a, b not level) when c's row lies in [min y, max y)
    and c is at or right of the edge's line; the crossings of the boundary
    of the positive faces count +1 upward, −1 downward, and their running
    sum along a row is the number of positive faces covering each centre.
    Returns None when some crossing's error bound is too wide to settle
    one column exactly (coordinates beyond about 10¹³ pixels).
    """
    x, y = uv[:, 0], uv[:, 1]
    corners = np.ascontiguousarray(faces.T)
    x3, y3 = x[corners], y[corners]
    pos = _orient_sign(x3[0], y3[0], x3[1], y3[1], x3[2], y3[2]) > 0
    pl, pr = pos[topo.left], pos[topo.right]
    e = np.flatnonzero(pl != pr)
    # The boundary of the positive faces, directed as they traverse it.
    fwd = pl[e]
    a = np.where(fwd, topo.tail[e], topo.head[e])
    b = np.where(fwd, topo.head[e], topo.tail[e])
    ax, ay, bx, by = x[a], y[a], x[b], y[b]
    up = ay > by
    keep = np.flatnonzero(ay != by)
    ax, ay, bx, by, up = ax[keep], ay[keep], bx[keep], by[keep], up[keep]
    # Top end (smaller y) first; rows whose centres lie in [top y, bottom y).
    tx, ty = np.where(up, bx, ax), np.where(up, by, ay)
    lx, ly = np.where(up, ax, bx), np.where(up, ay, by)
    r0 = _ceil_int(ty - 0.5, 0, h)
    r1 = _ceil_int(ly - 0.5, 0, h)  # exclusive
    big = np.maximum(np.maximum(np.abs(tx), np.abs(lx)), np.maximum(np.abs(ty), np.abs(ly)))
    tol = _SPAN_TOL * (big + w + h + 2.0)
    n_rows = np.maximum(r1 - r0, 0)
    live = np.flatnonzero(n_rows)
    if live.size and tol[live].max() >= _WIDE_TOL:
        return None
    n_rows = n_rows[live]
    tx, ty, lx, ly, up, r0, tol = (t[live] for t in (tx, ty, lx, ly, up, r0, tol))
    # No overflow: coordinates are below ~1e13 pixels (else tol is wide) and an
    # edge crossing a row centre (>= 0.5) is at least 2^-54 tall.
    slope = (lx - tx) / (ly - ty)
    p_edge = np.repeat(np.arange(live.size), n_rows)
    p_row = np.arange(p_edge.size) - (np.cumsum(n_rows) - n_rows - r0)[p_edge]
    yc = p_row + 0.5
    xs = tx[p_edge] + (yc - ty[p_edge]) * slope[p_edge]
    ptol = tol[p_edge]
    # First column at or right of the line; the one within tol of it is decided exactly.
    col = _ceil_int(xs - 0.5 - ptol, 0, w)
    unsure = np.flatnonzero(col + 0.5 <= xs + ptol)
    if unsure.size:
        pe = p_edge[unsure]
        o = _orient_sign(tx[pe], ty[pe], lx[pe], ly[pe], col[unsure] + 0.5, yc[unsure])
        col[unsure[o > 0]] += 1  # strictly left of a downward top→bottom line: next column
    col = np.minimum(col, w)
    if p_row.size == 0:
        return np.zeros((h, w), dtype=bool)
    # Rows sum to zero (a closed boundary): only rows and columns crossed matter.
    i0, i1 = int(p_row.min()), int(p_row.max()) + 1
    j0, j1 = int(col.min()), int(col.max())
    stride = j1 - j0 + 1
    weight = np.where(up, 1, -1)[p_edge]
    count = np.bincount((p_row - i0) * stride + (col - j0), weights=weight,
                        minlength=(i1 - i0) * stride)  # fmt: skip
    mask = np.zeros((h, w), dtype=bool)
    mask[i0:i1, j0:j1] = np.cumsum(count.reshape(i1 - i0, stride), axis=1)[:, : j1 - j0] > 0.5
    return mask


def _face_setup(uv: np.ndarray, faces: np.ndarray, h: int, w: int, cull: bool = False):
    """Per face that may cover a centre: ``(keep, x3, y3, s, (r0, r1, c0, c1), bbox)``.

    ``keep`` indexes the faces whose bounding box holds a pixel centre and
    whose exact orientation sign ``s`` is non-zero (with ``cull``, only the
    faces of the less common sign); ``x3, y3`` are their
    (3, n) corner positions, ``r0..r1, c0..c1`` the rows and columns (int64)
    of centres in their bounding boxes and ``bbox`` the boxes as
    ``[xmin, xmax, ymin, ymax]``.
    """
    corners = np.ascontiguousarray(faces.T)  # (3, F): row k holds corner k of every face
    x3 = np.ascontiguousarray(uv[:, 0])[corners]
    y3 = np.ascontiguousarray(uv[:, 1])[corners]

    # Rows and columns whose centres lie in each face's bounding box.
    ymin = np.minimum(np.minimum(y3[0], y3[1]), y3[2])
    ymax = np.maximum(np.maximum(y3[0], y3[1]), y3[2])
    xmin = np.minimum(np.minimum(x3[0], x3[1]), x3[2])
    xmax = np.maximum(np.maximum(x3[0], x3[1]), x3[2])
    r0 = np.maximum(np.ceil(ymin - 0.5), 0.0)
    r1 = np.minimum(np.floor(ymax - 0.5), h - 1.0)
    c0 = np.maximum(np.ceil(xmin - 0.5), 0.0)
    c1 = np.minimum(np.floor(xmax - 0.5), w - 1.0)
    keep = np.flatnonzero((r0 <= r1) & (c0 <= c1))
    x3, y3 = _cols(x3, keep), _cols(y3, keep)
    s = _orient_sign(x3[0], y3[0], x3[1], y3[1], x3[2], y3[2])
    if cull:
        side = 1 if 2 * np.count_nonzero(s > 0) <= np.count_nonzero(s) else -1
        live = np.flatnonzero(s == side)
    else:
        live = np.flatnonzero(s)
    keep, x3, y3, s = keep[live], _cols(x3, live), _cols(y3, live), s[live]
    rows_cols = tuple(t[keep].astype(np.int64) for t in (r0, r1, c0, c1))
    bbox = [t[keep] for t in (xmin, xmax, ymin, ymax)]
    return keep, x3, y3, s, rows_cols, bbox


def _span_fragments(x3, y3, wv, s, r0, r1, xmin, xmax, ymin, ymax, h, w):
    """Covered (pixel, face, w) of faces scanned row by row, ordered by face then pixel.

    ``x3, y3, wv`` are (3, n) corner positions and interpolated values, ``s``
    the orientation signs, ``r0..r1`` the rows of each bounding box. Returns
    flat pixel indices, face positions in ``0..n-1`` and interpolated values.
    """
    p_local, p_row, jl, jr, wide_pair, wide_col = _spans(
        x3, y3, s, r0, r1, xmin, xmax, ymin, ymax, h, w
    )
    # Interpolate w = 1/z (perspective) or z (orthographic) on each face's
    # plane at each span's first column, then along the span.
    wa, ga, gb = _plane_gradient(x3, y3, wv)
    yc = p_row + 0.5
    p_ga = ga[p_local]
    w0 = wa[p_local] + p_ga * (jl + 0.5 - x3[0, p_local]) + gb[p_local] * (yc - y3[0, p_local])
    n_cols = np.maximum(jr - jl + 1, 0)
    if wide_pair.size:
        f_pair = np.concatenate([np.repeat(np.arange(len(n_cols)), n_cols), wide_pair])
        f_col = np.concatenate([np.repeat(jl, n_cols) + _ragged_arange(n_cols), wide_col])
        order = np.argsort(f_pair, kind="stable")
        f_pair, f_col = f_pair[order], f_col[order]
        offset = f_col - jl[f_pair]
    else:
        f_pair = np.repeat(np.arange(len(n_cols)), n_cols)
        offset = np.arange(f_pair.size) - (np.cumsum(n_cols) - n_cols)[f_pair]
    f_pixel = (p_row * w + jl)[f_pair] + offset
    f_local = p_local[f_pair]
    f_w = w0[f_pair] + p_ga[f_pair] * offset
    return f_pixel, f_local, f_w


def _spans(x3, y3, s, r0, r1, xmin, xmax, ymin, ymax, h, w):
    """Exact covered column spans of the (face, row) pairs of faces scanned row by row.

    Returns ``(p_local, p_row, jl, jr, wide_pair, wide_col)``: for every
    (face, row) pair its face position in ``0..n-1`` and row, ordered by face
    then row, with the covered columns ``jl..jr`` (empty when ``jl > jr``);
    pairs whose error bound is too wide are tested column by column instead
    and their covered columns listed as (pair, column) in ``wide_pair, wide_col``.
    """
    # Edge k runs from corner k to corner k+1. Its inward normal has x part
    # s·(uy − vy): positive bounds the span from the left, negative from the
    # right, zero means horizontal.
    ux, uy = x3, y3
    vx, vy = x3[[1, 2, 0]], y3[[1, 2, 0]]
    kind = s * np.sign(uy - vy)
    # A horizontal edge with the interior above it is a bottom edge: a row
    # exactly on it is not owned (top-left rule). Elsewhere in the bounding
    # box a horizontal edge never constrains a row.
    bottom = ((kind == 0) & (s * np.sign(vx - ux) < 0)).any(axis=0)
    r1 = r1 - (bottom & (r1 + 0.5 == ymax))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        slope = np.where(kind != 0, (vx - ux) / (vy - uy), 0.0)
    # An overflowing slope belongs to an edge within 1e-300 of horizontal:
    # off its own row its line meets every other row beyond 1e280 pixels.
    slope = np.clip(slope, -1e300, 1e300)

    # Two left-bounding and two right-bounding edge slots per face (a face
    # with one bounding edge on a side repeats it).
    left, right = kind > 0, kind < 0
    slots = [
        np.where(left[0], 0, np.where(left[1], 1, 2)),
        np.where(left[2], 2, np.where(left[1], 1, 0)),
        np.where(right[0], 0, np.where(right[1], 1, 2)),
        np.where(right[2], 2, np.where(right[1], 1, 0)),
    ]
    ar = np.arange(len(s))
    # Entry (k[i], i) of a (3, n) array, as a flat index into its C-order ravel.
    flat = [k * len(s) + ar for k in slots]
    ux_flat, uy_flat = np.ravel(ux), np.ravel(uy)
    slot_x = [ux_flat[k] for k in flat]
    slot_y = [uy_flat[k] for k in flat]
    slot_m = [slope.ravel()[k] for k in flat]
    big = np.maximum(np.maximum(-xmin, xmax), np.maximum(-ymin, ymax))
    tol = _SPAN_TOL * (np.abs(big) + w + h + 2.0)

    # (face, row) pairs: the row's intersections with the four slot lines
    # bound the span of columns.
    n_rows = np.maximum(r1 - r0 + 1, 0)
    p_local = np.repeat(ar, n_rows)
    p_row = np.arange(p_local.size) - (np.cumsum(n_rows) - n_rows - r0)[p_local]
    yc = p_row + 0.5
    xs = [
        sx[p_local] + (yc - sy[p_local]) * sm[p_local]
        for sx, sy, sm in zip(slot_x, slot_y, slot_m, strict=True)
    ]
    xl = np.maximum(xs[0], xs[1])
    xr = np.minimum(xs[2], xs[3])
    ptol = tol[p_local]
    jl = _ceil_int(xl - 0.5 - ptol, 0, w)
    jr = _floor_int(xr - 0.5 + ptol, -1, w - 1)

    wide = np.flatnonzero(ptol >= _WIDE_TOL)
    wide_pair = wide_col = np.zeros(0, dtype=np.int64)
    if wide.size:
        wide_pair, wide_col = _wide_spans(wide, jl, jr, p_local, p_row, x3, y3, s)
        jr[wide] = jl[wide] - 1

    # The column within tol of each span end is decided exactly.
    for end in (0, 1):
        if end == 0:
            unsure = np.flatnonzero((jl <= jr) & (jl + 0.5 <= xl + ptol))
            col = jl[unsure]
        else:
            unsure = np.flatnonzero((jl <= jr) & (jr + 0.5 >= xr - ptol))
            col = jr[unsure]
        if unsure.size:
            fl = p_local[unsure]
            ok = _inside_exact(_cols(x3, fl), _cols(y3, fl), s[fl], col + 0.5, yc[unsure])
            out = unsure[~ok]
            if end == 0:
                jl[out] += 1
            else:
                jr[out] -= 1
    return p_local, p_row, jl, jr, wide_pair, wide_col


# -- helpers -------------------------------------------------------------------


def _check_screen_input(uv, depth, faces, shape, perspective):
    uv = np.asarray(uv, dtype=np.float64)
    faces_arr = np.asarray(faces)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (V, 2), got {uv.shape}")
    depth = np.zeros(len(uv)) if depth is None else np.asarray(depth, dtype=np.float64)
    if depth.shape != (len(uv),):
        raise ValueError(f"depth must have shape ({len(uv)},) to match uv, got {depth.shape}")
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(depth))):
        raise ValueError("uv and depth must be finite; remove NaN or infinite vertices")
    if perspective and depth.size and depth.min() <= 0:
        raise ValueError("perspective depths must be positive; pass perspective=False or clip")
    if faces_arr.size == 0:
        faces_arr = faces_arr.reshape(0, 3).astype(np.int64)
    if faces_arr.ndim != 2 or faces_arr.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {faces_arr.shape}")
    if not np.issubdtype(faces_arr.dtype, np.integer):
        raise TypeError(f"faces must be integer vertex indices, got dtype {faces_arr.dtype}")
    faces_arr = faces_arr.astype(np.int64)
    if faces_arr.size and (faces_arr.min() < 0 or faces_arr.max() >= len(uv)):
        raise ValueError(f"face indices must lie in [0, {len(uv)}); fix the faces array")
    try:
        h, w = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape must be (H, W), got {shape!r}") from None
    if h < 1 or w < 1 or (h, w) != tuple(shape):
        raise ValueError(f"shape must be two positive integers (H, W), got {shape!r}")
    return uv, depth, faces_arr, h, w


def _cols(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[:, idx]`` of a (3, n) array (``np.take`` is several times faster)."""
    return np.take(a, idx, axis=1)


def _ceil_int(x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """ceil(x) clipped to [lo, hi], as int64 (clip first: x may be huge)."""
    return np.ceil(np.clip(x, lo - 1, hi + 1)).astype(np.int64).clip(lo, hi)


def _floor_int(x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    return np.floor(np.clip(x, lo - 1, hi + 1)).astype(np.int64).clip(lo, hi)


def _ragged_arange(counts: np.ndarray) -> np.ndarray:
    """Concatenation of arange(c) for every c in counts."""
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) - np.repeat(starts, counts)


def _orient_sign(ax, ay, bx, by, cx, cy) -> np.ndarray:
    """Exact sign (-1, 0, 1) of the orientation determinant of (a, b, c), int64.

    Positive when ``c`` lies to the left of ``a → b`` in a y-up frame (to
    the right on screen, y down).
    """
    ax, ay, bx, by, cx, cy = np.broadcast_arrays(
        *(np.asarray(t, dtype=np.float64) for t in (ax, ay, bx, by, cx, cy))
    )
    detleft = (ax - cx) * (by - cy)
    detright = (ay - cy) * (bx - cx)
    det = detleft - detright
    bound = _CCW_ERRBOUND * (np.abs(detleft) + np.abs(detright))
    sign = np.sign(det).astype(np.int64)
    # Both products are exactly zero when a factor is: x - y == 0 iff x == y.
    zero = ((ax == cx) | (by == cy)) & ((ay == cy) | (bx == cx))
    unsure = np.flatnonzero(~(np.abs(det) > bound) & ~zero)
    if unsure.size == 0:
        return sign
    pts = np.stack([t.ravel()[unsure] for t in (ax, ay, bx, by, cx, cy)], axis=1)
    g = pts * _GRID
    # On the grid every floating-point step above is exact: det has the exact sign.
    off_grid = ~np.all((g == np.round(g)) & (np.abs(g) < _GRID_LIMIT), axis=1)
    flat = sign.reshape(-1)
    for k, row in zip(unsure[off_grid], pts[off_grid], strict=True):
        a_x, a_y, b_x, b_y, c_x, c_y = (Fraction(float(v)) for v in row)
        d = (a_x - c_x) * (b_y - c_y) - (a_y - c_y) * (b_x - c_x)
        flat[k] = (d > 0) - (d < 0)
    return sign


def _inside_exact(x3, y3, s, px, py) -> np.ndarray:
    """Exact coverage of points (px, py) by triangles with corners x3, y3 (3, n) and signs s."""
    inside = np.ones(len(px), dtype=bool)
    for k in range(3):
        ux, uy = x3[k], y3[k]
        vx, vy = x3[(k + 1) % 3], y3[(k + 1) % 3]
        o = _orient_sign(ux, uy, vx, vy, px, py)
        nx = s * np.sign(uy - vy)
        ny = s * np.sign(vx - ux)
        top_left = (nx > 0) | ((nx == 0) & (ny > 0))
        inside &= (s * o > 0) | ((o == 0) & top_left)
    return inside


def _wide_spans(idx, jl, jr, p_local, p_row, x3, y3, s):
    """Column-by-column exact tests for spans whose error bound is too wide to trust."""
    n = np.maximum(jr[idx] - jl[idx] + 1, 0)
    pair = np.repeat(idx, n)
    col = np.repeat(jl[idx], n) + _ragged_arange(n)
    fl = p_local[pair]
    ok = _inside_exact(_cols(x3, fl), _cols(y3, fl), s[fl], col + 0.5, p_row[pair] + 0.5)
    return pair[ok], col[ok]


def _plane_gradient(x3, y3, w3):
    """Value at corner 0 and screen gradient of the affine function with corner values w3.

    All inputs are (3, n): row k holds corner k.
    """
    e1x, e1y = x3[1] - x3[0], y3[1] - y3[0]
    e2x, e2y = x3[2] - x3[0], y3[2] - y3[0]
    d1, d2 = w3[1] - w3[0], w3[2] - w3[0]
    area2 = e1x * e2y - e1y * e2x
    # A sliver whose float area rounds to zero (or whose gradient overflows)
    # gets a flat plane at corner 0's value; it is far thinner than a pixel.
    safe = np.where(area2 == 0, 1.0, area2)
    with np.errstate(over="ignore", invalid="ignore"):
        gx = (d1 * e2y - d2 * e1y) / safe
        gy = (d2 * e1x - d1 * e2x) / safe
    flat = (area2 == 0) | ~np.isfinite(gx) | ~np.isfinite(gy)
    return w3[0], np.where(flat, 0.0, gx), np.where(flat, 0.0, gy)
