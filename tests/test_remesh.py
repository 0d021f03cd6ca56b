"""Isotropic remeshing, image-space targets, transfer, and the single-mesh quality measures.

Every property of a remeshed mesh is checked by a computation of its own here
(edge counts, fans around each vertex, lengths against a target evaluated at
the output's positions, distances between dense surface samples), not by the
remesher's corner table.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from otsil import shapes
from otsil.camera import Camera
from otsil.mesh import Mesh, face_areas, face_normals
from otsil.quality import corner_angles, min_angles, small_face_share
from otsil.raster import rasterize_mask
from otsil.remesh import (
    RemeshOptions,
    face_budget,
    image_edge_length,
    pinch,
    remesh,
    transfer,
)

# --------------------------------------------------------------------------- independent checks


def _undirected_counts(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


def _directed(f):
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def _is_oriented(f):
    """Every directed edge once, and its reverse present: a consistent orientation."""
    d = _directed(f)
    fwd = {tuple(x) for x in d.tolist()}
    return len(fwd) == len(d) and all((b, a) in fwd for a, b in fwd)


def _single_fans(f, n):
    """Around every vertex, its faces' opposite edges form one closed cycle."""
    nxt = [dict() for _ in range(n)]
    for a, b, c in f.tolist():
        for v, x, y in ((a, b, c), (b, c, a), (c, a, b)):
            if x in nxt[v]:
                return False
            nxt[v][x] = y
    for v in range(n):
        ring = nxt[v]
        if not ring:
            return False
        start = next(iter(ring))
        x, steps = start, 0
        while True:
            x = ring.get(x)
            steps += 1
            if x is None or steps > len(ring):
                return False
            if x == start:
                break
        if steps != len(ring):
            return False
    return True


def _volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0


def _euler(m):
    n_edges = len(np.unique(np.sort(_directed(m.faces), axis=1), axis=0))
    return m.n_vertices - n_edges + m.n_faces


