"""The pixel strategy's cone lift (``Pixels(footprint="cone")``) and its footprint overlaps.

The overlap areas are checked against an exact Sutherland–Hodgman clipping of
each projected triangle against each pixel square in rational arithmetic,
written here independently of :func:`otsil.raster.footprint_overlaps`; the lift
against an operator assembled from those reference areas by hand.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from otsil import Camera, Mesh, shapes
from otsil.raster import footprint_overlaps, rasterize
from otsil.strategies import Pixels, PixelsW1


def clip_area(tri, col, row) -> Fraction:
    """Exact area of the triangle ``tri`` (3 Fraction pairs) inside the pixel square."""
    poly = list(tri)
    for axis, bound, sign in ((0, col, 1), (0, col + 1, -1), (1, row, 1), (1, row + 1, -1)):
        out = []
        for a, b in zip(poly, poly[1:] + poly[:1], strict=True):
            da, db = sign * (a[axis] - bound), sign * (b[axis] - bound)
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                t = da / (da - db)
                out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
        poly = out
        if not poly:
            return Fraction(0)
    s = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(poly, poly[1:] + poly[:1], strict=True))
    return abs(s) / 2


def reference_areas(uv, faces, shape):
    """{(pixel, face): exact overlap area} over every pixel of the image."""
    h, w = shape
    q = [(Fraction(float(x)), Fraction(float(y))) for x, y in uv]
    out = {}
    for f, tri in enumerate(faces):
        t = [q[k] for k in tri]
        for i in range(h):
            for j in range(w):
                a = clip_area(t, j, i)
                if a > 0:
                    out[(i * w + j, f)] = a
    return out


coord = st.floats(-1.5, 6.5, allow_nan=False, width=32)
quarter = st.integers(-6, 26).map(lambda k: k / 4)  # corners on pixel sides and centres
triangles = st.lists(
    st.tuples(st.one_of(coord, quarter), st.one_of(coord, quarter)), min_size=3, max_size=6
)


@settings(max_examples=150, deadline=None)
@given(triangles, st.integers(0, 3))
def test_overlap_areas_match_exact_clipping(points, n_extra):
    uv = np.array(points, dtype=np.float64)
    v = len(uv)
    faces = np.array([[0, 1, 2]] + [[k % v, (k + 1) % v, (k + 2) % v] for k in range(n_extra)])
    shape = (5, 6)
    fp = footprint_overlaps(uv, faces, shape)
    ref = reference_areas(uv, faces, shape)
    got = dict(zip(zip(fp.pixel.tolist(), fp.face.tolist(), strict=True), fp.area, strict=True))
    for key, a in ref.items():
        if a > 1e-9:
            assert key in got, f"missing pair {key} of area {float(a)}"
            assert got[key] == pytest.approx(float(a), abs=1e-9)
    for key, a in got.items():
        assert a == pytest.approx(float(ref.get(key, 0)), abs=1e-9), key


def test_overlap_areas_sum_to_projected_area():
    """Every pixel listed: a face's overlaps tile its projection (a partition of the plane)."""
    mesh = shapes.sphere(2)
    cam = Camera.default(48)
    uv, _ = cam.project(mesh.vertices)
    fp = footprint_overlaps(uv, mesh.faces, (48, 48))
    c = uv[mesh.faces]
    area = 0.5 * np.abs(
        (c[:, 1, 0] - c[:, 0, 0]) * (c[:, 2, 1] - c[:, 0, 1])
        - (c[:, 1, 1] - c[:, 0, 1]) * (c[:, 2, 0] - c[:, 0, 0])
    )
    per_face = np.bincount(fp.face, weights=fp.area, minlength=mesh.n_faces)
    np.testing.assert_allclose(per_face, area, atol=1e-9, rtol=1e-9)


def reference_lift(mesh, camera, strategy, u):
    """The cone lift of per-pixel vectors ``u`` by hand: area-weighted face means, vertex means."""
    res = camera.width
    r = rasterize(mesh, camera)
    sample_of = -np.ones(res * res, dtype=int)
    pix = np.flatnonzero(r.mask.ravel())
    sample_of[pix] = np.arange(pix.size)
    uv, _ = camera.project(mesh.vertices)
    ref = reference_areas(uv, mesh.faces, (res, res))
    face_sum = np.zeros((mesh.n_faces, 2))
    face_w = np.zeros(mesh.n_faces)
    for (p, f), a in ref.items():
        s = sample_of[p]
        if s < 0 or a <= 1e-10:
            continue
        face_sum[f] += float(a) * u[s]
        face_w[f] += float(a)
    covered = face_w > 0
    face_vec = np.zeros_like(face_sum)
    face_vec[covered] = face_sum[covered] / face_w[covered, None]
    vec = np.zeros((mesh.n_vertices, 2))
    n = np.zeros(mesh.n_vertices)
    for f in np.flatnonzero(covered):
        for v in mesh.faces[f]:
            vec[v] += face_vec[f]
            n[v] += 1
    vec[n > 0] /= n[n > 0, None]
    # each vertex backprojects its mean image vector at itself
    return camera.backproject(mesh.vertices, vec, strategy.lift)


