"""Camera: projection conventions, Jacobian against finite differences, backprojection."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from otsil import Camera, backproject


def random_camera(rng: np.random.Generator, orthographic: bool) -> Camera:
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    up = rng.normal(size=3)
    while np.linalg.norm(np.cross(up, direction)) < 0.2:
        up = rng.normal(size=3)
    return Camera.look_at(
        direction * rng.uniform(2.5, 6.0),
        target=rng.uniform(-0.3, 0.3, 3),
        up=up,
        fov=rng.uniform(20, 80),
        resolution=(int(rng.integers(16, 800)), int(rng.integers(16, 800))),
        orthographic=orthographic,
    )


def random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(-1, 1, (n, 3))  # inside the unit cube, in front of every camera above


cameras = st.tuples(st.integers(0, 2**32 - 1), st.booleans())


@settings(deadline=None, max_examples=30)
@given(cameras)
def test_jacobian_matches_central_differences(params):
    seed, ortho = params
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, ortho)
    p = random_points(rng, 20)
    jac = cam.jacobian(p)
    assert jac.shape == (20, 2, 3)
    h = 1e-6
    fd = np.empty_like(jac)
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        fd[:, :, k] = (cam.project(p + dp)[0] - cam.project(p - dp)[0]) / (2 * h)
    scale = np.abs(jac).max()
    np.testing.assert_allclose(jac, fd, atol=1e-7 * scale, rtol=1e-6)


@settings(deadline=None, max_examples=30)
@given(cameras)
def test_project_jacobian_is_project_and_the_closed_form_jacobian(params):
    seed, ortho = params
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, ortho)
    p = random_points(rng, 25)
    uv, depth, jac = cam.project_jacobian(p)
    ref_uv, ref_depth = cam.project(p)
    np.testing.assert_array_equal(uv, ref_uv)  # the compiled pass keeps numpy's operation order
    np.testing.assert_array_equal(depth, ref_depth)
    # closed form from the camera-frame point (X, Y, Z), rotation rows r0, r1, r2
    pc = (p - cam.eye) @ cam.rotation.T
    r, f = cam.rotation, cam.focal
    if ortho:
        expected = np.broadcast_to(f * r[:2], (25, 2, 3))
    else:
        x, y, z = pc.T
        expected = np.stack(
            [
                f / z[:, None] * (r[0] - (x / z)[:, None] * r[2]),
                f / z[:, None] * (r[1] - (y / z)[:, None] * r[2]),
            ],
            axis=1,
        )
    np.testing.assert_allclose(jac, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_array_equal(cam.jacobian(p), jac)


def test_project_jacobian_rejects_points_behind_the_camera():
    cam = Camera.look_at((0.0, 0.0, 3.0), resolution=64)
    with pytest.raises(ValueError, match="behind the camera"):
        cam.project_jacobian(np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 0.0]]))


@settings(deadline=None, max_examples=30)
@given(cameras)
def test_pinv_is_a_right_inverse_and_the_minimal_norm_motion(params):
    seed, ortho = params
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, ortho)
    p = random_points(rng, 15)
    jac = cam.jacobian(p)
    duv = rng.normal(size=(15, 2))
    dp = backproject(jac, duv, mode="pinv")
    # J J⁺ = I: the motion moves the projection by exactly duv to first order
    np.testing.assert_allclose(np.einsum("nij,nj->ni", jac, dp), duv, atol=1e-9)
    for e in np.eye(2):
        cols = backproject(jac, np.broadcast_to(e, (15, 2)), mode="pinv")
        np.testing.assert_allclose(
            np.einsum("nij,nj->ni", jac, cols), np.broadcast_to(e, (15, 2)), atol=1e-9
        )
    # it agrees with numpy's pseudo-inverse and is orthogonal to J's null space
    np.testing.assert_allclose(
        dp, np.einsum("nij,nj->ni", np.linalg.pinv(jac), duv), rtol=1e-8, atol=1e-12
    )
    null = np.cross(jac[:, 0], jac[:, 1])
    cos = np.einsum("nk,nk->n", dp, null) / (
        np.linalg.norm(dp, axis=1) * np.linalg.norm(null, axis=1)
    )
    assert np.abs(cos).max() < 1e-9
    other = dp + rng.normal(size=(15, 1)) * null
    assert np.all(np.linalg.norm(other, axis=1) > np.linalg.norm(dp, axis=1))
    # the projection moves by duv to first order (central difference along dp)
    h = 1e-6
    moved = (cam.project(p + h * dp)[0] - cam.project(p - h * dp)[0]) / (2 * h)
    np.testing.assert_allclose(moved, duv, atol=1e-6 * np.abs(duv).max())


@settings(deadline=None, max_examples=20)
@given(cameras)
def test_transpose_is_the_chain_rule(params):
    seed, ortho = params
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, ortho)
    p = random_points(rng, 10)
    target = rng.uniform(0, 100, (10, 2))

    def energy(points):  # W(u(p)) = ½ Σ |u − target|², ∂W/∂u = u − target
        return 0.5 * np.sum((cam.project(points)[0] - target) ** 2)

    dw_du = cam.project(p)[0] - target
    jac = cam.jacobian(p)
    grad = backproject(jac, dw_du, mode="transpose")
    np.testing.assert_allclose(grad, np.einsum("nij,ni->nj", jac, dw_du), rtol=1e-12)
    np.testing.assert_allclose(cam.backproject(p, dw_du, mode="transpose"), grad, rtol=1e-12)
    h = 1e-6
    fd = np.zeros_like(p)
    for i in range(len(p)):
        for k in range(3):
            dp = np.zeros_like(p)
            dp[i, k] = h
            fd[i, k] = (energy(p + dp) - energy(p - dp)) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(grad).max())


def test_bad_backprojection_mode_raises():
    cam = Camera.default(32)
    with pytest.raises(ValueError, match="mode"):
        cam.backproject([[0.0, 0.0, 0.0]], [[1.0, 0.0]], mode="inverse")


@settings(deadline=None, max_examples=20)
@given(cameras)
def test_project_unproject_round_trip(params):
    seed, ortho = params
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, ortho)
    p = random_points(rng, 50)
    uv, depth = cam.project(p)
    np.testing.assert_allclose(cam.unproject(uv, depth), p, atol=1e-12)
    np.testing.assert_allclose(depth, cam.to_camera(p)[:, 2], rtol=1e-14)


@pytest.mark.parametrize("ortho", [False, True])
def test_pixel_convention(ortho):
    cam = Camera.look_at((0, 0, 3), resolution=(64, 48), orthographic=ortho)
    uv, depth = cam.project([[0.0, 0.0, 0.0], [0.0, 0.0, -2.0]])
    np.testing.assert_allclose(uv, [[32.0, 24.0], [32.0, 24.0]])  # optical axis: (W/2, H/2)
    np.testing.assert_allclose(depth, [3.0, 5.0])
    front = Camera.default(64)
    (u0, v0), (ux, vx), (uy, vy) = front.project([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]])[0]
    assert ux > u0 and vx == pytest.approx(v0)  # world +x is to the right
    assert vy < v0 and uy == pytest.approx(u0)  # world +y is up: smaller v (y down)


def test_default_view_frames_a_unit_sphere():
    cam = Camera.default(100)
    np.testing.assert_allclose(cam.eye, [0, 0, 3.5])
    assert cam.project([[0.0, 1.0, 0.0]])[0][0, 1] > 0  # top of the unit sphere in view
    views = ["front", "back", "left", "right", "top", "bottom"]
    for view in views:
        c = Camera.default(16, view)
        np.testing.assert_allclose(c.project([[0.0, 0.0, 0.0]])[0], [[8.0, 8.0]], atol=1e-12)
    with pytest.raises(ValueError, match="unknown view"):
        Camera.default(16, "diagonal")


@pytest.mark.parametrize("ortho", [False, True])
def test_points_behind_the_camera_raise(ortho):
    cam = Camera.look_at((0, 0, 3), resolution=16)
    behind = [[0.0, 0.0, 0.0], [0.0, 0.0, 4.0]]
    with pytest.raises(ValueError, match="behind the camera"):
        cam.project(behind)
    with pytest.raises(ValueError, match="behind the camera"):
        cam.jacobian(behind)
    with pytest.raises(ValueError, match="behind the camera"):
        cam.project([[0.0, 0.0, 3.0]])  # at the camera centre
    ortho_cam = Camera.look_at((0, 0, 3), resolution=16, orthographic=True)
    assert np.isfinite(ortho_cam.project(behind)[0]).all()  # parallel projection has no "behind"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"resolution": 0}, "resolution"),
        ({"resolution": (32, -1)}, "resolution"),
        ({"resolution": 12.5}, "resolution"),
        ({"fov": 0.0}, "fov"),
        ({"fov": 180.0}, "fov"),
        ({"up": (0.0, 0.0, 1.0)}, "parallel"),
        ({"target": (0.0, 0.0, 3.0)}, "coincide"),
    ],
)
def test_bad_camera_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Camera.look_at((0.0, 0.0, 3.0), **kwargs)


def test_bad_points_shape_raises():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Camera.default(16).project([[0.0, 0.0]])


@pytest.mark.parametrize("ortho", [False, True])
def test_with_resolution_keeps_framing(ortho):
    rng = np.random.default_rng(0)
    cam = Camera.look_at((1.0, 0.5, 3.0), resolution=(80, 60), fov=45, orthographic=ortho)
    p = random_points(rng, 30)
    for factor in (0.5, 3.0):
        other = cam.with_resolution((int(80 * factor), int(60 * factor)))
        assert other.resolution == (int(80 * factor), int(60 * factor))
        np.testing.assert_allclose(other.project(p)[0], cam.project(p)[0] * factor, rtol=1e-12)
        np.testing.assert_allclose(other.project(p)[1], cam.project(p)[1], rtol=1e-14)
    assert cam.with_resolution((80, 60)).focal == cam.focal


def test_with_resolution_to_another_aspect_keeps_the_axis_centred():
    cam = Camera.look_at((0.0, 0.0, 3.0), resolution=(30, 10))
    other = cam.with_resolution(160)
    np.testing.assert_allclose(other.project([[0.0, 0.0, 0.0]])[0], [[80.0, 80.0]])


def test_push_forward_is_the_first_order_image_motion_and_inverts_pinv():
    rng = np.random.default_rng(11)
    cam = Camera.look_at((0.4, -0.3, 3.0), resolution=(80, 60))
    p = rng.normal(scale=0.4, size=(6, 3))
    v = rng.normal(size=(6, 3))
    h = 1e-6
    fd = (cam.project(p + h * v)[0] - cam.project(p - h * v)[0]) / (2 * h)
    np.testing.assert_allclose(cam.push_forward(p, v), fd, rtol=1e-6, atol=1e-8)
    duv = rng.normal(size=(6, 2))
    np.testing.assert_allclose(cam.push_forward(p, cam.backproject(p, duv)), duv, atol=1e-12)