def _samples(m, n, rng):
    """``n`` area-uniform random points on the surface of ``m``."""
    a = face_areas(m.vertices, m.faces)
    fi = rng.choice(len(a), size=n, p=a / a.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.column_stack([1 - s, s * (1 - r2), s * r2])
    return np.einsum("ij,ijk->ik", w, m.vertices[m.faces[fi]])


def _surface_gap(m1, m2, seed=0):
    """Two-sided largest distance from samples of one surface to the other.

    The other surface is stood in for by a dense sample, so each distance is
    an upper bound of the true point-to-surface distance.
    """
    rng = np.random.default_rng(seed)
    gap = 0.0
    for a, b in ((m1, m2), (m2, m1)):
        dense = cKDTree(_samples(b, 50_000, rng))
        gap = max(gap, dense.query(_samples(a, 2000, rng))[0].max())
    return gap


def _edge_lengths(m):
    e = np.unique(np.sort(_directed(m.faces), axis=1), axis=0)
    return e, np.linalg.norm(m.vertices[e[:, 0]] - m.vertices[e[:, 1]], axis=1)


# --------------------------------------------------------------------------- random shapes


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@st.composite
def closed_shapes(draw):
    """A random closed, oriented mesh: a bumpy sphere, box or torus, scaled and stretched."""
    kind = draw(st.sampled_from(["sphere", "box", "torus"]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    if kind == "sphere":
        m = shapes.sphere(draw(st.integers(1, 2)))
        k = rng.uniform(1, 3, size=3)
        bump = 1 + rng.uniform(0, 0.3) * np.sin(m.vertices @ k)  # star-shaped: stays embedded
        v = m.vertices * bump[:, None]
    elif kind == "box":
        m = shapes.box(subdivisions=draw(st.integers(0, 1)))
        v = m.vertices
    else:
        m = shapes.torus(n=draw(st.integers(12, 24)), m=draw(st.integers(8, 12)))
        v = m.vertices
    # anisotropic scale, then one axis stretched up to 4x: long, thin faces
    scale = rng.uniform(0.5, 1.5, size=3)
    scale[rng.integers(3)] *= draw(st.floats(1.0, 4.0))
    v = (v * scale) @ _rotation(rng).T
    return Mesh(v, m.faces)


def _scalar_target(m, n_faces):
    """The edge length that gives about ``n_faces`` equilateral faces on ``m``."""
    area = face_areas(m.vertices, m.faces).sum()
    return float(np.sqrt(area / (n_faces * np.sqrt(3) / 4)))


def _check_remeshed(m, r, target_at, gap_bound):
    """All the properties a remesh must keep; ``target_at(points)`` is the wanted length."""
    assert np.all(_undirected_counts(r.faces) == 2), "not closed or not edge-manifold"
    assert _is_oriented(r.faces), "orientation not consistent"
    assert _single_fans(r.faces, r.n_vertices), "a vertex is not a single fan"
    assert np.unique(r.faces).size == r.n_vertices, "unreferenced vertices"
    assert _euler(r) == _euler(m)
    assert np.sign(_volume(r.vertices, r.faces)) == np.sign(_volume(m.vertices, m.faces))
    t_v = target_at(r.vertices)
    assert face_areas(r.vertices, r.faces).min() > 1e-6 * t_v.min() ** 2, "degenerate face"
    e, length = _edge_lengths(r)
    ratio = length / (0.5 * (t_v[e[:, 0]] + t_v[e[:, 1]]))
    assert np.mean((ratio >= 0.5) & (ratio <= 2.0)) >= 0.9, np.percentile(ratio, [5, 50, 95])
    assert _surface_gap(m, r) < gap_bound


@settings(max_examples=12, deadline=None, derandomize=True)
@given(m=closed_shapes(), n_faces=st.integers(200, 2500))
def test_remesh_keeps_a_closed_oriented_manifold_near_the_surface(m, n_faces):
    t = _scalar_target(m, n_faces)
    r = remesh(m, t)
    # vertices lie on the input, corners are kept: faces cut its edges by under a target
    _check_remeshed(m, r, lambda p: np.full(len(p), t), gap_bound=0.75 * t)


@settings(max_examples=6, deadline=None, derandomize=True)
@given(m=closed_shapes(), n_faces=st.integers(300, 2000), grade=st.floats(0.0, 2.0))
def test_remesh_follows_a_per_vertex_target(m, n_faces, grade):
    t = _scalar_target(m, n_faces)
    lo, hi = m.vertices[:, 0].min(), m.vertices[:, 0].max()

    def target_at(p):  # finer on one side, up to (1 + grade)x coarser on the other
        return t * (1 + grade * np.clip((p[:, 0] - lo) / (hi - lo), 0, 1))

    r = remesh(m, target_at(m.vertices))
    # one target length: a coarse remesh of a small, curved shape can sit 0.77 t off it
    _check_remeshed(m, r, target_at, gap_bound=1.0 * t * (1 + grade))


def test_remesh_refines_and_coarsens_a_sphere_to_the_target():
    m = shapes.sphere(3)
    for t in (0.05, 0.4):
        r = remesh(m, t)
        _, length = _edge_lengths(r)
        assert 0.8 * t < np.median(length) < 1.25 * t
        # on the inscribed polyhedron: between its faces' planes and the unit sphere
        n = face_normals(m.vertices, m.faces)
        inner = np.einsum("ij,ij->i", n, m.vertices[m.faces[:, 0]]).min()
        radius = np.linalg.norm(r.vertices, axis=1)
        assert radius.max() <= 1 + 1e-9 and radius.min() >= inner - 1e-9


def test_remesh_splits_the_long_faces_of_a_stretched_sphere():
    s = shapes.sphere(2)
    m = Mesh(s.vertices * [6.0, 0.5, 0.5], s.faces)
    t = 0.15
    r = remesh(m, t)
    _, before = _edge_lengths(m)
    _, after = _edge_lengths(r)
    assert before.max() > 5 * t  # the input has faces far too long
    assert np.percentile(after, 99) < 2 * t
    assert np.percentile(min_angles(r), 5) > 25  # and the new ones are well shaped
    assert np.percentile(min_angles(m), 5) < 10


def test_remesh_repairs_a_spike_and_a_collapsed_face():
    # what a morph leaves: a vertex pulled far out (long slivers) and one pushed onto its
    # neighbour (faces of almost zero area)
    s = shapes.sphere(3)
    v = s.vertices.copy()
    v[0] *= 4.0
    ring = s.faces[np.any(s.faces == 5, axis=1)].ravel()
    v[5] = v[ring[ring != 5][0]] + 1e-9
    m = Mesh(v, s.faces)
    assert face_areas(m.vertices, m.faces).min() < 1e-9
    t = 0.1
    r = remesh(m, t)
    _check_remeshed(m, r, lambda p: np.full(len(p), t), gap_bound=0.75 * t)  # the tip is kept
    assert np.percentile(min_angles(r), 5) > 30  # but for the needle's tip, well shaped


def test_remesh_keeps_a_box_corners_unless_told_not_to():
    m = shapes.box((2.0, 1.0, 0.5), subdivisions=1)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-0.5, 0.5) for z in (-0.25, 0.25)])
    assert np.all(cKDTree(m.vertices).query(corners)[0] < 1e-12)  # the box's own layout
    kept = remesh(m, 0.1)
    assert np.all(cKDTree(kept.vertices).query(corners)[0] < 1e-12)
    worn = remesh(m, 0.1, options=RemeshOptions(corner=np.inf))
    assert np.any(cKDTree(worn.vertices).query(corners)[0] > 1e-3)


