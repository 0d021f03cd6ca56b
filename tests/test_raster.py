"""The scanline rasterizer against independent oracles.

Three oracles, none sharing code with ``otsil.raster``:
- world-space ray casting (Möller–Trumbore) through every pixel centre, for
  masks, front-most faces and depths;
- exact rational arithmetic (``fractions.Fraction``) of the coverage rule
  "``c + (δ, δ²)`` is inside the triangle" for screen-space triangles,
  including centres exactly on edges and vertices;
- geometry: closed meshes cover silhouette pixels an even number of times,
  convex ones exactly twice, with the area of the projected convex polygon.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import scipy.ndimage as ndi
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from otsil import Camera, Mesh
from otsil.quality import count_self_intersections
from otsil.raster import (
    Fragments,
    MaskTopology,
    Raster,
    is_closed_oriented,
    mask_topology,
    rasterize,
    rasterize_mask,
    rasterize_mask_screen,
    rasterize_screen,
)

EDGE_EXCLUSION = 1e-9  # pixels: centres this close to an edge may go either way


# -- oracles -------------------------------------------------------------------


def ray_oracle(mesh: Mesh, camera: Camera):
    """Per pixel: hit mask (N, F) and hit depth (N, F) of the ray through its centre."""
    w, h = camera.resolution
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    centre = np.column_stack([jj.ravel() + 0.5, ii.ravel() + 0.5])
    n = len(centre)
    if camera.orthographic:
        origin = camera.unproject(centre, np.zeros(n))
        direction = np.broadcast_to(camera.rotation[2], (n, 3))
    else:
        origin = np.broadcast_to(camera.eye, (n, 3))
        direction = camera.unproject(centre, np.ones(n)) - camera.eye  # unit camera depth
    v0, v1, v2 = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    pvec = np.cross(direction[:, None, :], e2[None])
    det = np.einsum("fk,nfk->nf", e1, pvec)
    tvec = origin[:, None, :] - v0[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.einsum("nfk,nfk->nf", tvec, pvec) / det
        qvec = np.cross(tvec, e1[None])
        v = np.einsum("nk,nfk->nf", direction, qvec) / det
        t = np.einsum("fk,nfk->nf", e2, qvec) / det  # = camera depth of the hit
    hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1)
    return hit, np.where(hit, t, np.inf)


def near_edge(mesh: Mesh, camera: Camera, tol: float = EDGE_EXCLUSION) -> np.ndarray:
    """Pixels whose centre lies within ``tol`` pixels of a projected edge, (H*W,) bool."""
    uv, _ = camera.project(mesh.vertices)
    w, h = camera.resolution
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    p = np.column_stack([jj.ravel() + 0.5, ii.ravel() + 0.5])
    a = uv[mesh.faces].reshape(-1, 2)
    b = uv[mesh.faces[:, [1, 2, 0]]].reshape(-1, 2)
    d = b - a
    len2 = np.einsum("ek,ek->e", d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.einsum("nek,ek->ne", p[:, None] - a[None], d) / len2, 0, 1)
    s = np.nan_to_num(s)
    closest = a[None] + s[..., None] * d[None]
    dist = np.linalg.norm(p[:, None] - closest, axis=2)
    return (dist < tol).any(axis=1)


def _orient(a, b, c) -> Fraction:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def exact_coverage(uv, faces, shape) -> set[tuple[int, int]]:
    """(pixel, face) pairs with c + (δ, δ²) inside the face for all small δ > 0, exactly."""
    h, w = shape
    q = [(Fraction(float(x)), Fraction(float(y))) for x, y in np.asarray(uv)]
    out = set()
    for f, (ia, ib, ic) in enumerate(np.asarray(faces)):
        a, b, c = q[ia], q[ib], q[ic]
        area = _orient(a, b, c)
        if area == 0:
            continue
        sgn = 1 if area > 0 else -1
        edges = [(a, b), (b, c), (c, a)]
        for i in range(h):
            for j in range(w):
                p = (Fraction(2 * j + 1, 2), Fraction(2 * i + 1, 2))
                ok = True
                for u, v in edges:
                    # E(p + (δ, δ²)) = E(p) + n_x δ + n_y δ², n = inward normal
                    coeffs = (sgn * _orient(u, v, p), sgn * (u[1] - v[1]), sgn * (v[0] - u[0]))
                    lead = next((k for k in coeffs if k != 0), 0)
                    if lead <= 0:
                        ok = False
                        break
                if ok:
                    out.add((i * w + j, f))
    return out


def fragment_set(r: Raster) -> set[tuple[int, int]]:
    return set(zip(r.fragments.pixel.tolist(), r.fragments.face.tolist(), strict=True))


# -- random scenes --------------------------------------------------------------


def random_camera(
    rng: np.random.Generator, orthographic: bool, resolution=None, fov=None
) -> Camera:
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    eye = direction * rng.uniform(2.5, 6.0)
    up = rng.normal(size=3)
    while np.linalg.norm(np.cross(up, direction)) < 0.2:
        up = rng.normal(size=3)
    if resolution is None:
        resolution = (int(rng.integers(8, 36)), int(rng.integers(8, 36)))
    return Camera.look_at(
        eye,
        target=rng.uniform(-0.3, 0.3, 3),
        up=up,
        fov=rng.uniform(25, 70) if fov is None else fov,
        resolution=resolution,
        orthographic=orthographic,
    )


def random_soup(rng: np.random.Generator, n_faces: int) -> Mesh:
    v = rng.uniform(-1, 1, (3 * n_faces, 3)) * rng.uniform(0.2, 1.0)
    return Mesh(v, np.arange(3 * n_faces).reshape(-1, 3))


def bumpy_sphere(rng: np.random.Generator, subdivisions: int = 2) -> Mesh:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = s.vertices * rng.uniform(0.6, 1.0, (len(s.vertices), 1))
    v = Rotation.random(random_state=int(rng.integers(2**31))).apply(v)
    return Mesh(v, s.faces)


def check_against_rays(mesh: Mesh, camera: Camera) -> None:
    r = rasterize(mesh, camera, fragments=True)
    hit, hit_depth = ray_oracle(mesh, camera)
    ok = ~near_edge(mesh, camera)
    np.testing.assert_array_equal(r.mask.ravel()[ok], hit.any(axis=1)[ok])
    # Every covering pair, not only the front-most.
    inc = r.fragments.incidence().toarray().astype(bool)
    np.testing.assert_array_equal(inc[ok], hit[ok])
    # Front-most face, except where two faces meet at (nearly) the same depth.
    order = np.sort(hit_depth, axis=1)
    best = order[:, 0]
    second = order[:, 1] if order.shape[1] > 1 else np.full(len(best), np.inf)
    with np.errstate(invalid="ignore"):  # inf - inf where nothing is hit
        clear = ok & np.isfinite(best) & (second - best > 1e-9 * best)
    np.testing.assert_array_equal(r.face_id.ravel()[clear], np.argmin(hit_depth, axis=1)[clear])
    np.testing.assert_allclose(r.depth.ravel()[clear], best[clear], rtol=1e-9)
    assert np.all(r.face_id.ravel()[~r.mask.ravel()] == -1)
    assert np.all(np.isinf(r.depth.ravel()[~r.mask.ravel()]))


# -- agreement with ray casting ---------------------------------------------------


@settings(deadline=None, max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), n_faces=st.integers(1, 12), ortho=st.booleans())
def test_matches_ray_casting_on_random_triangle_soups(seed, n_faces, ortho):
    rng = np.random.default_rng(seed)
    check_against_rays(random_soup(rng, n_faces), random_camera(rng, ortho))


@settings(deadline=None, max_examples=8)
@given(seed=st.integers(0, 2**32 - 1), ortho=st.booleans())
def test_matches_ray_casting_on_closed_meshes(seed, ortho):
    rng = np.random.default_rng(seed)
    check_against_rays(bumpy_sphere(rng, subdivisions=1), random_camera(rng, ortho))


# -- exact coverage rule ----------------------------------------------------------


def _coordinates(rng: np.random.Generator, kind: str, n: int) -> np.ndarray:
    if kind == "grid":  # on pixel centres and pixel corners: edges through centres
        return rng.integers(-2, 24, (n, 2)) * 0.5
    if kind == "float":
        return rng.uniform(-3, 15, (n, 2))
    if kind == "ninths":  # not dyadic: exercises the exact rational fallback
        return rng.integers(-18, 120, (n, 2)) / 9.0
    if kind == "collinear":  # pairs of corners on a line through a centre, up to rounding
        uv = rng.uniform(-3, 15, (n, 2))
        for k in range(0, n - 1, 2):
            c = rng.integers(0, 10, 2) + 0.5
            d = rng.normal(size=2)
            uv[k], uv[k + 1] = c + rng.uniform(0.3, 9) * d, c - rng.uniform(0.3, 9) * d
        return uv
    # "huge": a far-away corner makes the span error bound wide
    uv = rng.uniform(-3, 15, (n, 2))
    uv[rng.integers(n)] = rng.choice([-1.0, 1.0], 2) * 10.0 ** rng.uniform(12, 15)
    return uv


@settings(deadline=None, max_examples=100)
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(["grid", "float", "ninths", "collinear", "huge"]),
    n_faces=st.integers(1, 6),
)
def test_coverage_equals_exact_rational_rule(seed, kind, n_faces):
    rng = np.random.default_rng(seed)
    n_vertices = int(rng.integers(3, 3 + 2 * n_faces))
    uv = _coordinates(rng, kind, n_vertices)
    faces = rng.integers(0, n_vertices, (n_faces, 3))
    if kind == "collinear":  # both sides of the near-degenerate edges
        faces[:, :2] = 2 * rng.integers(0, n_vertices // 2, (n_faces, 1)) + [0, 1]
    shape = (int(rng.integers(3, 12)), int(rng.integers(3, 12)))
    r = rasterize_screen(uv, np.ones(n_vertices), faces, shape, fragments=True)
    assert fragment_set(r) == exact_coverage(uv, faces, shape)
    assert r.mask.sum() == len({p for p, _ in exact_coverage(uv, faces, shape)})


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("diagonal", ["main", "anti"])
def test_top_left_rule_on_square_split_through_pixel_centres(diagonal, flip):
    # Corners on pixel centres: the diagonal and all four sides pass through centres.
    x0, y0, x1, y1 = 1.5, 2.5, 7.5, 8.5
    uv = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    faces = np.array([[0, 1, 2], [0, 2, 3]] if diagonal == "main" else [[0, 1, 3], [1, 2, 3]])
    if flip:
        faces = faces[:, ::-1]
    r = rasterize_screen(uv, np.ones(4), faces, (12, 10), fragments=True)
    count = np.bincount(r.fragments.pixel, minlength=120).reshape(12, 10)
    # Top and left sides are owned, bottom and right are not: x in [x0, x1), y in [y0, y1).
    cx = np.arange(10) + 0.5
    cy = np.arange(12) + 0.5
    expected = ((cy >= y0) & (cy < y1))[:, None] & ((cx >= x0) & (cx < x1))[None, :]
    np.testing.assert_array_equal(count, expected.astype(int))


@settings(deadline=None, max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(3, 9))
def test_fan_around_a_pixel_centre_covers_it_exactly_once(seed, k):
    rng = np.random.default_rng(seed)
    hub = np.array([8.5, 8.5])

    def ring_at(angles, radii):
        ring = hub + radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
        return np.round(ring * 2) / 2  # on the half-pixel grid: spokes through many centres

    def surrounds(ring):  # strictly increasing angles, every wedge below 180 degrees
        a = np.arctan2(ring[:, 1] - hub[1], ring[:, 0] - hub[0])
        gaps = np.diff(np.concatenate([a, [a[0] + 2 * np.pi]])) % (2 * np.pi)
        return gaps.sum() < 2 * np.pi + 1e-9 and 0 < gaps.min() and gaps.max() < np.pi

    ring = ring_at(np.sort(rng.uniform(0, 2 * np.pi, k)), rng.uniform(2, 7, k))
    if not surrounds(ring):  # regular angles, radius >= 4: rounding cannot reorder them
        angles = np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(0, 1)
        ring = ring_at(angles, rng.uniform(4, 7, k))
    assert surrounds(ring)
    uv = np.vstack([hub, ring])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    flip = rng.random(k) < 0.5
    faces[flip] = faces[flip][:, ::-1]
    r = rasterize_screen(uv, np.ones(k + 1), faces, (18, 18), fragments=True)
    count = np.bincount(r.fragments.pixel, minlength=18 * 18)
    assert count.max() <= 1
    assert count[8 * 18 + 8] == 1
    assert fragment_set(r) == exact_coverage(uv, faces, (18, 18))


def test_grid_tiling_covers_every_interior_centre_once():
    rng = np.random.default_rng(3)
    n = 7  # vertices on integers and half-integers: many centres on edges and vertices
    xs = np.cumsum(rng.integers(1, 4, n)) * 0.5
    ys = np.cumsum(rng.integers(1, 4, n)) * 0.5
    gx, gy = np.meshgrid(xs, ys)
    uv = np.column_stack([gx.ravel(), gy.ravel()])
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j
            quad = [[a, b, c], [a, c, d]] if rng.random() < 0.5 else [[a, b, d], [b, c, d]]
            faces += [t[::-1] if rng.random() < 0.5 else t for t in quad]
    faces = np.array(faces)
    shape = (int(ys[-1]) + 2, int(xs[-1]) + 2)
    r = rasterize_screen(uv, np.ones(len(uv)), faces, shape, fragments=True)
    count = np.bincount(r.fragments.pixel, minlength=shape[0] * shape[1]).reshape(shape)
    cx, cy = np.arange(shape[1]) + 0.5, np.arange(shape[0]) + 0.5
    owned = ((cy >= ys[0]) & (cy < ys[-1]))[:, None] & ((cx >= xs[0]) & (cx < xs[-1]))[None, :]
    np.testing.assert_array_equal(count, owned.astype(int))


def test_degenerate_triangles_cover_nothing():
    uv = np.array([[0.5, 0.5], [4.5, 4.5], [2.5, 2.5], [7.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 0, 3], [3, 3, 3]])  # collinear, repeated corner, a point
    r = rasterize_screen(uv, np.ones(4), faces, (8, 8), fragments=True)
    assert not r.mask.any()
    assert r.fragments.pixel.size == 0
    assert r.fragments.incidence().nnz == 0


@settings(deadline=None, max_examples=10)
@given(seed=st.integers(0, 2**32 - 1))
def test_orientation_does_not_matter(seed):
    rng = np.random.default_rng(seed)
    mesh = bumpy_sphere(rng)
    cam = random_camera(rng, False, 48)
    flipped = Mesh(mesh.vertices, mesh.faces[:, ::-1])
    a = rasterize(mesh, cam, fragments=True)
    b = rasterize(flipped, cam, fragments=True)
    np.testing.assert_array_equal(a.fragments.pixel, b.fragments.pixel)
    np.testing.assert_array_equal(a.fragments.face, b.fragments.face)
    np.testing.assert_array_equal(a.face_id, b.face_id)


# -- closed meshes ------------------------------------------------------------------


@settings(deadline=None, max_examples=10)
@given(seed=st.integers(0, 2**32 - 1), shape=st.sampled_from(["sphere", "torus"]))
def test_closed_mesh_covers_silhouette_pixels_an_even_number_of_times(seed, shape):
    rng = np.random.default_rng(seed)
    if shape == "sphere":
        mesh = bumpy_sphere(rng)
    else:
        t = trimesh.creation.torus(major_radius=0.7, minor_radius=0.25, major_sections=24)
        v = Rotation.random(random_state=int(rng.integers(2**31))).apply(t.vertices)
        mesh = Mesh(v, t.faces)
    cam = random_camera(rng, bool(rng.integers(2)), (64, 48))
    r = rasterize(mesh, cam, fragments=True)
    count = np.asarray(r.fragments.incidence().sum(axis=1)).ravel()
    assert r.mask.any()
    assert np.all(count[r.mask.ravel()] >= 2)
    assert np.all(count % 2 == 0)
    assert np.all(count[~r.mask.ravel()] == 0)


@pytest.mark.parametrize("ortho", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sphere_renders_without_cracks_or_double_cover(seed, ortho):
    rng = np.random.default_rng(seed)
    s = trimesh.creation.icosphere(subdivisions=4)  # outward-oriented, convex
    mesh = Mesh(Rotation.random(random_state=seed).apply(s.vertices), s.faces)
    cam = random_camera(rng, ortho, 160)
    r = rasterize(mesh, cam, fragments=True)
    assert r.mask.sum() > 1000
    np.testing.assert_array_equal(r.mask, ndi.binary_fill_holes(r.mask))
    inc = r.fragments.incidence()
    tri = mesh.vertices[mesh.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centroid = tri.mean(axis=1)
    view = np.broadcast_to(cam.rotation[2], centroid.shape) if ortho else centroid - cam.eye
    front = np.einsum("fk,fk->f", normal, view) < 0
    n_front = np.asarray(inc[:, front].sum(axis=1)).ravel()
    n_all = np.asarray(inc.sum(axis=1)).ravel()
    inside = r.mask.ravel()
    assert np.all(n_front[inside] == 1)
    assert np.all(n_all[inside] == 2)
    assert np.all(front[r.face_id.ravel()[inside]])


@settings(deadline=None, max_examples=15)
@given(seed=st.integers(0, 2**32 - 1), n_points=st.integers(8, 60), ortho=st.booleans())
def test_mask_area_matches_projected_convex_polygon(seed, n_points, ortho):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n_points, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True) * rng.uniform(1, 1.5, (n_points, 1))
    hull = ConvexHull(pts)
    mesh = Mesh(pts, hull.simplices)
    cam = random_camera(rng, ortho, int(rng.integers(40, 200)), fov=60.0)
    uv, _ = cam.project(pts)
    assert uv.min() > 0 and uv.max() < cam.width
    polygon = ConvexHull(uv)  # 2D: volume is the area, area the perimeter
    r = rasterize(mesh, cam)
    assert abs(int(r.mask.sum()) - polygon.volume) <= polygon.area


# -- depth --------------------------------------------------------------------------


@pytest.mark.parametrize("ortho", [False, True])
def test_fragment_depths_lie_on_the_face_planes(ortho):
    rng = np.random.default_rng(7)
    mesh = bumpy_sphere(rng, subdivisions=2)
    cam = random_camera(rng, ortho, 96)
    frag = rasterize(mesh, cam, fragments=True).fragments
    w = cam.width
    centre = np.column_stack([frag.pixel % w + 0.5, frag.pixel // w + 0.5])
    points = cam.unproject(centre, frag.depth)
    tri = mesh.vertices[mesh.faces[frag.face]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    distance = np.einsum("nk,nk->n", points - tri[:, 0], normal)
    assert frag.pixel.size > 1000
    assert np.abs(distance).max() < 1e-9
    # and the point reprojects onto the pixel centre
    np.testing.assert_allclose(cam.project(points)[0], centre, atol=1e-9)


def test_front_most_is_the_smallest_fragment_depth_with_ties_to_the_smallest_face():
    rng = np.random.default_rng(11)
    mesh = bumpy_sphere(rng)
    # each face twice, corners in the same order: bit-identical depths
    doubled = Mesh(mesh.vertices, np.concatenate([mesh.faces, mesh.faces]))
    cam = random_camera(rng, False, 64)
    r = rasterize(doubled, cam, fragments=True)
    frag = r.fragments
    best = np.full(64 * 64, np.inf)
    np.minimum.at(best, frag.pixel, frag.depth)
    np.testing.assert_array_equal(r.depth.ravel(), best)
    # every covered pixel has two faces at identical depth: the lower index wins
    assert np.all(r.face_id[r.mask] < mesh.n_faces)
    single = rasterize(mesh, cam)
    np.testing.assert_array_equal(r.face_id, single.face_id)


# -- containers and errors ---------------------------------------------------------------


def test_fragments_are_ordered_and_incidence_matches():
    rng = np.random.default_rng(5)
    mesh = bumpy_sphere(rng)
    cam = random_camera(rng, False, (50, 40))
    r = rasterize(mesh, cam, fragments=True)
    frag = r.fragments
    assert isinstance(frag, Fragments)
    assert frag.shape == (40, 50) and frag.n_faces == mesh.n_faces
    assert frag.pixel.dtype == np.int64 and frag.face.dtype == np.int64
    key = frag.face * 2000 + frag.pixel
    assert np.all(np.diff(key) > 0)  # by face, then pixel, no duplicates
    inc = frag.incidence()
    assert inc.format == "csr" and inc.shape == (2000, mesh.n_faces)
    rows, cols = inc.nonzero()
    assert set(zip(rows.tolist(), cols.tolist(), strict=True)) == fragment_set(r)
    assert np.all(inc.data == 1.0)
    assert rasterize(mesh, cam).fragments is None
    np.testing.assert_array_equal(r.mask.ravel(), np.asarray(inc.sum(axis=1)).ravel() > 0)
    shuffled = np.random.default_rng(0).permutation(frag.pixel.size)
    other = Fragments(
        frag.pixel[shuffled], frag.face[shuffled], frag.depth[shuffled], (40, 50), mesh.n_faces
    )
    assert (other.incidence() != inc).nnz == 0


def test_points_behind_the_camera_raise():
    mesh = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 5]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="behind the camera"):
        rasterize(mesh, Camera.look_at((0, 0, 3), resolution=16))


def test_bad_inputs_raise_clear_errors():
    uv, z, f = np.zeros((3, 2)), np.ones(3), np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="uv"):
        rasterize_screen(np.zeros((3, 3)), z, f, (4, 4))
    with pytest.raises(ValueError, match="depth"):
        rasterize_screen(uv, np.ones(2), f, (4, 4))
    with pytest.raises(ValueError, match="positive"):
        rasterize_screen(uv, -z, f, (4, 4))
    with pytest.raises(ValueError, match="finite"):
        rasterize_screen(np.full((3, 2), np.nan), z, f, (4, 4))
    with pytest.raises(ValueError, match="face indices"):
        rasterize_screen(uv, z, f + 1, (4, 4))
    with pytest.raises(TypeError, match="integer"):
        rasterize_screen(uv, z, f.astype(float), (4, 4))
    with pytest.raises(ValueError, match="shape"):
        rasterize_screen(uv, z, f, (0, 4))
    with pytest.raises(TypeError, match="Mesh"):
        rasterize("mesh.obj", Camera.default(8))
    with pytest.raises(TypeError, match="Camera"):
        rasterize(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]), None)


def test_orthographic_depth_may_be_negative():
    uv = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0]])
    r = rasterize_screen(uv, np.array([-1.0, -1.0, -1.0]), [[0, 1, 2]], (8, 8), perspective=False)
    assert r.mask.any()
    assert np.all(r.depth[r.mask] == -1.0)


@pytest.mark.data
@pytest.mark.parametrize("view", ["front", "left", "top"])
def test_armadillo_covers_every_pixel_an_even_number_of_times(data_dir, view):
    from otsil import normalize

    t = trimesh.load(data_dir / "armadillo.obj", process=False)
    assert t.is_watertight
    mesh = normalize(Mesh(np.asarray(t.vertices), np.asarray(t.faces)))
    r = rasterize(mesh, Camera.default(512, view), fragments=True)
    count = np.bincount(r.fragments.pixel, minlength=512 * 512)
    assert r.mask.sum() > 10_000
    assert np.all(count % 2 == 0)
    np.testing.assert_array_equal(count > 0, r.mask.ravel())


# -- the mask-only path -------------------------------------------------------------
# rasterize_mask must equal rasterize(...).mask pixel for pixel. On closed,
# consistently oriented faces it rasterizes one screen orientation only; these
# tests map such faces to arbitrary screen positions (folded, self-intersecting,
# edge-on, corners on pixel centres) and compare with the exact rational rule.


def _closed_faces(kind: str) -> np.ndarray:
    """Faces of closed, consistently oriented surfaces (trimesh primitives)."""
    if kind == "box":
        return np.asarray(trimesh.creation.box().faces)
    if kind == "icosahedron":
        return np.asarray(trimesh.creation.icosphere(subdivisions=0).faces)
    if kind == "torus":
        t = trimesh.creation.torus(1.0, 0.4, major_sections=4, minor_sections=3)
        return np.asarray(t.faces)
    if kind == "two boxes":  # two components sharing no vertex
        f = np.asarray(trimesh.creation.box().faces)
        return np.vstack([f, f + 8])
    # a fan glued to its reverse: closed, of zero volume, four faces at each spoke
    fan = np.array([[0, 1 + i, 1 + (i + 1) % 5] for i in range(5)])
    return np.vstack([fan, fan[:, ::-1]])


def _balanced(faces) -> bool:
    """Every directed edge a→b occurs as often as b→a (plain Python)."""
    from collections import Counter

    count = Counter((int(f[k]), int(f[(k + 1) % 3])) for f in faces for k in range(3))
    return all(count[(b, a)] == n for (a, b), n in count.items())


def _every_path(faces) -> list[MaskTopology]:
    """mask_topology's own choice, then the span paths forced: culled if closed, and all faces."""
    none = np.zeros(0, dtype=np.int64)
    own = mask_topology(faces)
    forced = [MaskTopology(k, len(faces), none, none, none, none) for k in ("closed", "open")]
    return [own] + forced[0 if own.kind != "open" else 1 :]


