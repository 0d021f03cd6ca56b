"""Remeshing during a morph: the Remesher hook and carrying optimiser state across it."""

import numpy as np
import pytest

from otsil import Camera, shapes
from otsil.integrators import Adam, LargeSteps
from otsil.mesh import normalize
from otsil.morph import IterationRecord
from otsil.quality import is_closed
from otsil.schedule import Remesher


def _rec(it):
    return IterationRecord(it, 0.5, 0.0, 0, 0)


@pytest.mark.parametrize("cls", [LargeSteps, Adam])
def test_reset_with_identity_carry_changes_nothing(cls):
    m = shapes.sphere(2)
    rng = np.random.default_rng(0)
    vel = [rng.normal(size=(m.n_vertices, 3)) for _ in range(6)]
    a, b = cls(m.vertices, m.faces), cls(m.vertices, m.faces)
    for v in vel[:3]:
        a.step(v)
        b.step(v)
    b.reset(b.positions, m.faces, carry=lambda x: x)
    for v in vel[3:]:
        xa, xb = a.step(v), b.step(v)
    np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-12)
    c = cls(m.vertices, m.faces)  # without carry the moments restart: a different step
    for v in vel[:3]:
        c.step(v)
    c.reset(c.positions, m.faces)
    for v in vel[3:]:
        xc = c.step(v)
    assert np.abs(xc - xa).max() > 1e-3


def test_carry_must_keep_one_row_per_new_vertex():
    m = shapes.sphere(1)
    ls = LargeSteps(m.vertices, m.faces)
    ls.step(np.ones((m.n_vertices, 3)))
    with pytest.raises(ValueError, match="carry returned shape"):
        ls.reset(m.vertices, m.faces, carry=lambda x: x[:-1])


def test_remesher_runs_when_due_and_keeps_a_closed_mesh():
    cam = Camera.default(128)
    r = Remesher(cam, pixels=4.0, reference=128, every=5)
    mesh = normalize(shapes.sphere(2))
    assert r(_rec(0), mesh) is None and r(_rec(4), mesh) is None
    new = r(_rec(5), mesh)
    assert new is not None and is_closed(new.faces)
    # the 162-vertex sphere's edges span about 12 px at 128^2: 4 px edges are more vertices
    assert new.n_vertices > mesh.n_vertices
    assert Remesher(cam, until=10)(_rec(20), mesh) is None


def test_remesher_keeps_to_its_face_budget():
    cam = Camera.default(128)
    mesh = normalize(shapes.sphere(2))
    free = Remesher(cam, pixels=1.0, reference=128, every=5, max_faces=None)(_rec(5), mesh)
    capped = Remesher(cam, pixels=1.0, reference=128, every=5, max_faces=2000)(_rec(5), mesh)
    assert free.n_faces > 4000  # 1 px edges on a sphere about 60 px across
    assert 1600 <= capped.n_faces <= 2200 and is_closed(capped.faces)


@pytest.mark.parametrize(
    "bad", [dict(pixels=0.0), dict(every=0), dict(reference=1.5), dict(max_faces=0)]
)
def test_remesher_refuses_bad_parameters(bad):
    with pytest.raises(ValueError):
        Remesher(Camera.default(64), **bad)


def test_remesher_first_adds_one_early_remesh():
    cam = Camera.default(128)
    r = Remesher(cam, pixels=4.0, reference=128, every=10, first=3)
    mesh = normalize(shapes.sphere(2))
    assert r(_rec(2), mesh) is None and r(_rec(4), mesh) is None
    assert r(_rec(3), mesh) is not None and r(_rec(10), mesh) is not None
    assert Remesher(cam, every=10)(_rec(3), mesh) is None
    with pytest.raises(ValueError, match="first"):
        Remesher(cam, first=0)


def test_remesher_edges_stop_growing_with_the_image_beyond_finest():
    small = Remesher(Camera.default(512), finest=512)
    large = Remesher(Camera.default(1024), finest=512)
    assert small.edge_pixels() == pytest.approx(6.0) and small.face_budget() == 25_000
    # twice the pixels per side: the same edge in pixels, four times the budget
    assert large.edge_pixels() == pytest.approx(6.0) and large.face_budget() == 100_000
    scaled = Remesher(Camera.default(1024))  # the default: edges scale with the image
    assert scaled.edge_pixels() == pytest.approx(12.0) and scaled.face_budget() == 25_000
    assert Remesher(Camera.default(256), finest=512).edge_pixels() == pytest.approx(3.0)
    mesh = normalize(shapes.sphere(3))
    faces = [r(_rec(10), mesh).n_faces for r in (small, large)]
    assert faces[1] > 3 * faces[0]  # the finer camera's surface is finer


def test_remesher_finish_pinches_a_hidden_flat_tube_and_keeps_the_silhouette():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_remesh import _same_faces, _with_tube

    from otsil.raster import rasterize_mask

    base = shapes.sphere(2)
    cam = Camera.look_at((0, 0, 4), resolution=96)
    facing = int(np.argmax(base.vertices[base.faces].mean(axis=1)[:, 2]))
    hidden = _with_tube(base, facing, 6, 0.8, 0.02, axis=(0, 0, 1))  # seen end-on
    # edges of 24 px (about 0.55 at its depth): 0.8 x that is longer than the tube's section
    r = Remesher(cam, pixels=16.0, reference=64)
    done = r.finish(hidden)
    assert _same_faces(done, base) and is_closed(done.faces)
    np.testing.assert_array_equal(rasterize_mask(done, cam), rasterize_mask(hidden, cam))
    assert Remesher(cam, pixels=16.0, reference=64, thin=0.0).finish(hidden) is hidden
    assert r.finish(base) is base
    with pytest.raises(ValueError, match="thin"):
        Remesher(cam, thin=-1.0)