def test_remesh_is_deterministic():
    s = shapes.sphere(2)
    m = Mesh(s.vertices * [3.0, 1.0, 0.7], s.faces)
    a = remesh(m, 0.12)
    b = remesh(m, 0.12)
    assert np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.vertices, b.vertices)


def test_remesh_without_projection_moves_vertices_only_along_the_surface():
    m = shapes.sphere(3)
    r = remesh(m, 0.1, options=RemeshOptions(iterations=2, project=False))
    radius = np.linalg.norm(r.vertices, axis=1)
    # tangent steps and midpoints of chords: off the sphere by second-order amounts only
    assert np.abs(radius - 1).max() < 0.02
    assert np.all(_undirected_counts(r.faces) == 2)


def test_remesh_zero_iterations_returns_the_input():
    m = shapes.sphere(1)
    r = remesh(m, 0.1, options=RemeshOptions(iterations=0))
    assert np.array_equal(r.faces, m.faces) and np.array_equal(r.vertices, m.vertices)


def test_remesh_rejects_bad_input():
    m = shapes.sphere(1)
    with pytest.raises(ValueError, match="not closed"):
        remesh(Mesh(m.vertices, m.faces[1:]), 0.2)
    flipped = m.faces.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(ValueError, match="oriented"):
        remesh(Mesh(m.vertices, flipped), 0.2)
    with pytest.raises(ValueError, match="one value per vertex"):
        remesh(m, np.ones(3))
    with pytest.raises(ValueError, match="positive"):
        remesh(m, -1.0)
    with pytest.raises(ValueError, match="positive"):
        remesh(m, np.nan)
    with pytest.raises(TypeError, match="Mesh"):
        remesh((m.vertices, m.faces), 0.2)
    # two spheres sharing one vertex: closed and oriented, but not a single fan there
    v = np.vstack([m.vertices, m.vertices[1:] + 2 * m.vertices[0]])
    shift = np.arange(m.n_vertices) + m.n_vertices - 1
    shift[0] = 0
    two = Mesh(v, np.vstack([m.faces, shift[m.faces]]))
    with pytest.raises(ValueError, match="non-manifold"):
        remesh(two, 0.2)
    with pytest.raises(ValueError, match="repeat a vertex"):
        remesh(Mesh(m.vertices, np.vstack([m.faces, [[0, 0, 1]]])), 0.2)
    with pytest.raises(ValueError, match="belong to no face"):
        remesh(Mesh(np.vstack([m.vertices, [[5.0, 0, 0]]]), m.faces), 0.2)
    with pytest.raises(ValueError, match="collapse < 1 < split"):
        RemeshOptions(collapse=1.2)
    with pytest.raises(ValueError, match="corner"):
        RemeshOptions(corner=0.0)


