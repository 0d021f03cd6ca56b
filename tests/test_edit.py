"""Silhouette edits: identities, rotations measured independently, locality, control points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage.measure import label, regionprops
from skimage.transform import rotate

from otsil.edit import (
    WARP_METHODS,
    displacement,
    point_warp_map,
    rotate_region,
    rotation_map,
    warp_points,
)
from otsil.metrics import iou


def disc(shape, centre, r):
    h, w = shape
    ii, jj = np.mgrid[:h, :w]
    return (jj + 0.5 - centre[0]) ** 2 + (ii + 0.5 - centre[1]) ** 2 <= r * r


def bar(shape, centre, length, width, angle_deg=0.0):
    """A bar through centre, its long axis at angle_deg counter-clockwise on screen from +x."""
    h, w = shape
    ii, jj = np.mgrid[:h, :w]
    x, y = jj + 0.5 - centre[0], ii + 0.5 - centre[1]
    t = np.deg2rad(angle_deg)
    along = x * np.cos(t) - y * np.sin(t)  # screen y is down: counter-clockwise turns toward -y
    across = x * np.sin(t) + y * np.cos(t)
    return (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)


def blobs(seed, shape=(64, 80)):
    rng = np.random.default_rng(seed)
    m = np.zeros(shape, bool)
    for _ in range(4):
        c = rng.uniform([10, 10], [shape[1] - 10, shape[0] - 10])
        m |= disc(shape, c, rng.uniform(4, 12))
    return m


@given(seed=st.integers(0, 10_000), angle=st.floats(-1e-9, 1e-9))
@settings(deadline=None, max_examples=15)
def test_zero_angle_and_identity_points_reproduce_the_mask(seed, angle):
    m = blobs(seed)
    assert np.array_equal(rotate_region(m, (40, 30), angle, radius=20, falloff=10), m)
    pts = np.array([[5.0, 7.0], [60.0, 12.0], [33.3, 50.1], [70.0, 60.0]])
    for method in WARP_METHODS:
        assert np.array_equal(warp_points(m, pts, pts, method=method), m), method


def test_rotating_a_disc_about_its_centre_leaves_it():
    m = disc((96, 96), (47.3, 50.1), 25)
    ii, jj = np.mgrid[:96, :96]
    r = np.hypot(jj + 0.5 - 47.3, ii + 0.5 - 50.1)
    for angle in (17.0, 90.0, -133.0):
        out = rotate_region(m, (47.3, 50.1), angle, radius=30, falloff=10)
        flipped = out ^ m  # resampling may flip only pixels on the rim, and few of them
        assert np.all(np.abs(r[flipped] - 25) < 1.0) and flipped.sum() <= 0.02 * m.sum(), angle


def test_pixels_beyond_the_falloff_are_untouched():
    rng = np.random.default_rng(3)
    m = rng.random((80, 100)) < 0.5  # every pixel is a test case
    pivot, radius, falloff = np.array([40.0, 35.0]), 15.0, 8.0
    out = rotate_region(m, pivot, 63.0, radius, falloff)
    far = ~disc(m.shape, pivot, radius + falloff + 1.0)
    assert np.array_equal(out[far], m[far])
    assert not np.array_equal(out, m)  # and inside, something did move
    d = displacement(m.shape, rotation_map(pivot, 63.0, radius, falloff))
    assert np.all(d[far] == 0) and np.all(d[disc(m.shape, pivot, radius - 1) & ~disc(
        m.shape, pivot, 3)] > 1.5)  # fmt: skip


@pytest.mark.parametrize("angle", [-70.0, -25.0, 10.0, 40.0, 85.0])
def test_a_rotated_bar_turns_its_principal_axis_by_the_angle(angle):
    shape, c = (128, 128), (64.0, 64.0)
    m = bar(shape, c, 80, 9)
    out = rotate_region(m, c, angle, radius=50, falloff=10)
    (before,), (after,) = regionprops(label(m)), regionprops(label(out))
    turn = np.rad2deg(after.orientation - before.orientation)
    turn = (turn + 90) % 180 - 90  # an axis is defined modulo 180 degrees
    assert abs(turn - angle) < 1.0, (turn, angle)
    # and the sense agrees with scikit-image's rotate (counter-clockwise as displayed)
    ref = rotate(m.astype(float), angle, center=(c[0] - 0.5, c[1] - 0.5), order=1) > 0.5
    assert iou(out, ref) > 0.97


def test_the_full_region_rotates_rigidly_like_skimage():
    m = blobs(11, (90, 90)) & disc((90, 90), (45, 45), 40)
    out = rotate_region(m, (45, 45), 33.0, radius=80, falloff=0)
    ref = rotate(m.astype(float), 33.0, center=(44.5, 44.5), order=1) > 0.5
    assert np.count_nonzero(out ^ ref) <= 0.005 * m.sum()


def test_a_region_turns_alone_and_the_rest_stays():
    shape = (120, 160)
    body = disc(shape, (110, 60), 30)
    arm = bar(shape, (55, 60), 60, 10) & ~body
    region = np.zeros(shape, bool)
    region[:, :80] = True  # left of the body's edge: the arm only
    out = rotate_region(body | arm, (80, 60), -40.0, radius=70, falloff=10, region=region)
    assert np.all(out[body])  # the body is kept whole
    assert np.array_equal(out[:, 90:], (body | arm)[:, 90:])
    moved = label(out & region & ~body)
    (part,) = [r for r in regionprops(moved) if r.area > 100]
    turn = (np.rad2deg(part.orientation - np.pi / 2) + 90) % 180 - 90
    assert abs(turn - -40.0) < 2.0
    with pytest.raises(ValueError, match="no foreground"):
        rotate_region(body | arm, (80, 60), 10, 20, region=np.zeros(shape, bool))
    with pytest.raises(ValueError, match="shape"):
        rotate_region(body | arm, (80, 60), 10, 20, region=np.ones((3, 3), bool))


@pytest.mark.parametrize("method", WARP_METHODS)
def test_the_warp_moves_a_marker_at_a_control_point_to_its_destination(method):
    shape = (100, 120)
    src = np.array([[30.5, 40.5], [90.5, 30.5], [60.5, 80.5], [15.5, 85.5]])
    dst = src.copy()
    dst[0] = [45.5, 30.5]  # move one point, pin the others
    m = disc(shape, src[0], 2.0) | disc(shape, (100.5, 80.5), 5.0)
    out = warp_points(m, src, dst, method=method)
    near = disc(shape, dst[0], 8.0)
    assert not (out & disc(shape, src[0], 4.0) & ~near).any()  # it left its old place
    ii, jj = np.nonzero(out & near)
    assert len(ii) >= 0.7 * disc(shape, (0, 0), 2.0).sum()
    assert out[int(dst[0, 1]), int(dst[0, 0])]
    # piecewise-affine: each triangle round the point has its own affine, which skews the marker
    tol = 1.5 if method == "piecewise-affine" else 0.75
    assert np.hypot(jj.mean() + 0.5 - dst[0, 0], ii.mean() + 0.5 - dst[0, 1]) < tol
    # the inverse map is exact at every control point
    np.testing.assert_allclose(point_warp_map(src, dst, shape, method)(dst), src, atol=1e-6)


def test_pins_hold_the_image_near_them():
    shape = (100, 100)
    src = np.array([[20.0, 50.0], [80.0, 50.0], [50.0, 20.0], [50.0, 80.0]])
    dst = src.copy()
    dst[0] += [10.0, 0.0]
    for method in WARP_METHODS:
        d = displacement(shape, point_warp_map(src, dst, shape, method))
        assert d[49, 79] < 0.5 and d[49, 29] > 9.0, method  # pinned vs moved point


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda m: rotate_region(m * 0.5, (5, 5), 10, 5), "not binary"),
        (lambda m: rotate_region(np.zeros_like(m), (5, 5), 10, 5), "empty"),
        (lambda m: rotate_region(m, (-3, 5), 10, 5), "outside"),
        (lambda m: rotate_region(m, (5, 50), 10, 5), "outside"),
        (lambda m: rotate_region(m, (5, 5), 10, 0), "radius"),
        (lambda m: rotate_region(m, (5, 5), 10, 5, -1), "falloff"),
        (lambda m: rotate_region(m, (5, 5), np.nan, 5), "angle"),
        (lambda m: warp_points(m, [[1, 1], [2, 2]], [[1, 1]]), "one destination per source"),
        (lambda m: warp_points(m, [[1, 1]], [[1, 99]]), "outside"),
        (lambda m: warp_points(m, [[1, 1], [1, 1]], [[1, 1], [2, 2]]), "distinct"),
        (lambda m: warp_points(m, np.zeros((0, 2)), np.zeros((0, 2))), "non-empty"),
        (lambda m: warp_points(m, [[1, 1]], [[2, 2]], method="cage"), "unknown warp method"),
        (lambda m: warp_points(m, [[1, 1], [3, 3]], [[2, 2], [4, 4]], "mls-affine"), "at least 3"),
        (lambda m: warp_points(m.astype(float) * 3, [[1, 1]], [[2, 2]]), "not binary"),
    ],
)
def test_bad_inputs_raise_a_clear_value_error(call, message):
    m = disc((20, 30), (10, 10), 5)
    with pytest.raises(ValueError, match=message):
        call(m)