def _exact_mask(uv, faces, shape) -> np.ndarray:
    h, w = shape
    mask = np.zeros(h * w, dtype=bool)
    mask[[p for p, _ in exact_coverage(uv, faces, shape)]] = True
    return mask.reshape(shape)


@pytest.mark.parametrize("kind", ["box", "icosahedron", "torus", "two boxes", "double disc"])
def test_closed_fixtures_are_balanced(kind):
    faces = _closed_faces(kind)
    assert _balanced(faces)
    assert is_closed_oriented(faces)
    if kind != "double disc":  # a 2-manifold: trimesh agrees
        t = trimesh.Trimesh(np.zeros((faces.max() + 1, 3)), faces, process=False)
        assert t.is_watertight and t.is_winding_consistent


@settings(deadline=None, max_examples=60)
@given(seed=st.integers(0, 2**32 - 1), n_faces=st.integers(1, 10), n_vertices=st.integers(2, 6))
def test_is_closed_oriented_equals_directed_edge_count(seed, n_faces, n_vertices):
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, n_vertices, (n_faces, 3))
    if rng.random() < 0.5:  # often balanced: add reversed copies, maybe drop one
        faces = np.vstack([faces, faces[rng.permutation(n_faces)][:, ::-1]])
        faces = faces[: len(faces) - int(rng.integers(2))]
    assert is_closed_oriented(faces) == _balanced(faces)


