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
    assert set(r.history[1].seconds) == {
        "sample",
        "transport",
        "lift",
        "combine",
        "integrate",
        "evaluate",
    }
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
    assert r.stopped == "diverged" and len(r.history) == 3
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


# -- integrators given without a mesh, connectivity changes, oracle dumps --------------


def test_integrator_by_name_class_spec_or_unbound_instance_runs_alike():
    import otsil

    kw = dict(strategy="centroids", iterations=4, save=None)
    lr = {"lr": 0.03}
    runs = [
        morph(shapes.sphere(2), ellipse_mask(), integrator="adam", integrator_options=lr, **kw),
        morph(shapes.sphere(2), ellipse_mask(), integrator=otsil.Adam, integrator_options=lr, **kw),
        morph(shapes.sphere(2), ellipse_mask(), integrator=otsil.Adam.spec(lr=0.03), **kw),
        morph(shapes.sphere(2), ellipse_mask(), integrator=otsil.Adam(lr=0.03), **kw),
    ]  # fmt: skip
    for r in runs[1:]:
        np.testing.assert_array_equal(r.mesh.vertices, runs[0].mesh.vertices)
    default = morph(shapes.sphere(2), ellipse_mask(), integrator="adam", **kw)  # lr 1e-2
    assert not np.array_equal(default.mesh.vertices, runs[0].mesh.vertices)
    with pytest.raises(TypeError, match="no mesh"):
        otsil.Adam(lr=0.03).step(np.zeros((3, 3)))
    with pytest.raises(TypeError, match="lambda_"):
        otsil.Adam.spec(lambda_=3)  # checked when the spec is made, not when the run starts
    with pytest.raises(ValueError, match="unknown integrator"):
        morph(shapes.sphere(1), ellipse_mask(), integrator="sgd", iterations=1)


def test_refine_hook_subdivides_once_and_the_loop_rebinds_to_the_new_faces():
    from otsil.mesh import subdivide
    from otsil.strategies import Centroids

    seen = []

    class Spy(Centroids):  # records the warm start each call receives
        def velocity(self, mesh, camera, target, **kw):
            seen.append((mesh.n_faces, kw.get("warm_start") is None))
            return super().velocity(mesh, camera, target, **kw)

    def refine(record, mesh):
        return subdivide(mesh) if record.iteration == 3 else None

    start = shapes.sphere(1)
    target = ellipse_mask()
    r = morph(start, target, strategy=Spy(), iterations=7, save=(2, 3, 5), refine=refine)
    f0, f1 = start.n_faces, 4 * start.n_faces
    assert r.stopped == "iterations" and r.mesh.n_faces == f1
    assert sorted(r.faces) == [0, 4] and len(r.faces[4]) == f1
    # iterations 1–3 on the start faces, warm-started after the first; 4–7 on the new ones,
    # the first of which starts cold
    assert seen == [(f0, True), (f0, False), (f0, False), (f1, True)] + [(f1, False)] * 3
    assert r.mesh_at(3).n_faces == f0 and r.mesh_at(5).n_faces == f1
    # the recorded IoUs are those of the saved meshes with their own faces (the rasterizer's
    # face topology was rebuilt), measured independently
    for it in (2, 3, 5, 7):
        mask = rasterize(r.mesh_at(it), r.camera).mask
        assert iou(mask, target) == pytest.approx(r.history[it].iou)
    assert r.iou[-1] > r.iou[0] + 0.1
    with pytest.raises(TypeError, match="refine must return"):
        morph(start, target, iterations=2, refine=lambda rec, m: m.vertices)


def test_refine_finish_is_called_once_at_the_end_and_gives_the_result_mesh():
    from otsil.mesh import Mesh, subdivide

    calls = []

    class Refine:
        def __call__(self, record, mesh):
            return None

        def finish(self, mesh, target):
            calls.append((mesh.n_faces, target.shape))
            v = mesh.vertices * 0.9  # shrunk: the last IoU is measured again
            return subdivide(Mesh(v, mesh.faces))

    start = shapes.sphere(1)
    r = morph(start, ellipse_mask(), strategy="centroids", iterations=4, save=(2,), refine=Refine())
    before = morph(start, ellipse_mask(), strategy="centroids", iterations=4, refine=None)
    assert calls == [(start.n_faces, ellipse_mask().shape)]  # once, after the last iteration
    assert r.mesh.n_faces == 4 * start.n_faces and sorted(r.faces) == [0, 4]
    np.testing.assert_array_equal(r.mesh_at(4).faces, r.mesh.faces)
    assert r.mesh_at(2).n_faces == start.n_faces
    assert iou(rasterize(r.mesh, r.camera).mask, ellipse_mask()) == pytest.approx(r.iou[-1])
    assert abs(r.iou[-1] - before.iou[-1]) > 0.01  # measured on the finished mesh
    np.testing.assert_array_equal(r.iou[:-1], before.iou[:-1])
    with pytest.raises(TypeError, match="refine must return"):

        class Bad(Refine):
            def finish(self, mesh, target):
                return mesh.vertices

        morph(start, ellipse_mask(), strategy="centroids", iterations=1, refine=Bad())


