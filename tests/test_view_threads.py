"""The views of a multi-view morph on several threads: the same result as one after another."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from otsil import shapes
from otsil.errors import SolverError
from otsil.mesh import Mesh
from otsil.morph import Estimation, morph, prepare_views, view_threads
from otsil.multiview import combine_velocities, ring_cameras, view_weights
from otsil.raster import rasterize_mask
from otsil.strategies import make_strategy


def _lumpy():
    m = shapes.sphere(3)
    rng = np.random.default_rng(7)
    return Mesh(m.vertices * (1 + 0.1 * rng.standard_normal((m.n_vertices, 1))), m.faces)


def _views(k=4, res=64):
    target = shapes.puppet()
    return [(c, target) for c in ring_cameras(k, elevation=10.0, resolution=res)]


@pytest.mark.parametrize("strategy", ["centroids", "vertices"])
def test_threaded_views_give_the_serial_run_bit_for_bit(strategy):
    kw = dict(strategy=strategy, integrator="largesteps", iterations=4, refine=None, save=1)
    serial = morph(_lumpy(), _views(), threads=1, **kw)
    threaded = morph(_lumpy(), _views(), threads=3, **kw)
    assert serial.stopped == threaded.stopped == "iterations"
    for it, v in serial.snapshots.items():
        np.testing.assert_array_equal(threaded.snapshots[it], v)
    assert [r.view_iou for r in threaded.history] == [r.view_iou for r in serial.history]
    assert [r.cost for r in threaded.history[1:]] == [r.cost for r in serial.history[1:]]
    # the mesh moved, and the views disagree: a combination in another order would show
    assert not np.allclose(serial.mesh.vertices, _lumpy().vertices)
    assert len(set(serial.history[-1].view_iou)) > 1


def test_the_estimate_combines_the_views_in_their_order_whatever_finishes_first():
    mesh = _lumpy()
    views = prepare_views(_views(5), None, 64, True)
    masks = [rasterize_mask(mesh, v.camera) for v in views]
    est = Estimation(make_strategy("centroids"))
    serial = est(mesh, views, [None] * len(views), masks)
    with ThreadPoolExecutor(4) as pool:
        threaded = est(mesh, views, [None] * len(views), masks, pool)
    np.testing.assert_array_equal(threaded.velocity, serial.velocity)
    for a, b in zip(threaded.views, serial.views, strict=True):
        np.testing.assert_array_equal(a.velocity, b.velocity)
    # the views' velocities differ, so the order of the combination matters
    cams = [v.camera for v in views]
    vel = [e.velocity for e in serial.views]
    swapped = combine_velocities(mesh, cams, vel[::-1], masks=masks)
    assert not np.array_equal(swapped, serial.velocity)


def test_rim_weights_on_threads_are_the_serial_weights():
    mesh = _lumpy()
    cams = ring_cameras(5, elevation=20.0, resolution=64)
    masks = [rasterize_mask(mesh, c) for c in cams]
    serial = view_weights(mesh, cams, "rim", masks=masks)
    with ThreadPoolExecutor(3) as pool:
        threaded = view_weights(mesh, cams, "rim", masks=masks, executor=pool)
        unrendered = view_weights(mesh, cams, "rim", executor=pool)
    np.testing.assert_array_equal(threaded, serial)
    np.testing.assert_array_equal(unrendered, serial)
    assert len({w.tobytes() for w in serial}) == len(cams)  # each view its own weights


def test_the_views_threads_end_with_the_run():
    before = {t.ident for t in threading.enumerate()}
    morph(_lumpy(), _views(3), strategy="centroids", iterations=2, refine=None, threads=2)
    left = [
        t for t in threading.enumerate()
        if t.ident not in before and t.name.startswith("otsil-view")
    ]  # fmt: skip
    assert left == []


def test_thread_counts():
    assert view_threads(4, 3) == 3  # never more than the views
    assert view_threads(2, 1) == 1
    assert 1 <= view_threads(None, 64) <= 64
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads must be a positive integer"):
            view_threads(bad, 4)


def test_thread_count_follows_numba_num_threads(monkeypatch):
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    assert view_threads(None, 8) == 1
    monkeypatch.setenv("NUMBA_NUM_THREADS", "")
    assert view_threads(None, 8) >= 1


def test_morph_refuses_a_bad_thread_count():
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        morph(_lumpy(), _views(2), strategy="centroids", iterations=1, threads=0)


class _FailsInOneView:
    """Centroids, but a solver failure in the last view from the second iteration on."""

    name, summary = "fails-in-one-view", "a test estimator"

    def __init__(self, camera):
        self.inner, self.camera = make_strategy("centroids"), camera

    def velocity(self, mesh, camera, target, *, warm_start=None, **kw):
        if camera is self.camera and warm_start is not None:
            raise SolverError("the solver gave up in the last view")
        return self.inner.velocity(mesh, camera, target, warm_start=warm_start, **kw)


def test_an_error_in_one_view_ends_the_run_as_in_a_serial_run():
    views = prepare_views(_views(4), None, 64, True)
    pairs = [(v.camera, v.mask) for v in views]
    runs = []
    for threads in (1, 3):
        strategy = _FailsInOneView(views[-1].camera)
        with pytest.warns(RuntimeWarning, match="the solver gave up in the last view"):
            runs.append(morph(_lumpy(), pairs, strategy=strategy, iterations=3, refine=None,
                              threads=threads))  # fmt: skip
    serial, threaded = runs
    assert serial.stopped == threaded.stopped == "error"
    assert serial.history[-1].iteration == threaded.history[-1].iteration == 1
    assert threaded.message == serial.message
    np.testing.assert_array_equal(threaded.mesh.vertices, serial.mesh.vertices)
    assert not [t for t in threading.enumerate() if t.name.startswith("otsil-view")]