@settings(deadline=None, max_examples=60)
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(["grid", "float", "ninths", "collinear", "huge"]),
    surface=st.sampled_from(["box", "icosahedron", "torus", "two boxes", "double disc"]),
)
def test_mask_of_arbitrarily_folded_closed_surfaces_equals_exact_rule(seed, kind, surface):
    rng = np.random.default_rng(seed)
    faces = _closed_faces(surface)
    uv = _coordinates(rng, kind, int(faces.max()) + 1)  # any screen positions: folds galore
    shape = (int(rng.integers(3, 11)), int(rng.integers(3, 11)))
    expected = _exact_mask(uv, faces, shape)
    paths = _every_path(faces)
    assert [t.kind for t in paths] == ["closed" if surface == "double disc" else "manifold",
                                       "closed", "open"]  # fmt: skip
    for topology in paths:
        np.testing.assert_array_equal(
            rasterize_mask_screen(uv, faces, shape, topology=topology), expected, topology.kind
        )
    np.testing.assert_array_equal(rasterize_mask_screen(uv, faces, shape), expected)


@settings(deadline=None, max_examples=60)
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(["grid", "float", "ninths", "collinear", "huge"]),
    n_faces=st.integers(1, 8),
)
def test_mask_of_triangle_soups_equals_exact_rule(seed, kind, n_faces):
    rng = np.random.default_rng(seed)
    n_vertices = int(rng.integers(3, 3 + 2 * n_faces))
    uv = _coordinates(rng, kind, n_vertices)
    faces = rng.integers(0, n_vertices, (n_faces, 3))
    shape = (int(rng.integers(3, 12)), int(rng.integers(3, 12)))
    expected = _exact_mask(uv, faces, shape)
    np.testing.assert_array_equal(rasterize_mask_screen(uv, faces, shape), expected)
    for topology in _every_path(faces):
        np.testing.assert_array_equal(
            rasterize_mask_screen(uv, faces, shape, topology=topology), expected, topology.kind
        )


