"""The multi-view default: find the shape, refine, carve (otsil.carving)."""

from __future__ import annotations

import numpy as np
import pytest

from otsil import shapes
from otsil.carving import CarvingSchedule, Phase, carve_views, refine_for_views
from otsil.mesh import normalize
from otsil.metrics import iou
from otsil.morph import morph
from otsil.multiview import ring_cameras
from otsil.quality import signed_volume
from otsil.raster import rasterize


def _puppet_views(k: int, resolution: int):
    truth = normalize(shapes.puppet(4000))
    cams = ring_cameras(k, elevation=10.0, resolution=resolution)
    test = ring_cameras(3, elevation=25.0, start=20.0, resolution=resolution)
    return truth, [(c, rasterize(truth, c).mask) for c in cams], test


def _held_out(mesh, truth, cams) -> float:
    return float(np.mean([iou(rasterize(mesh, c).mask, rasterize(truth, c).mask) for c in cams]))


def test_the_default_with_several_views_beats_centroids_throughout():
    # independent reference: the puppet's own silhouettes from views the morph never saw
    truth, views, test = _puppet_views(4, 96)
    new = morph(shapes.sphere(2), views, iterations=40, save=None)
    old = morph(shapes.sphere(2), views, iterations=40, save=None,
                strategy="centroids", refine=None)  # the default before the schedule  # fmt: skip
    assert len(new.faces) > 1 and len(old.faces) == 1  # the default remeshed, the old did not
    a, b = _held_out(new.mesh, truth, test), _held_out(old.mesh, truth, test)
    assert a > b + 0.05, (a, b)


def test_one_history_over_the_phases():
    truth, views, _ = _puppet_views(2, 64)
    seen = []
    r = carve_views(normalize(shapes.sphere(2)), views, 24, save=5,
                    callback=lambda rec, m: seen.append((rec.iteration, m.n_vertices)))  # fmt: skip
    its = [h.iteration for h in r.history]
    assert its == list(range(len(its))) and its[-1] == 24
    assert [s[0] for s in seen] == its[1:]  # the callback sees the global numbering
    for start, faces in r.faces.items():  # each face set is the one in use from `start` on
        later = [s[1] for s in seen if s[0] >= start]
        if start > 0:
            assert later and later[0] == int(faces.max()) + 1
    for k in r.snapshots:  # every snapshot fits the faces in use at its iteration
        m = r.mesh_at(k)
        assert m.vertices.shape[0] > int(m.faces.max())
    assert {5, 10, 15, 20, 24} <= set(r.snapshots)


def test_target_iou_stops_the_whole_schedule():
    _, views, _ = _puppet_views(2, 64)
    r = carve_views(normalize(shapes.sphere(2)), views, 60, target_iou=0.5)
    assert r.stopped == "target_iou" and r.history[-1].iou >= 0.5
    assert r.history[-1].iteration < 60


def test_refining_follows_the_image():
    # a coarser image asks for fewer vertices; the result stays closed and outward
    m = shapes.sphere(2)
    fine = refine_for_views(m, ring_cameras(2, resolution=128), 3.0)
    coarse = refine_for_views(m, ring_cameras(2, resolution=64), 3.0)
    assert fine.n_vertices > 2 * coarse.n_vertices
    assert signed_volume(fine.vertices, fine.faces) > 0
    assert signed_volume(coarse.vertices, coarse.faces) > 0


def test_explicit_settings_keep_the_plain_loop():
    _, views, _ = _puppet_views(2, 64)
    for kw in ({"strategy": "vertices"}, {"integrator_options": {"lr": 0.1}},
               {"strategy_options": {"weights": "area"}}):  # fmt: skip
        r = morph(shapes.sphere(2), views, iterations=8, save=None, **kw)
        assert list(r.faces) == [0], kw


def test_bad_schedules_are_refused():
    with pytest.raises(ValueError, match="phase"):
        CarvingSchedule(phases=())
    with pytest.raises(ValueError, match="edge_pixels"):
        CarvingSchedule(edge_pixels=0.0)
    with pytest.raises(ValueError, match="patience"):
        CarvingSchedule(patience=0)
    assert Phase("x", "centroids").share == 1.0
