"""Several views at once: rigs, the combination rule, and shape from two silhouettes."""

from __future__ import annotations

import numpy as np
import pytest

from otsil import shapes
from otsil.camera import Camera
from otsil.mesh import Mesh
from otsil.metrics import iou
from otsil.morph import morph
from otsil.multiview import (
    RIM_FLOOR,
    RIM_WIDTH,
    combine_velocities,
    groove_fill,
    rim_distance,
    ring_cameras,
    sphere_cameras,
    vertex_normals,
    view_weights,
)
from otsil.raster import rasterize


@pytest.mark.parametrize("rig", [ring_cameras, sphere_cameras])
@pytest.mark.parametrize("k", [1, 2, 5, 16])
def test_rigs_look_at_the_origin_from_the_default_distance(rig, k):
    cams = rig(k, resolution=64)
    assert len(cams) == k
    front = Camera.default(64)
    np.testing.assert_allclose(cams[0].eye, front.eye, atol=1e-12)
    for cam in cams:
        uv, depth = cam.project(np.zeros((1, 3)))
        np.testing.assert_allclose(uv, [[32.0, 32.0]], atol=1e-9)
        assert depth[0] == pytest.approx(np.linalg.norm(front.eye))
    eyes = np.array([c.eye for c in cams])
    if k > 1:  # distinct, spread-out positions
        d = np.linalg.norm(eyes[:, None] - eyes[None], axis=2) + np.eye(k) * 1e9
        assert d.min() > 0.5 * np.linalg.norm(front.eye) * np.sqrt(4 * np.pi / k) / 2


def test_one_view_is_passed_through_unchanged():
    m = shapes.sphere(1)
    v = np.random.default_rng(0).normal(size=(m.n_vertices, 3))
    assert combine_velocities(m, [Camera.default(32)], [v]) is v


def test_mean_rule_is_the_plain_average_and_facing_favours_the_contour():
    m = shapes.sphere(2)
    cams = ring_cameras(2, resolution=32)  # front (+z) and back (-z)
    rng = np.random.default_rng(1)
    vs = [rng.normal(size=(m.n_vertices, 3)) for _ in cams]
    np.testing.assert_allclose(combine_velocities(m, cams, vs, "mean"), 0.5 * (vs[0] + vs[1]))
    cam = Camera.default(32)
    w = view_weights(m, [cam], "facing")[0]
    # on a sphere the normal is the position; the perspective rim is where n ⟂ the ray
    n = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    ray = m.vertices - cam.eye
    facing = np.abs(np.einsum("ij,ij->i", n, ray / np.linalg.norm(ray, axis=1, keepdims=True)))
    assert w[np.argmax(facing)] < RIM_FLOOR + 0.05  # faces the camera
    assert w[np.argmin(facing)] > 0.9  # on the rim of the front view
    assert np.corrcoef(w, -facing)[0, 1] > 0.99
    with pytest.raises(ValueError, match="rule"):
        view_weights(m, cams, "median")


def test_rim_distance_is_small_on_the_outline_and_the_radius_at_the_centre():
    m = shapes.sphere(4)
    cam = Camera.default(128)
    d = rim_distance(m, cam)
    # independent: the perspective outline of a unit sphere seen from distance D is a
    # circle of angular radius asin(1/D); the front vertex projects to its centre
    dist = np.linalg.norm(cam.eye)
    radius_px = cam.focal * np.tan(np.arcsin(1 / dist))
    front = np.argmax(m.vertices @ (cam.eye / dist))
    assert d[front] == pytest.approx(radius_px, abs=1.5)
    n = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    ray = m.vertices - cam.eye
    facing = np.abs(np.einsum("ij,ij->i", n, ray / np.linalg.norm(ray, axis=1, keepdims=True)))
    assert np.all(d[facing < 0.02] <= 1.5)  # on the contour generator
    uv, _ = cam.project(m.vertices)
    centre = np.linalg.norm(uv - cam.principal, axis=1)
    np.testing.assert_allclose(d, np.abs(radius_px - centre), atol=1.5)
    far = Camera.look_at((0, 0, 3.5), target=(10, 0, 0), resolution=32)  # sphere off-screen
    assert np.all(np.isinf(rim_distance(m, far)))


def _rim_distance_on_the_whole_image(mesh, cam):
    from scipy.ndimage import distance_transform_edt

    mask = rasterize(mesh, cam).mask
    dist = np.where(mask, distance_transform_edt(mask), distance_transform_edt(~mask)) - 0.5
    uv, _ = cam.project(mesh.vertices)
    j, i = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    ok = (i >= 0) & (i < cam.height) & (j >= 0) & (j < cam.width)
    out = np.full(mesh.n_vertices, np.inf)
    out[ok] = dist[i[ok], j[ok]]
    return out


