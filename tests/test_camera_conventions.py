"""Camera conversions to OpenGL/nvdiffrast and PyTorch3D, checked without either library.

Points go through the returned matrices as those libraries document it, in
numpy, and must land on the pixel positions of :meth:`Camera.project`:

- nvdiffrast (OpenGL conventions): ``clip = P V [p, 1]``, NDC = clip.xyz / w,
  x from −1 (left) to 1 (right), y from −1 (bottom) to 1 (top); the image is
  stored bottom-up, so row 0 spans NDC y in ``[−1, −1 + 2/H]``.
- PyTorch3D: ``X_view = X_world @ R + T``; NDC ``x = fx X/Z + px`` (orthographic
  ``fx X + px``); screen ``(W/2 − s x, H/2 − s y)`` with ``s = min(W, H)/2``
  (``get_ndc_to_screen_transform`` with its x/y flip), origin at the top-left
  corner of the top-left pixel.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from otsil.camera import Camera


def _camera(seed: int, orthographic: bool) -> Camera:
    """An off-centre, non-square camera looking at the unit ball from a random side."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    eye = 3.0 * d / np.linalg.norm(d)
    base = Camera.look_at(
        eye,
        up=rng.normal(size=3),
        resolution=(int(rng.integers(20, 90)), int(rng.integers(20, 90))),
        orthographic=orthographic,
    )
    w, h = base.resolution
    principal = (w / 2 + rng.uniform(-5, 5), h / 2 + rng.uniform(-5, 5))
    return Camera(
        base.rotation,
        base.eye,
        base.resolution,
        base.focal * rng.uniform(0.7, 1.3),
        principal,
        orthographic,
    )


def _points(seed: int) -> np.ndarray:
    return np.random.default_rng(seed + 1).uniform(-0.8, 0.8, size=(50, 3))


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 10_000), orthographic=st.booleans(), y_down=st.booleans())
def test_opengl_matrices_reproduce_the_pixels(seed, orthographic, y_down):
    cam = _camera(seed, orthographic)
    p = _points(seed)
    uv, depth = cam.project(p)
    gl = cam.to_opengl(near=0.5, far=10.0, y_down=y_down)
    clip = np.column_stack([p, np.ones(len(p))]) @ (gl.projection @ gl.view).T
    np.testing.assert_allclose(clip, gl.clip(p), atol=1e-12)
    ndc = clip[:, :3] / clip[:, 3:]
    w, h = cam.resolution
    column = (ndc[:, 0] + 1) / 2 * w
    row_from_bottom = (ndc[:, 1] + 1) / 2 * h  # nvdiffrast's row coordinate
    np.testing.assert_allclose(column, uv[:, 0], atol=1e-9)
    v = row_from_bottom if y_down else h - row_from_bottom
    np.testing.assert_allclose(v, uv[:, 1], atol=1e-9)
    # NDC z increases away from the viewer and stays inside the clip volume
    assert np.all(np.abs(ndc[:, 2]) < 1)
    order = np.argsort(depth)
    assert np.all(np.diff(ndc[order, 2]) > 0)
    if not orthographic:
        np.testing.assert_allclose(clip[:, 3], depth, rtol=1e-12)  # w is the depth


def test_opengl_view_is_a_rigid_y_up_eye_space():
    cam = Camera.default(32)
    gl = cam.to_opengl()
    r = gl.view[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # the default camera at +z looking at the origin: eye space is world space shifted
    np.testing.assert_allclose(gl.view[:3, 3], [0, 0, -3.5], atol=1e-12)
    np.testing.assert_allclose(r, np.eye(3), atol=1e-12)
    up = gl.view @ [0, 1, 0, 1]
    assert up[1] > 0  # world up is eye-space up


def test_opengl_refuses_bad_clip_planes():
    with pytest.raises(ValueError, match="near < far"):
        Camera.default(8).to_opengl(near=0.0)
    with pytest.raises(ValueError, match="near < far"):
        Camera.default(8).to_opengl(near=2.0, far=1.0)


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 10_000), orthographic=st.booleans())
def test_pytorch3d_conversion_reproduces_the_pixels(seed, orthographic):
    cam = _camera(seed, orthographic)
    p = _points(seed)
    uv, depth = cam.project(p)
    c = cam.to_pytorch3d()
    assert c.orthographic == orthographic
    view = p @ c.R + c.T  # row vectors, as PyTorch3D's Transform3d
    np.testing.assert_allclose(view[:, 2], depth, atol=1e-12)
    (fx, fy), (px, py) = c.focal_length, c.principal_point
    if orthographic:
        x, y = fx * view[:, 0] + px, fy * view[:, 1] + py
    else:
        x, y = fx * view[:, 0] / view[:, 2] + px, fy * view[:, 1] / view[:, 2] + py
    h, w = c.image_size
    assert (w, h) == cam.resolution
    s = min(w, h) / 2
    np.testing.assert_allclose(np.column_stack([w / 2 - s * x, h / 2 - s * y]), uv, atol=1e-9)


def test_pytorch3d_view_axes_point_left_up_forward():
    """A point right of and above the image centre has view x < 0 and y > 0."""
    cam = Camera.default(64)
    c = cam.to_pytorch3d()
    right_up = cam.unproject([[40.0, 20.0]], [3.0])  # x right, y down in pixels
    view = right_up @ c.R + c.T
    assert view[0, 0] < 0 and view[0, 1] > 0 and view[0, 2] == pytest.approx(3.0)
    np.testing.assert_allclose(c.R @ c.R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(c.R) == pytest.approx(1.0)
    kw = c.kwargs()
    assert (
        kw["in_ndc"] is True and np.shape(kw["R"]) == (1, 3, 3) and kw["image_size"] == [[64, 64]]
    )