def test_culling_needs_consistent_orientation():
    # A box seen along an axis: two front and two back triangles, the sides edge-on.
    box = trimesh.creation.box()
    mesh = Mesh(np.asarray(box.vertices), np.asarray(box.faces))
    cam = Camera.look_at((0, 0, 5), resolution=16, orthographic=True, extent=2.0)
    full = rasterize(mesh, cam).mask
    assert full.sum() > 20
    np.testing.assert_array_equal(rasterize_mask(mesh, cam), full)
    front = np.flatnonzero(np.asarray(box.face_normals)[:, 2] > 0.5)
    faces = mesh.faces.copy()
    faces[front[0]] = faces[front[0], ::-1]  # one triangle turned over
    bad = Mesh(mesh.vertices, faces)
    assert not is_closed_oriented(faces)
    np.testing.assert_array_equal(rasterize_mask(bad, cam), full)
    # Forcing the culled path on it loses pixels: the check is what makes culling safe.
    assert mask_topology(faces).kind == "open"
    none = np.zeros(0, dtype=np.int64)
    culled = MaskTopology("closed", len(faces), none, none, none, none)
    assert rasterize_mask(bad, cam, topology=culled).sum() < full.sum()


def test_is_closed_oriented_on_open_flipped_and_repeated_faces():
    faces = np.asarray(trimesh.creation.icosphere(subdivisions=1).faces)
    assert is_closed_oriented(faces)
    assert not is_closed_oriented(faces[1:])  # a hole
    flipped = faces.copy()
    flipped[3] = flipped[3, ::-1]
    assert not is_closed_oriented(flipped)
    assert not is_closed_oriented(np.vstack([faces, faces[:1]]))  # a face twice
    assert is_closed_oriented(np.vstack([faces, faces[:1], faces[:1, ::-1]]))  # and its reverse
    assert is_closed_oriented(np.zeros((0, 3), dtype=np.int64))
    assert not is_closed_oriented([[0, 1, 2]])