# --------------------------------------------------------------------------- image-space targets


@pytest.mark.parametrize("orthographic", [False, True])
def test_image_edge_length_projects_to_the_asked_pixels(orthographic):
    m = shapes.sphere(2)
    cam = Camera.look_at((0.5, 0.8, 3.0), resolution=(320, 200), orthographic=orthographic)
    length = image_edge_length(m, cam, 3.0)
    # a segment of that length along the camera's right axis spans 3 pixels
    uv0, _ = cam.project(m.vertices)
    uv1, _ = cam.project(m.vertices + length[:, None] * cam.rotation[0])
    assert np.allclose(np.linalg.norm(uv1 - uv0, axis=1), 3.0, rtol=1e-9)
    # nearer vertices get shorter edges under perspective
    depth = cam.to_camera(m.vertices)[:, 2]
    if orthographic:
        assert np.ptp(length) == 0
    else:
        assert np.corrcoef(depth, length)[0, 1] > 0.999


def test_image_edge_length_rejects_bad_input():
    m = shapes.sphere(1)
    cam = Camera.look_at((0, 0, 3.0), resolution=64)
    with pytest.raises(ValueError, match="pixels"):
        image_edge_length(m, cam, 0.0)
    with pytest.raises(ValueError, match="behind"):
        image_edge_length(Mesh(m.vertices + [0, 0, 5.0], m.faces), cam, 2.0)
    with pytest.raises(TypeError, match="Camera"):
        image_edge_length(m, None, 2.0)


def test_remesh_to_an_image_target_is_finer_near_the_camera():
    m = shapes.sphere(3)
    cam = Camera.look_at((0, 0, 2.5), resolution=256)
    r = remesh(m, image_edge_length(m, cam, 8.0))
    e, length = _edge_lengths(r)
    z = cam.to_camera(r.vertices)[:, 2][e].mean(axis=1)
    near, far = length[z < np.percentile(z, 20)], length[z > np.percentile(z, 80)]
    assert np.median(far) > 1.3 * np.median(near)


def test_remesh_to_a_few_pixels_keeps_the_silhouette():
    s = shapes.sphere(3)
    turn = np.array([[0.8, -0.6, 0], [0.6, 0.8, 0], [0, 0, 1]])
    m = Mesh((s.vertices * [1.0, 0.3, 0.5]) @ turn.T, s.faces)
    cam = Camera.default(256)
    r = remesh(m, image_edge_length(m, cam, 4.0))
    before, after = rasterize_mask(m, cam), rasterize_mask(r, cam)
    # only pixels along the outline may change: chords of 4 px cut the rim by a fraction of one
    assert np.sum(before != after) < 0.01 * before.sum()


# --------------------------------------------------------------------------- transfer


def test_transfer_reproduces_linear_functions_on_a_remeshed_sphere():
    old = shapes.sphere(2)
    new = remesh(old, 0.1)
    a = np.array([[1.0, -2.0], [0.5, 3.0], [-1.5, 0.25]])
    values = old.vertices @ a + [1.0, -4.0]  # (V, 2): a vector-valued linear field
    got = transfer(values, old, new)
    assert got.shape == (new.n_vertices, 2)
    # the new vertices lie on the old faces, where barycentric interpolation is exact
    assert np.allclose(got, new.vertices @ a + [1.0, -4.0], atol=1e-9)