@pytest.mark.parametrize("lift", ["pinv", "transpose"])
def test_cone_lift_matches_hand_assembly(lift):
    mesh = shapes.sphere(1)
    cam = Camera.default(12)
    strategy = PixelsW1(footprint="cone", resolution=None, lift=lift)
    samples = strategy.sample(mesh, cam)
    u = np.random.default_rng(3).normal(size=(samples.n, 2))
    got = np.asarray(samples.lift @ u.ravel()).reshape(-1, 3)
    want = reference_lift(mesh, cam, strategy, u)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    assert np.count_nonzero(np.linalg.norm(want, axis=1)) > 0.9 * mesh.n_vertices
    # the operator's adjoint is its transpose
    y = np.random.default_rng(4).normal(size=3 * mesh.n_vertices)
    assert samples.lift.rmatvec(y) @ u.ravel() == pytest.approx(y @ (samples.lift @ u.ravel()))


def test_cone_reaches_faces_between_centres_and_keeps_uniform_motion():
    """Small faces miss every centre, not the cone; a uniform image motion still lifts to it."""
    mesh = shapes.sphere(3)
    cam = Camera.default(16)
    centre = PixelsW1(resolution=None).sample(mesh, cam)
    cone = PixelsW1(resolution=None, footprint="cone").sample(mesh, cam)
    u = np.tile([1.0, 0.0], (cone.n, 1))

    def reached(samples):
        vel = np.asarray(samples.lift @ np.tile([1.0, 0.0], samples.n)).reshape(-1, 3)
        return np.linalg.norm(vel, axis=1) > 0, vel

    r_centre, _ = reached(centre)
    r_cone, vel = reached(cone)
    assert r_cone.sum() > r_centre.sum()
    assert np.all(r_cone >= r_centre)
    # "all" averaging of a uniform motion: every reached vertex moves its projection by (1, 0)
    pts = mesh.vertices[r_cone]
    image = cam.push_forward(pts, vel[r_cone])
    np.testing.assert_allclose(image, np.tile([1.0, 0.0], (len(pts), 1)), atol=1e-9)
    del u


def test_sum_average_weighs_by_area():
    """With ``average="sum"`` the faces' weights are their areas: the centre counts' scale."""
    mesh = Mesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    cam = Camera.default(32)
    s = Pixels(p=1, footprint="cone", resolution=None, average="sum", lift="transpose")
    samples = s.sample(mesh, cam)
    grad = np.tile([1.0, 0.0], (samples.n, 1))
    c = Pixels(p=1, footprint="centre", resolution=None, average="sum", lift="transpose")
    cs = c.sample(mesh, cam)
    v_cone = np.asarray(samples.lift @ grad.ravel()).reshape(-1, 3)
    v_centre = np.asarray(cs.lift @ np.tile([1.0, 0.0], cs.n)).reshape(-1, 3)
    # on the plane z = 0 facing the camera ∂u/∂x is one constant, so the x components sum
    # to it times twice the faces' total weight: the square's projected area (cone), or
    # the number of pixel centres it covers, each by one of its two faces (centre)
    uv, _ = cam.project(mesh.vertices)
    side = uv[:, 0].max() - uv[:, 0].min()
    n_centres = rasterize(mesh, cam).mask.sum()
    assert n_centres != pytest.approx(side**2, rel=0.01)  # the two weights differ here
    assert v_cone[:, 0].sum() / v_centre[:, 0].sum() == pytest.approx(side**2 / n_centres)


def test_footprint_is_checked():
    with pytest.raises(ValueError, match="footprint"):
        Pixels(footprint="ray")


def test_moving_cone_lift_counts_only_moving_pixels():
    """``average="moving"`` with the cone: with every pixel moving it is ``"all"``; a still
    pixel's faces are pooled over the moving pixels only."""
    mesh, cam = shapes.sphere(2), Camera.default(24)
    target = rasterize(mesh.with_vertices(mesh.vertices * 0.7 + [0.3, 0, 0]), cam).mask
    all_ = PixelsW1(resolution=None, footprint="cone")
    moving = PixelsW1(resolution=None, footprint="cone", average="moving")
    s_all = all_.sample(mesh, cam)
    g = np.random.default_rng(5).normal(size=(s_all.n, 2))
    from types import SimpleNamespace

    def lift(strategy, grad):
        samples = strategy.sample(mesh, cam)
        vel, _ = strategy.lift_velocity(mesh, samples, target, SimpleNamespace(gradient=grad))
        return vel

    np.testing.assert_allclose(lift(moving, g), lift(all_, g), rtol=1e-12, atol=1e-14)
    still = g.copy()
    still[::2] = 0.0  # half the pixels still: "moving" differs from "all"
    v_moving, v_all = lift(moving, still), lift(all_, still)
    assert np.abs(v_moving).sum() > np.abs(v_all).sum()