@pytest.mark.parametrize(
    "eye, target",
    [((0.0, 0.0, 6.0), (0, 0, 0)), ((1.5, 0.5, 4.0), (0, 0, 0)), ((0.0, 0.0, 3.5), (0.9, 0.2, 0))],
)
def test_rim_distance_on_its_window_equals_the_whole_image_transform(eye, target):
    # a lumpy mesh, small in the image, oblique, and cut by two image borders
    m = shapes.sphere(3)
    rng = np.random.default_rng(4)
    m = Mesh(m.vertices * (1 + 0.15 * rng.standard_normal((m.n_vertices, 1))), m.faces)
    cam = Camera.look_at(eye, target=target, resolution=(80, 64))
    expected = _rim_distance_on_the_whole_image(m, cam)
    np.testing.assert_array_equal(rim_distance(m, cam), expected)


def test_rim_rule_keeps_the_normal_part_of_the_views_that_see_the_vertex_on_their_outline():
    m = shapes.sphere(3)
    cams = ring_cameras(2, resolution=192, start=90.0)  # along +x and -x
    n = vertex_normals(m)
    rng = np.random.default_rng(2)
    vs = [rng.normal(size=(m.n_vertices, 3)) for _ in cams]
    v = combine_velocities(m, cams, vs, "rim")
    np.testing.assert_allclose(np.cross(v, n), 0.0, atol=1e-12)  # along the normal only
    w = view_weights(m, cams, "rim")
    expected = sum(wk * np.einsum("ij,ij->i", vk, n) for wk, vk in zip(w, vs, strict=True))
    # a convex sphere has no groove to fill: the silhouette part alone
    np.testing.assert_allclose(
        np.einsum("ij,ij->i", v, n), expected / np.maximum(w.sum(0), 1), rtol=1e-12, atol=1e-15
    )
    # both cameras look along x: vertices near the poles ±x sit inside both outlines
    poles = np.abs(m.vertices[:, 0]) > 0.95
    assert poles.any() and np.all(w[:, poles] < 1e-3)
    assert np.all(np.linalg.norm(v[poles], axis=1) < 1e-2 * np.linalg.norm(vs[0][poles], axis=1))
    # each view's contour generator (n ⟂ ray: x = ±1/D on a unit sphere) projects within
    # a pixel of the outline: weight at least exp(−(1 / RIM_WIDTH)²) there
    for k, cam in enumerate(cams):
        ray = m.vertices - cam.eye
        on = np.abs(np.einsum("ij,ij->i", n, ray)) < 0.02 * np.linalg.norm(ray, axis=1)
        assert on.any() and np.all(w[k, on] > np.exp(-((1 / RIM_WIDTH) ** 2)))
        assert np.all(w[1 - k, on] < 1e-3)  # and is deep inside the other view's outline


def _dented_sphere(depth: float = 0.1) -> tuple[Mesh, int]:
    m = shapes.sphere(3)
    top = int(np.argmax(m.vertices[:, 1]))  # the +y pole
    v = m.vertices.copy()
    v[top] *= 1 - depth
    return Mesh(v, m.faces), top


def test_groove_fill_lifts_a_dent_to_its_neighbours_and_leaves_convex_parts_alone():
    m, top = _dented_sphere()
    g = groove_fill(m)
    # independent: the pole's neighbours are the vertices sharing a face with it
    ring = np.unique(m.faces[np.any(m.faces == top, axis=1)])
    ring = ring[ring != top]
    normal = vertex_normals(m)[top]
    height = (m.vertices[ring].mean(axis=0) - m.vertices[top]) @ normal
    assert height > 0.05  # the dent is there: its neighbours' mean is above it
    np.testing.assert_allclose(g[top], height * normal, rtol=1e-12)
    others = np.ones(m.n_vertices, dtype=bool)
    others[top] = False
    np.testing.assert_array_equal(g[others], 0.0)  # a sphere elsewhere: nothing to fill
    np.testing.assert_array_equal(groove_fill(shapes.sphere(3)), 0.0)


def test_rim_rule_fills_a_groove_that_no_view_sees_on_its_outline():
    m, top = _dented_sphere()
    cams = ring_cameras(2, resolution=192)  # front and back: the +y pole is inside both outlines
    w = view_weights(m, cams, "rim")
    assert np.all(w[:, top] < 1e-6)
    vs = [np.zeros((m.n_vertices, 3)) for _ in cams]
    v = combine_velocities(m, cams, vs, "rim")
    np.testing.assert_allclose(v[top], (1 - w[:, top].sum()) * groove_fill(m)[top], rtol=1e-12)
    assert v[top] @ vertex_normals(m)[top] > 0.05  # outward, back towards the sphere
    np.testing.assert_array_equal(combine_velocities(m, cams, vs, "rim", fill=0.0), 0.0)


def test_a_list_with_one_view_gives_the_single_view_history():
    target = rasterize(shapes.box(), Camera.default(96)).mask
    a = morph(shapes.sphere(2), target, iterations=5)
    b = morph(shapes.sphere(2), [(Camera.default(96), target)], iterations=5)
    assert [r.iou for r in a.history] == [r.iou for r in b.history]
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)


