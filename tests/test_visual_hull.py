"""Visual hull carving, view consistency and the Chamfer distance."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from otsil import shapes
from otsil.camera import Camera
from otsil.mesh import Mesh
from otsil.morph import morph
from otsil.raster import rasterize
from otsil.visual_hull import (
    _sample_surface,
    carve,
    chamfer_distance,
    point_surface_distance,
    surface_distance,
    view_consistency,
    visual_hull,
)


def ortho(eye, up=(0, 1, 0), res=128):
    return Camera.look_at(eye, up=up, resolution=res, orthographic=True, extent=2.4)


def test_three_axis_views_of_a_sphere_carve_the_steinmetz_solid():
    sphere = Mesh(shapes.sphere(4).vertices * 0.8, shapes.sphere(4).faces)
    cams = [ortho((0, 0, 3)), ortho((3, 0, 0)), ortho((0, 3, 0), up=(0, 0, -1))]
    views = [(c, rasterize(sphere, c).mask) for c in cams]
    hull = visual_hull(views, resolution=96)
    t = trimesh.Trimesh(hull.vertices, hull.faces, process=False)
    assert t.is_watertight and t.volume > 0
    # the intersection of three orthogonal cylinders of radius r has volume 8 (2 - sqrt 2) r³
    assert t.volume == pytest.approx(8 * (2 - np.sqrt(2)) * 0.8**3, rel=0.03)
    assert np.all(view_consistency(views) > 0.95)


def test_carving_keeps_exactly_the_voxels_seen_inside_every_mask():
    cam = ortho((0, 0, 3), res=16)
    mask = np.zeros((16, 16), bool)
    mask[4:8, 10:14] = True
    occ = carve([(cam, mask)], resolution=8, bound=1.2)
    # independent: a voxel column (x, y) survives iff its centre's pixel is in the mask
    axis = -1.2 + 0.3 * (np.arange(8) + 0.5)
    for ix, x in enumerate(axis):
        for iy, y in enumerate(axis):
            u, v = cam.project(np.array([[x, y, 0.0]]))[0][0]
            assert occ[ix, iy].all() == mask[int(v), int(u)]
            assert occ[ix, iy].all() or not occ[ix, iy].any()


def test_chamfer_distance_measures_the_gap_between_surfaces():
    s = shapes.sphere(3)
    bigger = Mesh(s.vertices * 1.1, s.faces)
    assert chamfer_distance(s, s) < 0.02
    assert chamfer_distance(s, bigger) == pytest.approx(0.1, abs=0.02)
    assert chamfer_distance(s, bigger) == pytest.approx(chamfer_distance(bigger, s), rel=0.05)


def test_point_surface_distance_matches_the_distance_to_a_box():
    box = shapes.box()  # [-0.5, 0.5]^3, 12 triangles
    rng = np.random.default_rng(3)
    p = rng.uniform(-1.5, 1.5, size=(2000, 3))
    outside = np.any(np.abs(p) > 0.5, axis=1)
    # independent: outside an axis-aligned box the distance is the norm of the overshoot;
    # inside it, the distance to the nearest face
    expected = np.where(
        outside,
        np.linalg.norm(np.maximum(np.abs(p) - 0.5, 0.0), axis=1),
        (0.5 - np.abs(p)).min(axis=1),
    )
    np.testing.assert_allclose(point_surface_distance(p, box), expected, rtol=1e-9, atol=1e-12)


def test_surface_distance_has_no_sampling_floor():
    s = shapes.sphere(3)
    assert surface_distance(s, s) < 1e-12  # where the Chamfer distance keeps its floor
    assert chamfer_distance(s, s) > 0.005
    # a box in a box 0.1 larger on every side: every sample of the inner one is 0.1 from
    # the outer surface (faces, edges and corners alike)
    inner, outer = shapes.box(), Mesh(shapes.box().vertices * 1.2, shapes.box().faces)
    rng = np.random.default_rng(0)
    pi = _sample_surface(inner, 20000, rng)
    po = _sample_surface(outer, 20000, rng)
    np.testing.assert_allclose(point_surface_distance(pi, outer), 0.1, rtol=1e-9)
    away = np.linalg.norm(np.maximum(np.abs(po) - 0.5, 0.0), axis=1)
    assert surface_distance(inner, outer) == pytest.approx(0.5 * (0.1 + away.mean()), rel=1e-9)


def test_inconsistent_views_warn_but_do_not_crash():
    front, right = Camera.default(64), Camera.default(64, view="right")
    sphere = rasterize(shapes.sphere(2), front).mask
    elsewhere = np.zeros((64, 64), bool)
    elsewhere[2:10, 2:10] = True  # a different object in the corner of the other view
    with pytest.warns(UserWarning, match="inconsistent"):
        r = morph(shapes.sphere(2), [(front, sphere), (right, elsewhere)], iterations=2)
    assert np.all(np.isfinite(r.mesh.vertices))
