"""End-to-end metamorphosis: the loop, its stopping rules and its bad-input handling."""

from __future__ import annotations

import numpy as np
import pytest

from otsil import shapes
from otsil.camera import Camera
from otsil.metrics import iou
from otsil.morph import morph
from otsil.raster import rasterize

RES = 128


def ellipse_mask(res=RES, centre=(0.62, 0.45), radii=(0.22, 0.3)):
    i, j = np.mgrid[0:res, 0:res]
    y, x = (i + 0.5) / res, (j + 0.5) / res
    return ((x - centre[0]) / radii[0]) ** 2 + ((y - centre[1]) / radii[1]) ** 2 <= 1


@pytest.mark.parametrize("strategy", ["vertices", "centroids", "pixels", "pixels-w1"])
@pytest.mark.parametrize("integrator", ["largesteps", "adam", "gd"])
def test_iou_rises_for_every_strategy_and_integrator(strategy, integrator):
    source = shapes.sphere(subdivisions=2)
    target = ellipse_mask()
    options = {"gd": {"lr": 0.5}, "adam": {"lr": 0.04}, "largesteps": {"lr": 0.15}}[integrator]
    if integrator == "gd" and strategy == "pixels":
        options = {"lr": 0.05}  # W2 with face sums: a face adds up its pixels' displacements
    if integrator == "gd" and strategy == "pixels-w1":
        options = {"lr": 8.0}  # W1 velocities are mean unit directions: at most 1 px long
    result = morph(
        source,
        target,
        strategy=strategy,
        integrator=integrator,
        iterations=12,
        integrator_options=options,
        strategy_options={"resolution": 64} if strategy.startswith("pixels") else None,
    )
    scores = result.iou
    assert len(scores) == 13 and result.stopped == "iterations"
    assert scores[-1] > scores[0] + 0.1, scores
    # the history's IoU is the IoU of the returned mesh, measured independently
    assert iou(rasterize(result.mesh, result.camera).mask, target) == pytest.approx(scores[-1])


def test_same_inputs_give_identical_histories():
    kw = dict(strategy="centroids", iterations=6, resolution=RES)
    a = morph(shapes.sphere(2), shapes.box(), **kw)
    b = morph(shapes.sphere(2), shapes.box(), **kw)
    assert [r.iou for r in a.history] == [r.iou for r in b.history]
    assert [r.cost for r in a.history[1:]] == [r.cost for r in b.history[1:]]
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)


def test_stops_at_target_iou_and_on_callback():
    target = ellipse_mask()
    r = morph(shapes.sphere(2), target, iterations=200, target_iou=0.6)
    assert r.stopped == "target_iou" and r.iou[-1] >= 0.6 and r.iou[-2] < 0.6
    seen = []
    r = morph(
        shapes.sphere(2),
        target,
        iterations=50,
        callback=lambda rec, m: seen.append(rec.iteration) or rec.iteration == 3,
    )
    assert r.stopped == "callback" and seen == [1, 2, 3] and len(r.history) == 4


def test_snapshots_and_seconds_per_stage():
    r = morph(shapes.sphere(2), ellipse_mask(), iterations=7, save=3)
    assert sorted(r.snapshots) == [0, 3, 6, 7]
    np.testing.assert_array_equal(r.mesh_at(7).vertices, r.mesh.vertices)
    assert set(r.history[1].seconds) == {"sample", "transport", "lift", "integrate", "evaluate"}
    assert all(v >= 0 for v in r.history[1].seconds.values())


def test_empty_target_is_refused_before_iterating():
    with pytest.raises(ValueError, match="target mask is empty"):
        morph(shapes.sphere(2), np.zeros((RES, RES), bool), iterations=5)


def test_source_outside_the_view_converges_with_geometry_strategies():
    source = shapes.sphere(2).with_vertices(shapes.sphere(2).vertices * 0.3 + [2.2, 0, 0])
    target = ellipse_mask(centre=(0.4, 0.5))
    cam = Camera.default(RES)
    assert not rasterize(source, cam).mask.any()
    r = morph(
        source,
        target,
        strategy="vertices",
        iterations=60,
        normalize=False,
        integrator_options={"lr": 0.4},
    )
    assert r.iou[0] == 0.0 and r.iou[-1] > 0.3
    with pytest.raises(ValueError, match="silhouette is empty"):
        morph(source, target, strategy="pixels", iterations=3, normalize=False)


def test_nan_stops_the_run_and_keeps_the_last_good_mesh():
    from otsil.strategies import Centroids

    class Poisoned(Centroids):
        name = ""  # not registered

        def velocity(self, mesh, camera, target, **kw):
            est = super().velocity(mesh, camera, target, **kw)
            if self.calls.append(1) or len(self.calls) == 3:
                est.velocity[0, 0] = np.nan
            return est

    strat = Poisoned()
    object.__setattr__(strat, "calls", [])
    with pytest.warns(RuntimeWarning, match="iteration 3"):
        r = morph(shapes.sphere(2), ellipse_mask(), strategy=strat, iterations=10)
    assert r.stopped == "nan" and len(r.history) == 3
    assert np.all(np.isfinite(r.mesh.vertices))
    np.testing.assert_array_equal(r.mesh.vertices, r.mesh_at(2).vertices)


def test_interrupt_keeps_what_was_finished():
    def interrupt(rec, mesh):
        if rec.iteration == 4:
            raise KeyboardInterrupt

    r = morph(shapes.sphere(2), ellipse_mask(), iterations=20, callback=interrupt)
    assert r.stopped == "interrupted" and r.history[-1].iteration == 4


@pytest.mark.parametrize("source", ["closed", "open"])
def test_history_iou_is_the_full_rasterizers_iou_of_every_mesh(source):
    # The loop scores with the mask-only rasterizer (culled when the faces are
    # closed); every recorded IoU must be the one rasterize(...).mask gives.
    mesh = shapes.sphere(subdivisions=2)
    if source == "open":
        mesh = type(mesh)(mesh.vertices, mesh.faces[8:])  # holes: no culling
    target = ellipse_mask()
    r = morph(mesh, target, strategy="vertices", iterations=5, save=1)
    assert len(r.history) == 6
    for rec in r.history:
        full = rasterize(r.mesh_at(rec.iteration), r.camera).mask
        assert rec.iou == iou(full, target)