def test_transfer_on_a_plane_interpolates_and_clamps():
    # an open grid in z = 0; queries inside are interpolated, one above is projected first
    xs = np.linspace(0, 1, 6)
    gx, gy = np.meshgrid(xs, xs)
    v = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(36)])
    quads = [
        (i * 6 + j, i * 6 + j + 1, (i + 1) * 6 + j + 1, (i + 1) * 6 + j)
        for i in range(5)
        for j in range(5)
    ]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    old = Mesh(v, f)
    rng = np.random.default_rng(3)
    q = np.column_stack([rng.random(40), rng.random(40), np.zeros(40)])
    q[0] = [0.3, 0.7, 0.5]
    new = Mesh(np.vstack([q, v[:1]]), [[0, 1, 2]])
    field = 2.0 * v[:, 0] - 3.0 * v[:, 1] + 0.5
    got = transfer(field, old, new)
    assert np.allclose(got[:40], 2.0 * q[:, 0] - 3.0 * q[:, 1] + 0.5, atol=1e-12)


def test_transfer_rejects_bad_input():
    m = shapes.sphere(1)
    with pytest.raises(ValueError, match="one row per old vertex"):
        transfer(np.ones(3), m, m)
    with pytest.raises(TypeError, match="Mesh"):
        transfer(np.ones(m.n_vertices), m, None)


# --------------------------------------------------------------------------- quality measures


def test_corner_and_min_angles_against_the_law_of_cosines():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(30, 3))
    f = rng.permutation(30).reshape(10, 3)
    m = Mesh(v, f)
    p = v[f]
    a = np.linalg.norm(p[:, 1] - p[:, 2], axis=1)
    b = np.linalg.norm(p[:, 2] - p[:, 0], axis=1)
    c = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
    angles = np.degrees(
        np.arccos(
            np.column_stack(
                [
                    (b**2 + c**2 - a**2) / (2 * b * c),
                    (c**2 + a**2 - b**2) / (2 * c * a),
                    (a**2 + b**2 - c**2) / (2 * a * b),
                ]
            )
        )
    )
    assert np.allclose(np.degrees(corner_angles(v, f)), angles, atol=1e-9)
    assert np.allclose(min_angles(m), angles.min(axis=1), atol=1e-9)


def test_small_face_share_counts_faces_below_a_tenth_of_the_median():
    # five unit right triangles and two tiny ones: 2/7 below 10% of the median
    tri = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    v, f = [], []
    for k, s in enumerate([1, 1, 1, 1, 1, 0.3, 0.2]):
        v += [[x * s, y * s, 3.0 * k] for x, y, _ in tri]
        f.append([3 * k, 3 * k + 1, 3 * k + 2])
    m = Mesh(v, f)
    assert small_face_share(m) == pytest.approx(2 / 7)  # 0.3² = 0.09 < 0.1, 0.2² too
    assert small_face_share(m, threshold=0.05) == pytest.approx(1 / 7)
    with pytest.raises(ValueError, match="threshold"):
        small_face_share(m, threshold=1.5)


@pytest.mark.parametrize("budget", [400, 1500, 6000])
def test_face_budget_caps_the_faces_a_remesh_makes(budget):
    # a 0.02 edge on the unit sphere makes about 70k faces: the budget must bring it down
    m = shapes.sphere(3)
    t = face_budget(m, 0.02, budget)
    assert np.ptp(t / 0.02) < 1e-12  # every edge lengthened alike
    n = remesh(m, t).n_faces
    assert 0.8 * budget <= n <= 1.1 * budget


def test_face_budget_leaves_a_coarse_target_alone():
    m = shapes.sphere(3)
    t = np.linspace(0.2, 0.3, m.n_vertices)
    np.testing.assert_array_equal(face_budget(m, t, 10_000), t)
    assert remesh(m, t).n_faces < 10_000