@settings(deadline=None, max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), edit=st.sampled_from(["none", "drop", "flip", "twice"]))
def test_mask_topology_matches_trimesh_and_pairs_each_edge(seed, edit):
    rng = np.random.default_rng(seed)
    faces = np.asarray(trimesh.creation.icosphere(subdivisions=int(rng.integers(0, 2))).faces)
    k = int(rng.integers(len(faces)))
    if edit == "drop":
        faces = np.delete(faces, k, axis=0)
    elif edit == "flip":
        faces = faces.copy()
        faces[k] = faces[k, ::-1]
    elif edit == "twice":  # a face and its reverse added: balanced, not a manifold
        faces = np.vstack([faces, faces[k], faces[k, ::-1]])
    topo = mask_topology(faces)
    t = trimesh.Trimesh(np.zeros((faces.max() + 1, 3)), faces, process=False)
    manifold = t.is_watertight and t.is_winding_consistent
    assert (topo.kind == "manifold") == manifold
    assert (topo.kind != "open") == _balanced(faces)
    if manifold:
        assert topo.tail.size == 3 * len(faces) // 2
        for a, b, fl, fr in zip(topo.tail, topo.head, topo.left, topo.right, strict=True):
            assert (a, b) in {(faces[fl][k], faces[fl][(k + 1) % 3]) for k in range(3)}
            assert (b, a) in {(faces[fr][k], faces[fr][(k + 1) % 3]) for k in range(3)}