def test_dump_writes_one_file_per_iteration_that_an_independent_recomputation_matches(tmp_path):
    from otsil.integrators import GradientDescent
    from otsil.mesh import Mesh
    from otsil.strategies import vertex_velocity

    target = ellipse_mask()
    r = morph(
        shapes.sphere(2), target, strategy="centroids", integrator=GradientDescent.spec(lr=0.5),
        iterations=3, dump=tmp_path / "dump",
    )  # fmt: skip
    files = sorted(p.name for p in (tmp_path / "dump").iterdir())
    assert files == ["iteration_0001.npz", "iteration_0002.npz", "iteration_0003.npz"]
    d = np.load(tmp_path / "dump" / "iteration_0001.npz")
    mesh = Mesh(d["vertices"], d["faces"])
    np.testing.assert_array_equal(d["vertices"], r.mesh_at(0).vertices)
    est = vertex_velocity(mesh, r.camera, target, "centroids")  # iteration 1 starts cold
    np.testing.assert_allclose(d["view0_velocity"], est.velocity, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(d["velocity"], d["view0_velocity"])  # one view
    centroids = mesh.vertices[mesh.faces].mean(axis=1)
    np.testing.assert_allclose(d["view0_positions"], r.camera.project(centroids)[0], atol=1e-9)
    np.testing.assert_allclose(d["view0_masses"], 1 / mesh.n_faces)
    np.testing.assert_allclose(d["view0_gradient"], est.transport.gradient, rtol=1e-12, atol=1e-15)
    assert float(d["view0_cost"]) == pytest.approx(r.history[1].cost, rel=1e-12)
    # gradient descent: x₁ = x₀ + lr · v, which is also the integrator's state
    np.testing.assert_allclose(d["new_vertices"], d["vertices"] + 0.5 * d["velocity"], atol=1e-15)
    np.testing.assert_array_equal(d["integrator_positions"], d["new_vertices"])
    d2 = np.load(tmp_path / "dump" / "iteration_0002.npz")
    np.testing.assert_array_equal(d2["vertices"], d["new_vertices"])
    with pytest.raises(ValueError, match="already holds iteration dumps"):
        morph(shapes.sphere(1), target, iterations=1, dump=tmp_path / "dump")


def test_dump_holds_the_large_steps_moments_and_no_transport_for_the_baseline(tmp_path):
    morph(
        shapes.sphere(1), ellipse_mask(), strategy="diffrast", iterations=1, dump=tmp_path,
    )  # fmt: skip
    d = np.load(tmp_path / "iteration_0001.npz")
    assert {"integrator_u", "integrator_m1", "integrator_m2", "view0_cost"} <= set(d.files)
    assert "view0_gradient" not in d.files and "view0_positions" not in d.files


def test_stop_rule_on_made_up_histories():
    from otsil.morph import IterationRecord, StopRule

    def hist(ious):
        return [IterationRecord(k, v, 0.0, 0, 0) for k, v in enumerate(ious)]

    mesh = shapes.sphere(0)
    stall = StopRule(patience=2, min_delta=0.01)
    assert stall.reason(hist([0.5, 0.6, 0.605]), mesh) is None  # one iteration without gain
    assert stall.reason(hist([0.5, 0.6, 0.605, 0.609]), mesh) == "stalled"  # 0.009 < 0.01
    assert stall.reason(hist([0.5, 0.6, 0.605, 0.611]), mesh) is None  # 0.011 > 0.01
    assert StopRule(target_iou=0.9).reason(hist([0.5, 0.9]), mesh) == "target_iou"
    assert StopRule(target_iou=0.9).reason(hist([0.5, 0.89]), mesh) is None
    calls = []
    rule = StopRule(target_iou=0.5, callback=lambda rec, m: calls.append(rec.iteration) or True)
    assert rule.reason(hist([0.1, 0.7]), mesh) == "callback" and calls == [1]  # callback first
    with pytest.raises(ValueError, match="non-negative"):
        StopRule(iterations=-1)