@pytest.mark.parametrize("bad", [0, -5, 2.5, True])
def test_face_budget_rejects_a_bad_budget(bad):
    with pytest.raises(ValueError, match="max_faces"):
        face_budget(shapes.sphere(1), 0.1, bad)


# --------------------------------------------------------------------------- pinching


def _with_tube(base, face, rings, length, squeeze, axis=None, across=None):
    """``base`` with ``face`` replaced by a closed tube of three edges around.

    The tube leaves along ``axis`` (default: the face's normal) in ``rings``
    rings of the face's three corners, ``length`` long, its section the face's
    own squeezed along ``across`` (default: one direction in the face's plane)
    to ``squeeze`` of its width (1: the face's shape, ~0: flat), and ends in a
    tip. Faces are oriented like ``base``'s.
    """
    v, f = base.vertices, base.faces
    a, b, c = f[face]
    tri = v[[a, b, c]]
    centre = tri.mean(axis=0)
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    normal /= np.linalg.norm(normal)
    axis = normal if axis is None else np.asarray(axis, float) / np.linalg.norm(axis)
    u = np.cross(normal, tri[1] - tri[0]) if across is None else np.asarray(across, float)
    u /= np.linalg.norm(u)
    off = tri - centre
    flat = off - (1 - squeeze) * np.outer(off @ u, u)
    verts, faces = list(v), [tuple(x) for i, x in enumerate(f.tolist()) if i != face]
    ring = [a, b, c]
    for k in range(1, rings + 1):
        new = [len(verts) + i for i in range(3)]
        verts += list(centre + axis * length * k / (rings + 1) + flat)
        for i in range(3):  # the wall between ring k - 1 and ring k
            x0, y0, x1, y1 = ring[i], ring[(i + 1) % 3], new[i], new[(i + 1) % 3]
            faces += [(x0, y0, y1), (x0, y1, x1)]
        ring = new
    tip = len(verts)
    verts.append(centre + axis * length)
    faces += [(ring[i], ring[(i + 1) % 3], tip) for i in range(3)]
    return Mesh(np.array(verts), np.array(faces))


def _same_faces(m, base):
    """``m`` has ``base``'s vertices (the first ones, unmoved) and exactly its faces."""
    rot = {tuple(np.roll(x, -int(np.argmin(x)))) for x in base.faces.tolist()}
    got = {tuple(np.roll(x, -int(np.argmin(x)))) for x in m.faces.tolist()}
    return (
        m.n_vertices == base.n_vertices and np.array_equal(m.vertices, base.vertices) and got == rot
    )


def _check_valid(m, euler):
    assert np.all(_undirected_counts(m.faces) == 2), "not closed or not edge-manifold"
    assert _is_oriented(m.faces), "orientation not consistent"
    assert _single_fans(m.faces, m.n_vertices), "a vertex is not a single fan"
    assert np.unique(m.faces).size == m.n_vertices, "unreferenced vertices"
    assert _euler(m) == euler


def test_pinch_removes_a_flat_tube_thinner_than_the_edges_and_closes_its_cut():
    base = shapes.sphere(2)  # edges about 0.33
    tubed = _with_tube(base, 7, rings=6, length=0.8, squeeze=0.02)
    _check_valid(tubed, 2)
    r = pinch(tubed, 0.5)  # the cut's edges are below 0.8 x 0.5
    _check_valid(r, 2)
    assert _same_faces(r, base)  # the tube gone, the sphere's face back with its orientation


@pytest.mark.parametrize(
    "case",
    [
        dict(squeeze=1.0, t=0.5),  # a round tube (of triangular section) is no fin
        dict(squeeze=0.5, t=0.5),
        dict(squeeze=0.02, t=0.3),  # the cut's edges are longer than 0.8 x 0.3: resolved
        dict(squeeze=0.02, t=0.5, thin=0.0),  # off
    ],
)
def test_pinch_keeps_a_round_or_resolved_tube(case):
    tubed = _with_tube(shapes.sphere(2), 7, rings=6, length=1.6, squeeze=case["squeeze"])
    assert pinch(tubed, case["t"], thin=case.get("thin", 0.25)) is tubed