@pytest.mark.parametrize("ortho", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_mask_of_spheres_and_folded_spheres_matches_rasterize_and_rays(seed, ortho):
    rng = np.random.default_rng(seed)
    mesh = bumpy_sphere(rng)
    if seed % 2:  # push a cap through the opposite side: a self-intersecting closed surface
        v = mesh.vertices.copy()
        axis = Rotation.random(random_state=seed).apply([0.0, 0.0, 1.0])
        h = v @ axis
        cap = h > 0.2
        v[cap] -= (2.2 * (h[cap] - 0.2))[:, None] * axis
        mesh = Mesh(v, mesh.faces)
        assert count_self_intersections(mesh) > 0
    assert is_closed_oriented(mesh.faces)
    cam = random_camera(rng, ortho, (48, 40))
    mask = rasterize_mask(mesh, cam)
    np.testing.assert_array_equal(mask, rasterize(mesh, cam).mask)
    for topology in _every_path(mesh.faces):
        np.testing.assert_array_equal(rasterize_mask(mesh, cam, topology=topology), mask)
    hit, _ = ray_oracle(mesh, cam)
    ok = ~near_edge(mesh, cam)
    np.testing.assert_array_equal(mask.ravel()[ok], hit.any(axis=1)[ok])


@pytest.mark.parametrize("view", ["box edge-on", "disc edge-on", "disc nearly edge-on"])
def test_mask_of_surfaces_seen_edge_on(view):
    # Orthographic views whose projected corners lie on pixel centres and corners.
    if view == "box edge-on":
        t = trimesh.creation.box(extents=(4.0, 3.0, 2.0))
        t.apply_translation((0.25, 0.0, 0.0))  # x sides through pixel centres, y on corners
        eye = (0.0, 0.0, 10.0)
    else:
        t = trimesh.creation.icosphere(subdivisions=1)
        t = trimesh.Trimesh(t.vertices * [3.0, 3.0, 0.0], t.faces, process=False)  # flat, closed
        eye = (0.0, 10.0, 0.0) if view == "disc edge-on" else (0.0, 10.0, 1.0)
    mesh = Mesh(np.asarray(t.vertices), np.asarray(t.faces))
    up = (0, 0, 1) if "disc" in view else (0, 1, 0)
    cam = Camera.look_at(eye, up=up, resolution=(24, 20), orthographic=True, extent=10.0)
    uv, _ = cam.project(mesh.vertices)
    expected = _exact_mask(uv, mesh.faces, (20, 24))
    mask = rasterize_mask(mesh, cam)
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(mask, rasterize(mesh, cam).mask)
    for topology in _every_path(mesh.faces):
        np.testing.assert_array_equal(rasterize_mask(mesh, cam, topology=topology), expected)
    if view == "disc edge-on":
        assert not mask.any()
    else:
        assert mask.sum() >= (20 if view == "box edge-on" else 8), mask.sum()


def test_mask_inputs_are_checked():
    tri = ([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], (4, 4))
    with pytest.raises(TypeError, match="MaskTopology"):
        rasterize_mask_screen(*tri, topology="manifold")
    with pytest.raises(ValueError, match="describes 2 faces"):
        rasterize_mask_screen(*tri, topology=mask_topology([[0, 1, 2], [0, 2, 1]]))
    with pytest.raises(ValueError, match="faces"):
        rasterize_mask_screen([[0, 0], [1, 0], [0, 1]], [[0, 1]], (4, 4))
    with pytest.raises(ValueError, match="face indices"):
        rasterize_mask_screen([[0, 0], [1, 0], [0, 1]], [[0, 1, 3]], (4, 4))
    with pytest.raises(ValueError, match="faces"):
        is_closed_oriented([[0, 1]])
    with pytest.raises(TypeError, match="integer"):
        is_closed_oriented([[0.0, 1.0, 2.0]])
    with pytest.raises(ValueError, match="non-negative"):
        is_closed_oriented([[0, 1, -1]])
    with pytest.raises(TypeError, match="Mesh"):
        rasterize_mask("mesh", Camera.default(8))


@pytest.mark.data
@pytest.mark.parametrize("name", ["armadillo", "suzanne", "spot"])
@pytest.mark.parametrize("view", ["front", "left", "top"])
def test_mask_of_benchmark_meshes_matches_rasterize(data_dir, name, view):
    from otsil import normalize
    from otsil.data import load

    mesh = normalize(load(name))
    assert is_closed_oriented(mesh.faces) == (name != "suzanne")
    assert mask_topology(mesh.faces).kind == ("open" if name == "suzanne" else "manifold")
    cam = Camera.default(1024 if name == "armadillo" and view == "front" else 384, view)
    full = rasterize(mesh, cam).mask
    assert full.sum() > 1000
    np.testing.assert_array_equal(rasterize_mask(mesh, cam), full)
    for topology in _every_path(mesh.faces):
        np.testing.assert_array_equal(rasterize_mask(mesh, cam, topology=topology), full)
