"""The boundary velocity (carving and filling) and the hybrid strategy."""

import numpy as np
import pytest

from otsil import Camera, shapes
from otsil.boundary import boundary_velocity, render_factor
from otsil.raster import rasterize_mask
from otsil.strategies import Hybrid


def _slab():
    # a thin box facing the camera: its silhouette is a rectangle
    return shapes.box((1.2, 1.2, 0.2), subdivisions=4)


def test_no_velocity_when_the_silhouette_is_the_target():
    mesh, cam = _slab(), Camera.default(64)
    mask = rasterize_mask(mesh, cam)
    v, n_excess, n_deficit, _ = boundary_velocity(mesh, cam, mask, resolution=64)
    assert n_excess == n_deficit == 0
    assert np.all(v == 0)


def test_excess_below_the_target_moves_up():
    # target: the top half of the slab's silhouette; the bottom half must retract upwards
    mesh, cam = _slab(), Camera.default(64)
    mask = rasterize_mask(mesh, cam)
    rows = np.flatnonzero(mask.any(axis=1))
    cut = (rows[0] + rows[-1]) // 2
    target = mask.copy()
    target[cut:] = False
    v, n_excess, _, _ = boundary_velocity(mesh, cam, target, resolution=64, grow=0.0)
    assert n_excess > 0
    bottom = mesh.vertices[:, 1] < -0.3
    top = mesh.vertices[:, 1] > 0.3
    assert v[bottom, 1].mean() > 0.01  # world +y is image up
    assert np.abs(v[top]).max() < 1e-12  # no excess near the top half: nothing moves


def test_deficit_beside_the_silhouette_pulls_the_rim_out():
    mesh, cam = _slab(), Camera.default(64)
    mask = rasterize_mask(mesh, cam)
    cols = np.flatnonzero(mask.any(axis=0))
    target = mask.copy()
    target[:, cols[-1] : cols[-1] + 4] |= mask[:, cols[-1] : cols[-1] + 1]  # wider to the right
    v, _, n_deficit, _ = boundary_velocity(mesh, cam, target, resolution=64, grow=4.0)
    assert n_deficit > 0
    right = mesh.vertices[:, 0] > 0.55
    left = mesh.vertices[:, 0] < -0.55
    assert v[right, 0].mean() > 0.005  # world +x is image right (a 3 px deficit: moves <= 2 px)
    assert np.abs(v[left]).max() < 1e-12


def _rim_motion_into(width):
    # the slab's target is ``width`` columns wider on the right: the image motion of the rim
    mesh, cam = _slab(), Camera.default(64)
    mask = rasterize_mask(mesh, cam)
    cols = np.flatnonzero(mask.any(axis=0))
    target = mask.copy()
    target[:, cols[-1] + 1 : cols[-1] + 1 + width] |= mask[:, cols[-1] : cols[-1] + 1]
    v, _, n_deficit, _ = boundary_velocity(mesh, cam, target, resolution=64, grow=4.0)
    assert n_deficit > 0
    return np.einsum("nij,nj->ni", cam.jacobian(mesh.vertices), v)


def test_the_growth_band_moves_no_farther_than_the_deficit_is_deep():
    # a deficit one pixel deep: the 4 px band beside it moves by about a pixel, not by its
    # own distance to it (up to 4 px, which overshoots and leaves the outline outside)
    thin = _rim_motion_into(1)
    assert 0.9 < np.abs(thin[:, 0]).max() < 1.05
    assert np.abs(thin[:, 1]).max() < 0.05 * np.abs(thin[:, 0]).max()
    # a deeper deficit lets the band move farther
    assert np.abs(_rim_motion_into(4)[:, 0]).max() > 1.5


def _strand_between_two_blocks():
    # a strand two pixels wide across a gap between two target blocks: the part over the gap
    # is excess with no outline direction (both sides of it are one pixel)
    mesh, cam = shapes.box((1.6, 0.03, 0.03), subdivisions=5), Camera.default(128)
    rendered = rasterize_mask(mesh, cam)
    rows, cols = np.flatnonzero(rendered.any(axis=1)), np.flatnonzero(rendered.any(axis=0))
    assert len(rows) <= 2
    target = np.zeros_like(rendered)
    target[rows[0] - 6 : rows[-1] + 7, : cols[0] + 12] = True
    target[rows[0] - 6 : rows[-1] + 7, cols[-1] - 11 :] = True
    return mesh, cam, target


