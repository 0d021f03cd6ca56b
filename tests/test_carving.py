"""The multi-view default: find the shape, pull the outlines (contour force), carve."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from otsil import carving, shapes
from otsil.camera import Camera
from otsil.carving import (
    CarvingSchedule,
    ContourTransport,
    Phase,
    carve_views,
    hull_occupancy,
    refine_for_views,
    stalled,
)
from otsil.mesh import Mesh, normalize
from otsil.metrics import iou
from otsil.morph import IterationRecord, StopRule, morph
from otsil.multiview import contour_force, growth_force, ring_cameras, signed_distance
from otsil.quality import is_closed, signed_volume
from otsil.raster import rasterize
from otsil.strategies import Centroids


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
    # without the last projection onto the hull, which replaces the last iterate the callback saw
    r = carve_views(normalize(shapes.sphere(2)), views, 24, save=5,
                    schedule=CarvingSchedule(clip=False),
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
    with pytest.raises(ValueError, match="clip_cell"):
        CarvingSchedule(clip_cell=0.0)
    with pytest.raises(ValueError, match="grow"):
        ContourTransport(grow=-1.0)
    assert Phase("x", "centroids").share == 1.0
    with pytest.raises(ValueError, match="remesh_every"):
        CarvingSchedule(phases=(Phase("x", "centroids", remesh_every=0),))
    with pytest.raises(ValueError, match="reach"):
        ContourTransport(reach=-1.0)
    with pytest.raises(ValueError, match="weights"):
        ContourTransport(weights="volume")


def test_signed_distance_against_brute_force():
    rng = np.random.default_rng(3)
    mask = rng.random((9, 11)) < 0.4
    sdf = signed_distance(mask)
    ii, jj = np.indices(mask.shape)
    for i, j in np.ndindex(mask.shape):
        other = mask != mask[i, j]
        d = np.sqrt((ii[other] - i) ** 2 + (jj[other] - j) ** 2).min() - 0.5
        assert sdf[i, j] == pytest.approx(d if mask[i, j] else -d)
    assert np.all(np.isneginf(signed_distance(np.zeros((3, 3), bool))))


@pytest.mark.parametrize("radius", [0.42, 0.6])
@pytest.mark.parametrize("inside_out", [False, True])
def test_contour_force_moves_the_outline_onto_the_target(radius, inside_out):
    # a sphere of radius 0.5 under a target disk of another radius: the force along the
    # normals moves the rim by the pixel gap, so the moved silhouette is the target's
    cam = Camera.default(128)
    sphere = shapes.sphere(4)
    # the direction comes from the image, so reversed faces (inverted normals) change nothing
    start = Mesh(sphere.vertices * 0.5, sphere.faces[:, ::-1] if inside_out else sphere.faces)
    target = rasterize(Mesh(start.vertices * radius / 0.5, start.faces), cam).mask
    before = iou(rasterize(start, cam).mask, target)
    moved = start.with_vertices(
        start.vertices + contour_force(start, cam, signed_distance(target), reach=100.0)
    )
    after = iou(rasterize(moved, cam).mask, target)
    assert before < 0.8 and after > 0.97, (before, after)


def test_contour_transport_is_faded_centroids_plus_the_force():
    cam = Camera.default(64)
    mesh = normalize(shapes.sphere(2))
    target = rasterize(Mesh(mesh.vertices * 0.7, mesh.faces), cam).mask
    force = contour_force(mesh, cam, signed_distance(target), 8.0)
    transport = Centroids(weights="area").velocity(mesh, cam, target).velocity
    mismatch = 1 - iou(rasterize(mesh, cam).mask, target)
    grow = growth_force(mesh, cam, target, 8.0)
    for fade, gain, g in ((0.0, 1.0, 0.0), (0.2, 2.0, 0.0), (2.0, 0.5, 1.5)):
        v = ContourTransport(gain=gain, fade=fade, grow=g).velocity(mesh, cam, target).velocity
        weight = 1.0 if fade == 0 else min(1.0, mismatch / fade)
        np.testing.assert_allclose(v, weight * transport + gain * force + g * grow, atol=1e-9)
    with pytest.raises(ValueError, match="mask"):
        ContourTransport().velocity(mesh, cam, (np.zeros((1, 2)), np.ones(1)))


def test_hull_occupancy_is_one_half_on_the_hull_outline():
    # independent reference: an orthographic view of a disk of radius 0.5 (in world units)
    # carves the infinite cylinder x² + y² < 0.5², whatever the depth
    cam = Camera.look_at((0, 0, 3), resolution=128, orthographic=True, extent=2.0)
    disk = rasterize(Mesh(shapes.sphere(5).vertices * 0.5, shapes.sphere(5).faces), cam).mask
    step = 0.05
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.9, 0.9, (400, 3))
    occ = hull_occupancy([(cam, disk)], p, step)
    r = np.linalg.norm(p[:, :2], axis=1)
    assert np.all(occ[r < 0.5 - step] > 0.9) and np.all(occ[r > 0.5 + step] < 0.1)
    near = np.abs(r - 0.5) < 0.01  # within a pixel (2/128) of the outline
    assert near.any() and np.all(np.abs(occ[near] - 0.5) < 0.35)
    # a second view that sees nothing carves everything
    empty = np.zeros_like(disk)
    assert np.all(hull_occupancy([(cam, disk), (cam, empty)], p, step) == 0.0)


def test_clipping_keeps_the_result_inside_the_visual_hull():
    # two iterations: the unclipped mesh is still about the start sphere, mostly outside the hull
    truth, views, test = _puppet_views(4, 64)
    r = carve_views(normalize(shapes.sphere(2)), views, 2, schedule=CarvingSchedule(clip=True))
    plain = carve_views(normalize(shapes.sphere(2)), views, 2, schedule=CarvingSchedule(clip=False))
    # the last projection's cells: half the refined edge length (3 px) at the views' centre
    cell = 0.5 * 3 * 2 * 3.5 * np.tan(np.radians(20)) / 64
    outside = [np.mean(hull_occupancy(views, m.vertices, cell) == 0) for m in (r.mesh, plain.mesh)]
    assert outside[0] < 0.01 and outside[1] > 0.5, outside  # no vertex half a cell outside
    assert r.history[-1].iou > plain.history[-1].iou + 0.1
    # the last record, snapshot and faces are the projected mesh's
    for (c, mask), score in zip(views, r.history[-1].view_iou, strict=True):
        assert score == pytest.approx(iou(rasterize(r.mesh, c).mask, mask))
    np.testing.assert_array_equal(r.mesh_at(2).faces, r.mesh.faces)
    np.testing.assert_array_equal(r.mesh_at(2).vertices, r.mesh.vertices)


def test_growth_force_pulls_the_outline_along_a_missing_arm():
    # a ball of radius 0.4 seen orthographically (64 px per world unit); the target adds a
    # thin arm (8 px wide, 56 px long) to its right, which the ball does not cover
    cam = Camera.look_at((0, 0, 3), resolution=128, orthographic=True, extent=2.0)
    sphere = shapes.sphere(4)
    ball = Mesh(sphere.vertices * 0.4, sphere.faces)
    target = rasterize(ball, cam).mask
    target[60:68, 64:120] = True
    f = growth_force(ball, cam, target, reach=8.0)
    moving = np.linalg.norm(f, axis=1) > 1e-9
    assert moving.any() and np.all(ball.vertices[moving, 0] > 0.2)  # only beside the arm
    assert np.all(f[moving, 0] > 2 * np.abs(f[moving, 1]))  # towards the arm's tip (+x)
    assert np.linalg.norm(f, axis=1).max() <= 8 / 64 + 1e-9  # clipped to the reach
    # where it pulls hardest the contour force is at most about half the arm's width
    c = contour_force(ball, cam, signed_distance(target), 8.0)
    k = np.argmax(np.linalg.norm(f, axis=1))
    assert np.linalg.norm(c[k]) < 0.6 * np.linalg.norm(f[k])
    # nothing missing, nothing to grow
    np.testing.assert_array_equal(growth_force(ball, cam, rasterize(ball, cam).mask), 0.0)


def test_a_clip_that_leaves_nothing_keeps_the_mesh():
    # views whose masks are empty carve the whole space: the clip is skipped, not fatal
    m = shapes.sphere(2)
    cams = ring_cameras(2, resolution=64)
    empty = [(c, np.zeros((64, 64), bool)) for c in cams]
    r = refine_for_views(m, cams, 3.0, clip_to=empty)
    plain = refine_for_views(m, cams, 3.0)
    np.testing.assert_array_equal(r.faces, plain.faces)
    np.testing.assert_allclose(r.vertices, plain.vertices)


def _records(ious):
    return [IterationRecord(i, v, 0.0, 0, 0, {}) for i, v in enumerate(ious)]


def _jump_and_sag(peaks: list[float], every: int = 10) -> tuple[list[float], list[int]]:
    """IoUs that jump to each peak at a remeshing (every ``every`` iterations) and sag after it."""
    ious, starts = [0.6], [0]
    for top in peaks:
        starts.append(len(ious))
        ious += [top - 0.02 * j for j in range(every)]
    return ious, starts


def _first_stall(rule, n):
    return next((k for k in range(1, n + 1) if rule(k)), None)


def test_a_remesh_jump_and_sag_is_no_stall():
    # remeshings (with the clip) at 1, 11, 21, 31, 41: the IoU jumps, then sags; the second
    # lands lower than the first, the third higher. The best-ever rule of StopRule (the rule
    # before) reads the sag after the first as a stall (patience 12, at iteration 13)
    ious, starts = _jump_and_sag([0.80, 0.79, 0.82, 0.82, 0.82])
    old = StopRule(patience=12, min_delta=1e-3)
    assert _first_stall(lambda k: old._since_best(_records(ious[: k + 1])) >= 12, 50) == 13
    # the IoUs just after the remeshings: 0.82 at 21 is a rise, none after it: stalled at 41
    new = _first_stall(lambda k: stalled(ious[: k + 1], starts, 12, 1e-3), 50)
    assert new == 41
    # no rise at all after the first: stalled at the second remeshing after it
    ious, starts = _jump_and_sag([0.80] * 5)
    assert _first_stall(lambda k: stalled(ious[: k + 1], starts, 12, 1e-3), 50) == 21


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=40), st.sampled_from([1e-4, 1e-2]))
def test_without_remeshing_the_plateau_rule_is_the_stop_rules(ious, min_delta):
    expected = StopRule(patience=3, min_delta=min_delta).reason(_records(ious), None)
    assert stalled(ious, None, 3, min_delta) == (expected == "stalled")


def test_a_remeshing_phase_is_not_stopped_by_its_remeshes(monkeypatch):
    # a rise of 0.5 never comes (patience 2): without remeshing the phase stalls at iteration 2,
    # remeshing after iterations 3 and 6 it is read at the first remeshed iterate, 4
    _, views, _ = _puppet_views(2, 64)
    ran = []
    run = carving._run_phase

    def logged(*args):
        result = run(*args)
        ran.append((result.history[-1].iteration, result.stopped))
        return result

    monkeypatch.setattr(carving, "_run_phase", logged)
    for every, expected in ((3, (4, "stalled")), (None, (2, "stalled"))):
        ran.clear()
        phases = (Phase("a", "centroids", remesh_every=every, share=0.5), Phase("b", "centroids"))
        schedule = CarvingSchedule(phases=phases, patience=2, min_delta=0.5, clip=False)
        carve_views(normalize(shapes.sphere(2)), views, 12, schedule=schedule, save=None)
        assert ran[0] == expected, (every, ran)


def _ball_with_fin():
    """A ball of radius 0.4 and a thin fin (x 0.3 to 0.9, 0.2 tall, 0.08 deep) through it."""
    s = shapes.sphere(3)
    fin = shapes.box((0.6, 0.2, 0.08))
    fin = Mesh(fin.vertices + [0.6, 0.0, 0.0], fin.faces)
    ball = Mesh(s.vertices * 0.4, s.faces)
    both = Mesh(np.vstack([ball.vertices, fin.vertices]),
                np.vstack([ball.faces, fin.faces + ball.n_vertices]))  # fmt: skip
    return ball, both


def test_covering_the_views_restores_a_part_the_region_misses():
    # independent reference: the truth's own masks; the region (the ball) misses the fin,
    # which the front view sees whole and the side views see edge-on
    ball, truth = _ball_with_fin()
    cams = ring_cameras(4, elevation=10.0, resolution=96)
    views = [(c, rasterize(truth, c).mask) for c in cams]
    step = 0.02  # about 0.75 px at the views' centre

    def misses(mesh):
        return [int((m & ~rasterize(mesh, c).mask).sum()) for c, m in views]

    def extra(mesh):
        return [int((rasterize(mesh, c).mask & ~m).sum()) for c, m in views]

    cut = carving.project_to_views(ball, views, step, cover=False)
    grown = carving.project_to_views(ball, views, step, cover=True)
    fin_pixels = misses(cut)[0]
    assert fin_pixels > 100  # the premise: the front view misses the fin
    assert misses(grown)[0] < 0.1 * fin_pixels, (misses(cut), misses(grown))
    assert grown.vertices[:, 0].max() > 0.85 and cut.vertices[:, 0].max() < 0.45
    # the fin comes from inside the hull: no more pixels outside the masks than the cut's
    assert max(extra(grown)) <= max(extra(cut)) + 10, (extra(cut), extra(grown))
    assert is_closed(grown.faces)
    # where nothing is missing, covering adds nothing
    again = carving.project_to_views(grown, views, step, cover=True)
    plain = carving.project_to_views(grown, views, step, cover=False)
    assert abs(signed_volume(again.vertices, again.faces)
               - signed_volume(plain.vertices, plain.faces)) < 0.05 * signed_volume(
                   plain.vertices, plain.faces)  # fmt: skip


def test_points_behind_a_camera_are_outside_its_hull():
    # a mask that allows every point it sees far from its corner; one behind the camera
    # (or at it) it cannot see
    cam = Camera.look_at((0, 0, 3), resolution=32)
    full = np.ones((32, 32), dtype=bool)
    full[0, 0] = False
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 4.0], [0.0, 0.0, 3.0]])
    np.testing.assert_array_equal(hull_occupancy([(cam, full)], p, 0.1), [1.0, 0.0, 0.0])