def test_two_orthogonal_views_of_a_box_recover_a_box_like_shape():
    box = Mesh(shapes.box().vertices * [1.4, 0.7, 0.9], shapes.box().faces)
    front, right = ring_cameras(4, resolution=96)[:2]
    top = Camera.look_at((0, 3.5, 0), up=(0, 0, -1), resolution=96)
    views = [(c, rasterize(box, c).mask) for c in (front, right)]
    held_out = rasterize(box, top).mask
    source = shapes.sphere(3)
    r = morph(source, views, iterations=40, normalize=False, integrator_options={"lr": 0.1})
    before = iou(rasterize(source, top).mask, held_out)
    after = iou(rasterize(r.mesh, top).mask, held_out)
    assert r.history[-1].view_iou[0] > r.history[0].view_iou[0] + 0.1
    assert r.history[-1].view_iou[1] > r.history[0].view_iou[1] + 0.1
    assert after > before + 0.1, (before, after)


def test_combine_options_reach_the_rim_rule():
    # independent: one plain gradient step (lr 1) moves the mesh by the combined velocity,
    # which we rebuild from each view's own velocity estimate with the same options
    from otsil.strategies import Target, make_strategy

    box = Mesh(shapes.box().vertices * [1.4, 0.7, 0.9], shapes.box().faces)
    cams = ring_cameras(2, resolution=64, start=30.0)
    views = [(c, rasterize(box, c).mask) for c in cams]
    m = shapes.sphere(2)
    strat = make_strategy("centroids")
    vs = [strat.velocity(m, c, Target.from_mask(mask)).velocity for c, mask in views]
    options = {"rim_width": 4.0, "fill": 0.0}
    expected = combine_velocities(m, cams, vs, "rim", **options)
    default = combine_velocities(m, cams, vs, "rim")
    assert np.abs(expected - default).max() > 1e-3  # the options matter here
    kw = dict(iterations=1, normalize=False, strategy="centroids", integrator="gd")
    kw["integrator_options"] = {"lr": 1.0}
    r = morph(m, views, combine_options=options, **kw)
    np.testing.assert_allclose(r.mesh.vertices - m.vertices, expected, rtol=1e-9, atol=1e-12)
    with pytest.raises(TypeError, match="rim_widht"):
        morph(m, views, combine_options={"rim_widht": 4.0}, **kw)
    with pytest.raises(ValueError, match="fill"):
        morph(m, views, combine_options={"fill": -1.0}, **kw)


def _three_views():
    box = Mesh(shapes.box().vertices * [1.4, 0.7, 0.9], shapes.box().faces)
    cams = ring_cameras(3, resolution=48, elevation=10.0)
    return [(c, rasterize(box, c).mask) for c in cams]


def test_each_view_is_rasterized_once_per_iteration(monkeypatch):
    # the IoU after a step and the rim weights of the next step share one mask per view
    import otsil.raster as raster

    calls = []
    real = raster.rasterize_mask_screen

    def counting(uv, faces, shape, **kw):
        calls.append(shape)
        return real(uv, faces, shape, **kw)

    monkeypatch.setattr(raster, "rasterize_mask_screen", counting)
    views, n = _three_views(), 4
    kw = dict(iterations=n, strategy="centroids", refine=None, save=None)
    r = morph(shapes.sphere(2), views, **kw)
    assert r.stopped == "iterations"
    # one mask per view at the start and after each step; none rendered again for the weights
    assert len(calls) == len(views) * (n + 1), len(calls)
    assert all(r.seconds["combine"] > 0 for r in r.history[1:])


def test_shared_masks_change_nothing_and_are_dropped_with_new_faces(monkeypatch):
    # independent: the same run with every rim weight rendered afresh; a refiner that
    # shrinks the mesh at iteration 2 makes a stale mask (the old shape's) give other weights
    import otsil.multiview as mv

    views = _three_views()

    def shrink(record, mesh):
        return Mesh(0.8 * mesh.vertices, mesh.faces) if record.iteration == 1 else None

    kw = dict(iterations=4, strategy="centroids", refine=shrink, save=None)
    shared = morph(shapes.sphere(2), views, **kw)
    real = mv.rim_distance
    monkeypatch.setattr(mv, "rim_distance", lambda m, c, *, topology=None, mask=None: real(
        m, c, topology=topology))  # fmt: skip
    fresh = morph(shapes.sphere(2), views, **kw)
    np.testing.assert_array_equal(shared.mesh.vertices, fresh.mesh.vertices)
    assert [r.iou for r in shared.history] == [r.iou for r in fresh.history]


def test_combine_with_given_masks_equals_rendering_them():
    from otsil.raster import rasterize_mask

    m = shapes.sphere(2)
    cams = ring_cameras(3, resolution=64)
    rng = np.random.default_rng(0)
    vs = [rng.normal(size=m.vertices.shape) for _ in cams]
    masks = [rasterize_mask(m, c) for c in cams]
    expected = combine_velocities(m, cams, vs, "rim")
    np.testing.assert_array_equal(combine_velocities(m, cams, vs, "rim", masks=masks), expected)
    wrong = [np.zeros_like(masks[0])] + masks[1:]  # a different mask does change the weights
    assert np.abs(combine_velocities(m, cams, vs, "rim", masks=wrong) - expected).max() > 1e-6