def test_pinch_with_a_camera_keeps_what_the_silhouette_shows():
    base = shapes.sphere(2)
    cam = Camera.look_at((0, 0, 4), resolution=96)
    centres = base.vertices[base.faces].mean(axis=1)
    facing = int(np.argmax(centres[:, 2]))  # the face nearest the camera
    rim = int(np.argmax(centres[:, 0]))  # the face farthest right
    hidden = _with_tube(base, facing, 6, 0.8, 0.02, axis=(0, 0, 1))  # seen end-on
    # a fin out of the outline, flat in the image plane: it shows
    shown = _with_tube(base, rim, 6, 0.8, 0.02, axis=(1, 0, 0), across=(0, 0, 1))
    seen = rasterize_mask(shown, cam)
    assert (seen & ~rasterize_mask(base, cam)).sum() > 5
    assert _same_faces(pinch(hidden, 0.5, camera=cam), base)
    blind = pinch(shown, 0.5)
    assert _same_faces(blind, base)  # without the camera it goes, and the silhouette changes
    assert not np.array_equal(rasterize_mask(blind, cam), seen)
    kept = pinch(shown, 0.5, camera=cam)
    _check_valid(kept, 2)
    np.testing.assert_array_equal(rasterize_mask(kept, cam), seen)
    assert kept.n_faces > base.n_faces + 10  # most of the fin is still there
    # with a target: the fin goes where the target does not have it, stays where it does
    assert _same_faces(pinch(shown, 0.5, camera=cam, target=rasterize_mask(base, cam)), base)
    wanted = pinch(shown, 0.5, camera=cam, target=seen)
    np.testing.assert_array_equal(rasterize_mask(wanted, cam), seen)
    with pytest.raises(ValueError, match="one mask per camera"):
        pinch(shown, 0.5, camera=cam, target=seen[:10])


@settings(max_examples=10, deadline=None, derandomize=True)
@given(
    level=st.integers(1, 2),
    faces=st.lists(st.integers(0, 79), min_size=1, max_size=3, unique=True),
    rings=st.integers(1, 8),
    length=st.floats(0.1, 2.0),
    squeeze=st.sampled_from([0.0, 0.01, 0.03, 0.2, 0.5, 1.0]),
    t=st.floats(0.2, 1.5),
)
def test_pinch_keeps_a_closed_oriented_manifold(level, faces, rings, length, squeeze, t):
    base = shapes.sphere(level)
    m = base
    for face in sorted(faces, reverse=True):  # the later faces' indices stay valid
        m = _with_tube(m, face, rings, length, squeeze)
    r = m
    for _ in range(len(faces) + 1):  # tubes on neighbouring faces go one call at a time
        again = pinch(r, t)
        _check_valid(again, 2)
        # the kept vertices are not moved
        assert cKDTree(r.vertices).query(again.vertices)[0].max() == 0.0
        if again is r:
            break
        r = again
    tri = base.vertices[base.faces[faces]]
    resolved = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max() >= 0.8 * t
    if squeeze < 0.05 and not resolved:  # flat tubes thinner than the edges all go
        assert _same_faces(r, base)


def test_pinch_rejects_bad_input():
    m = shapes.sphere(1)
    with pytest.raises(ValueError, match="thin"):
        pinch(m, 0.1, thin=-1.0)
    with pytest.raises(ValueError, match="collapse"):
        pinch(m, 0.1, collapse=1.5)
    with pytest.raises(ValueError, match="positive"):
        pinch(m, -0.1)
    with pytest.raises(ValueError, match="not closed"):
        pinch(Mesh(m.vertices, m.faces[1:]), 0.2)
    with pytest.raises(TypeError, match="Camera"):
        pinch(m, 0.1, camera="front")
    with pytest.raises(TypeError, match="Mesh"):
        pinch((m.vertices, m.faces), 0.1)