def test_a_thin_strand_slides_into_its_nearest_target():
    mesh, cam, target = _strand_between_two_blocks()
    x = mesh.vertices[:, 0]
    over_gap = (np.abs(x) < 0.5) & (np.abs(x) > 0.05)  # (not the middle: both blocks are near)
    v, n_excess, _, _ = boundary_velocity(mesh, cam, target, resolution=128, grow=0.0)
    assert n_excess > 50
    moving = over_gap & (np.abs(v).max(axis=1) > 0)
    assert moving.sum() >= 50
    # along the strand, each half towards its own block; nothing across it
    assert np.all(v[moving, 0] * np.sign(x[moving]) > 0)
    assert np.abs(v[over_gap, 1]).max() < 0.1 * np.abs(v[over_gap, 0]).mean()
    # without the rule the strand is pushed across itself and never shortens
    v0, *_ = boundary_velocity(mesh, cam, target, resolution=128, grow=0.0, thin=0.0)
    assert np.abs(v0[over_gap, 0]).max() < 0.1 * np.abs(v0[over_gap, 1]).mean()


def test_a_thick_excess_still_retracts_from_its_outline():
    # the slab's bottom half (a sheet, not a strand) moves up whatever ``thin`` says
    mesh, cam = _slab(), Camera.default(64)
    mask = rasterize_mask(mesh, cam)
    rows = np.flatnonzero(mask.any(axis=1))
    target = mask.copy()
    target[(rows[0] + rows[-1]) // 2 :] = False
    got = [
        boundary_velocity(mesh, cam, target, resolution=64, grow=0.0, thin=t)[0] for t in (0, 0.5)
    ]
    bottom = mesh.vertices[:, 1] < -0.3
    assert got[1][bottom, 1].mean() > 0.9 * got[0][bottom, 1].mean() > 0


def test_render_factor_keeps_the_aspect():
    assert render_factor(Camera.default((512, 384)), 256) == 2
    assert render_factor(Camera.default((512, 512)), 128) == 4
    assert render_factor(Camera.default((500, 333)), 256) == 1  # nothing divides both
    assert render_factor(Camera.default(100), 256) == 1


@pytest.mark.parametrize("bad", [dict(gain=-1.0), dict(reach=np.nan), dict(resolution=8)])
def test_hybrid_refuses_bad_parameters(bad):
    with pytest.raises(ValueError):
        Hybrid(**bad)


def test_hybrid_needs_a_mask():
    mesh, cam = _slab(), Camera.default(32)
    with pytest.raises(ValueError, match="mask"):
        Hybrid().velocity(mesh, cam, (np.array([[1.0, 1.0]]), np.array([1.0])))


def test_the_default_morph_reaches_iou_0_9_on_a_quick_hard_target():
    # the star's thin arms and deep notches at 128^2: transport alone stalls near 0.6
    from otsil import morph

    r = morph("sphere", "star", resolution=128, iterations=120, target_iou=0.9, save=None)
    assert r.stopped == "target_iou", r.iou.max()
    assert len(r.faces) > 1  # it remeshed


def test_an_explicit_strategy_keeps_the_faces():
    from otsil import morph

    r = morph("sphere", "star", strategy="centroids", resolution=64, iterations=12, save=None)
    assert list(r.faces) == [0]


def test_the_hybrid_default_runs_large_steps_at_its_own_lambda():
    from otsil.morph import HYBRID_BETAS, HYBRID_LAMBDA, _integrator_options
    from otsil.strategies import Centroids

    own = {"lambda_": HYBRID_LAMBDA, "betas": HYBRID_BETAS}
    assert HYBRID_BETAS != (0.9, 0.999)  # not Large Steps' own default
    assert _integrator_options(Hybrid(), "largesteps", None) == own
    assert _integrator_options(Hybrid(), "largesteps", {"lr": 0.1}) == {**own, "lr": 0.1}
    assert _integrator_options(Hybrid(), "largesteps", {"betas": (0.5, 0.5)})["betas"] == (0.5, 0.5)
    assert _integrator_options(Hybrid(), "largesteps", {"lambda_": 19.0}) == {"lambda_": 19.0}
    assert _integrator_options(Hybrid(), "largesteps", {"alpha": 0.5}) == {"alpha": 0.5}
    assert _integrator_options(Centroids(), "largesteps", None) is None
    assert _integrator_options(Hybrid(), "adam", None) is None


def test_yield_to_removes_only_the_opposing_component():
    from otsil.strategies import yield_to

    rng = np.random.default_rng(3)
    v, p = rng.normal(size=(200, 3)), rng.normal(size=(200, 3))
    p[:20] = 0.0
    out = yield_to(v, p)
    dot = np.einsum("ij,ij->i", out, p)
    assert np.all(dot >= -1e-12)  # never against the priority
    same = np.einsum("ij,ij->i", v, p) >= 0
    np.testing.assert_array_equal(out[same], v[same])  # not against it: untouched
    np.testing.assert_array_equal(out[:20], v[:20])  # no priority: untouched
    # the removed part is along p only: what is left across p is v's own
    cross = np.cross(out[~same], p[~same]), np.cross(v[~same], p[~same])
    np.testing.assert_allclose(cross[0], cross[1], atol=1e-12)
    assert np.abs(dot[~same]).max() < 1e-12  # exactly the along-p part was removed
    with pytest.raises(ValueError, match="shape"):
        yield_to(v, p[:5])


@pytest.mark.parametrize("k", [1, 2])
def test_the_moving_pixels_lift_is_the_pixel_strategys_face_mean_lift(k):
    # an independent computation: Pixels(average="all") lifts every fragment's vector
    from otsil.boundary import _face_mean_lift
    from otsil.raster import rasterize_screen, screen_input
    from otsil.strategies import Pixels

    rng = np.random.default_rng(5)
    mesh = shapes.sphere(3)
    mesh = mesh.with_vertices(
        mesh.vertices * [1.0, 0.6, 0.8] + 0.02 * rng.normal(size=(mesh.n_vertices, 3))
    )
    cam = Camera.default((96, 64))
    render_cam = cam if k == 1 else cam.with_resolution((96 // k, 64 // k))
    uv, z, shape, persp = screen_input(mesh, render_cam)
    raster = rasterize_screen(uv, z, mesh.faces, shape, perspective=persp, fragments=True)
    u = rng.normal(size=(*shape, 2))
    u[rng.random(shape) < 0.7] = 0.0  # most pixels still
    got = _face_mean_lift(mesh, cam, render_cam, raster.fragments, raster.mask, u)
    pix = Pixels(resolution=(96 // k, 64 // k), average="all")
    frags = pix._fragments(mesh, cam)
    vec = u.reshape(-1, 2)[raster.mask.ravel()]
    want = np.asarray(Pixels._lift(mesh, frags, "all") @ vec.ravel()).reshape(-1, 3)
    assert np.abs(want).max() > 1e-2
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_mismatch_is_one_minus_the_iou_at_the_pooled_resolution():
    from otsil.boundary import mismatch
    from otsil.metrics import iou

    mesh, cam = _slab(), Camera.default(64)
    mask = rasterize_mask(mesh, cam)
    assert mismatch(mesh, cam, mask) == 0.0
    shifted = np.roll(mask, 6, axis=1)
    assert mismatch(mesh, cam, shifted) == pytest.approx(1 - iou(mask, shifted))
    coarse = rasterize_mask(mesh, Camera.default(32))
    pooled = shifted.reshape(32, 2, 32, 2).mean(axis=(1, 3)) >= 0.5
    assert mismatch(mesh, cam, shifted, 2) == pytest.approx(1 - iou(coarse, pooled))


def test_the_boundary_term_renders_at_the_camera_once_close():
    mesh, cam = _slab(), Camera.default(128)
    mask = rasterize_mask(mesh, cam)
    h = Hybrid(resolution=64, fine_below=0.05)
    assert h.boundary_resolution(mesh, cam, mask) == (128, 2)  # matched: the camera's own
    far = np.roll(mask, 30, axis=1)
    assert h.boundary_resolution(mesh, cam, far) == (64, 1)  # far off: the coarse rendering
    assert Hybrid(resolution=64, fine_below=0.0).boundary_resolution(mesh, cam, mask) == (64, 1)
    assert Hybrid(resolution=128).boundary_resolution(mesh, cam, mask) == (128, 1)


def test_the_hybrid_transport_blur_reaches_the_solver(monkeypatch):
    import otsil.ot

    seen = []
    real = otsil.ot.transport

    def spy(*args, **kwargs):
        seen.append(kwargs.get("blur"))
        return real(*args, **kwargs)

    monkeypatch.setattr(otsil.ot, "transport", spy)
    mesh, cam = _slab(), Camera.default(128)
    mask = np.roll(rasterize_mask(mesh, cam), 8, axis=1)
    Hybrid(transport_blur=4.0).velocity(mesh, cam, mask)
    Hybrid(transport_blur=0.0).velocity(mesh, cam, mask)
    Hybrid(transport_blur=4.0).velocity(mesh, cam, mask, blur=0.5)
    assert seen == [1.0, None, 0.5]  # 4 px per 512 at 128 px; none; the caller's
