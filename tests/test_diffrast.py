"""Tests of the nvdiffrast-style antialias pass and the differentiable-rasterization baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from otsil import Camera, Mesh, shapes
from otsil.diffrast import (
    DiffRast,
    antialias,
    antialias_backward,
    antialias_screen,
    image_loss,
    opposite_vertices,
    silhouette_loss_and_gradient,
)
from otsil.raster import rasterize
from otsil.strategies import STRATEGIES, Target

SETTINGS = settings(deadline=None, max_examples=8)


# -- independent references ------------------------------------------------------


def opposite_brute(faces) -> np.ndarray:
    """Opposite vertices by searching every other face for each edge."""
    faces = [tuple(int(v) for v in f) for f in faces]
    out = np.full((len(faces), 3), -1)
    for f, tri in enumerate(faces):
        if len(set(tri)) < 3:
            continue
        for k in range(3):
            edge = {tri[(k + 1) % 3], tri[(k + 2) % 3]}
            others = [
                (g, other)
                for g, other in enumerate(faces)
                if g != f and len(set(other)) == 3 and edge <= set(other)
            ]
            if len(others) == 1:
                (other,) = [o for _, o in others]
                out[f, k] = next(v for v in other if v not in edge)
    return out


def _same_sign(a: float, b: float) -> bool:
    return math.copysign(1.0, a) == math.copysign(1.0, b)


def antialias_reference(uv, faces, face_id, depth, color, opp=None):
    """A pixel-pair loop transcribing nvdiffrast's forward analysis kernel, in Python floats.

    ``opp`` defaults to :func:`opposite_brute`. Returns the image and a dict
    (pixel0, pixel1, down) -> (edge vertex pair, alpha) of the pairs whose colours differ.
    """
    h, w = face_id.shape
    c = np.array(color, dtype=np.float64).reshape(h, w, -1)
    out = c.copy()
    opp = opposite_brute(faces) if opp is None else opp
    items = {}
    for py in range(h):
        for px in range(w):
            for d in (0, 1):
                qx, qy = (px + 1, py) if d == 0 else (px, py + 1)
                if qx >= w or qy >= h or face_id[py, px] == face_id[qy, qx]:
                    continue
                t0, t1 = int(face_id[py, px]), int(face_id[qy, qx])
                tri = t0 if t0 >= 0 else t1
                if t0 >= 0 and t1 >= 0:
                    tri = t0 if depth[py, px] < depth[qy, qx] else t1
                ox, oy = (px, py) if tri == t0 else (qx, qy)
                fx, fy = ox + 0.5, oy + 0.5
                vi = [int(v) for v in faces[tri]]
                pts = [(uv[v][0] - fx, uv[v][1] - fy) for v in vi]
                wing = [
                    (uv[o][0] - fx, uv[o][1] - fy) if o >= 0 else pts[k]
                    for k, o in enumerate(opp[tri])
                ]
                (x0, y0), (x1, y1), (x2, y2) = pts
                bb = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
                a = []
                for k in range(3):
                    (xa, ya), (xb, yb), (xo, yo) = pts[(k + 1) % 3], pts[(k + 2) % 3], wing[k]
                    a.append((xa - xo) * (yb - yo) - (xb - xo) * (ya - yo))
                if d:
                    pts = [(y, x) for x, y in pts]
                ds = 1.0 if tri == t0 else -1.0
                best, best_k = -math.inf, None
                for k in range(3):
                    (xa, ya), (xb, yb) = pts[(k + 1) % 3], pts[(k + 2) % 3]
                    if _same_sign(ya, yb):
                        continue
                    cross = ds * (xa * (yb - ya) - ya * (xb - xa)) / (yb - ya)
                    if cross > best:
                        best, best_k = cross, k
                if best_k is None:
                    continue
                (xa, ya), (xb, yb) = pts[(best_k + 1) % 3], pts[(best_k + 2) % 3]
                if not (_same_sign(a[best_k], bb) and abs(yb - ya) >= abs(xb - xa)):
                    continue
                if not -1 / 16 < best < 1 + 1 / 16:
                    continue
                alpha = ds * (0.5 - min(max(best, 0.0), 1.0))
                target = (py, px) if alpha > 0 else (qy, qx)
                diff = c[qy, qx] - c[py, px]
                out[target] += alpha * diff
                if np.any(diff != 0):
                    edge = (vi[(best_k + 1) % 3], vi[(best_k + 2) % 3])
                    items[(py * w + px, qy * w + qx, d)] = (edge, alpha)
    return out.reshape(np.shape(color)), items


def random_mesh_view(seed: int, res: int = 32, noise: float = 0.15, orthographic=False):
    """A noisy icosphere seen from a random direction: folds give inner silhouettes."""
    rng = np.random.default_rng(seed)
    m = shapes.sphere(1)
    v = m.vertices * (1 + noise * rng.standard_normal((m.n_vertices, 1)))
    v = v + 0.05 * rng.standard_normal(v.shape)
    eye = rng.standard_normal(3)
    eye *= 3.5 / np.linalg.norm(eye)
    up = np.cross(eye, rng.standard_normal(3))
    cam = Camera.look_at(eye, up=up, resolution=res, orthographic=orthographic)
    return Mesh(v, m.faces), cam


def structure(ctx):
    """What must not change under a finite-difference perturbation."""
    return (
        ctx.raster.face_id.tobytes(),
        ctx.pixel0.tobytes(),
        ctx.pixel1.tobytes(),
        ctx.edge.tobytes(),
        ctx.pixel.tobytes(),
    )


# -- edge adjacency --------------------------------------------------------------


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_opposite_vertices_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, 7, size=(int(rng.integers(1, 14)), 3))
    faces = np.concatenate([faces, shapes.sphere(0).faces[:6]])  # some manifold edges too
    assert np.array_equal(opposite_vertices(faces), opposite_brute(faces))


def test_opposite_vertices_closed_mesh_has_no_boundary():
    f = shapes.sphere(2).faces
    opp = opposite_vertices(f)
    assert np.all(opp >= 0)
    assert not np.any(opp == f)  # the far vertex is never on the face itself


# -- forward pass ------------------------------------------------------------------


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_antialias_matches_pixel_pair_loop(seed, orthographic):
    """Vectorised pass == a scalar transcription of nvdiffrast's kernel, colours and depths."""
    mesh, cam = random_mesh_view(seed, res=24, orthographic=orthographic)
    uv, z = cam.project(mesh.vertices)
    rng = np.random.default_rng(seed)
    color = rng.random((24, 24, 2))
    image, ctx = antialias(mesh, cam, color=color)
    r = rasterize(mesh, cam)
    ref, items = antialias_reference(uv, mesh.faces, r.face_id, r.depth, color)
    np.testing.assert_allclose(image, ref, rtol=0, atol=1e-12)
    got = {
        (int(a), int(b), int(d)): ((int(e[0]), int(e[1])), float(al))
        for a, b, d, e, al in zip(
            ctx.pixel0, ctx.pixel1, ctx.down, ctx.edge, ctx.alpha, strict=True
        )
    }
    assert got.keys() == items.keys()
    for key, (edge, alpha) in items.items():
        assert got[key][0] == edge
        assert got[key][1] == pytest.approx(alpha, abs=1e-12)


def test_silhouette_pairs_match_reference_on_binary_mask():
    mesh, cam = random_mesh_view(7, res=40)
    uv, _ = cam.project(mesh.vertices)
    r = rasterize(mesh, cam)
    image, _ = antialias(mesh, cam)
    ref, _ = antialias_reference(uv, mesh.faces, r.face_id, r.depth, r.mask.astype(float))
    np.testing.assert_allclose(image, ref, rtol=0, atol=1e-12)


def test_vertical_edge_blends_by_coverage():
    """A straight edge at x = 10.3: pixel 10 is covered over 0.3 of its width, pixel 9 fully."""
    uv = [[3.2, 2.0], [10.3, 2.0], [10.3, 18.0], [3.2, 18.0]]
    faces = [[0, 1, 2], [0, 2, 3]]
    image, ctx = antialias_screen(uv, [1.0] * 4, faces, (20, 16))
    rows = slice(4, 16)  # away from the horizontal edges and the corners
    np.testing.assert_allclose(image[rows, 10], 0.3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(image[rows, 9], 1.0, rtol=0, atol=0)
    # and the left edge at x = 3.2: pixel 3 (centre 3.5) covered over 0.8
    np.testing.assert_allclose(image[rows, 3], 0.8, rtol=0, atol=1e-12)
    np.testing.assert_allclose(image[rows, 2], 0.0, rtol=0, atol=0)


def test_edges_near_the_pair_axis_are_left_to_the_other_direction():
    """A bottom edge 20° from horizontal: only vertical pairs blend across it."""
    t = np.tan(np.radians(20))
    uv = [[2.3, 2.2], [17.6, 2.2 + 0.0], [17.6, 8.1 + 15.3 * t], [2.3, 8.1]]
    faces = [[0, 1, 2], [0, 2, 3]]
    _, ctx = antialias_screen(uv, [1.0] * 4, faces, (20, 20))
    bottom = {tuple(sorted(e)) for e in ctx.edge[~ctx.down].tolist()}
    assert (2, 3) not in bottom
    assert (2, 3) in {tuple(sorted(e)) for e in ctx.edge[ctx.down].tolist()}


def test_depth_ties_go_to_the_second_pixels_triangle():
    """Two separate triangles at one depth overlapping between x = 9.8 and 10.3.

    Pixel 9 shows A (right edge 10.3), pixel 10 shows B (left edge 9.8). As in
    nvdiffrast the tie makes B the front triangle: its edge crosses 0.7 from
    pixel 10's centre, past the midpoint, so pixel 9 moves 0.2 of the way to
    pixel 10's colour. (With A in front, pixel 10 would move 0.3 towards pixel 9's.)
    """
    uv = [[2.0, 1.0], [10.3, 1.0], [10.3, 30.0], [9.8, 1.0], [18.0, 1.0], [9.8, 30.0]]
    faces = [[0, 1, 2], [3, 4, 5]]
    color = np.zeros((32, 20))
    color[:, 9], color[:, 10] = 1.0, 5.0
    image, ctx = antialias_screen(uv, [1.0] * 6, faces, (32, 20), color=color)
    rows = slice(12, 22)  # where A covers pixel 9 and B pixel 10
    assert np.all(ctx.raster.face_id[rows, 9] == 0) and np.all(ctx.raster.face_id[rows, 10] == 1)
    np.testing.assert_allclose(image[rows, 9], 1.0 + 0.2 * 4.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(image[rows, 10], 5.0)


def test_crossing_at_half_follows_nvdiffrasts_signed_zero():
    """Edges on pixel boundaries: c = ½ gives α = ±0.0, and nvdiffrast skips only +0.0.

    The left edge (x = 4) is blended from pixel 4, the pair's second pixel:
    α = −0.0, its gradient is kept. The right edge (x = 12) is blended from
    pixel 11, the first: α = +0.0, no gradient.
    """
    uv = np.array([[4.0, 3.3], [12.0, 3.3], [12.0, 14.6], [4.0, 14.6]])
    image, ctx = antialias_screen(uv, [1.0] * 4, [[0, 1, 2], [0, 2, 3]], (18, 16))
    grad = antialias_backward(ctx, np.ones_like(image))
    assert np.all(grad[[0, 3], 0] != 0)
    assert np.all(grad[[1, 2], 0] == 0)
    assert np.all(grad[:, 1] != 0)  # y-crossings are not at ½


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_image_equals_mask_away_from_silhouette_edges(seed):
    mesh, cam = random_mesh_view(seed, res=48)
    image, _ = antialias(mesh, cam)
    m = rasterize(mesh, cam).mask
    pad = np.pad(m, 1, mode="edge")
    near = (
        (pad[1:-1, :-2] != m) | (pad[1:-1, 2:] != m) | (pad[:-2, 1:-1] != m) | (pad[2:, 1:-1] != m)
    )
    assert np.array_equal(image[~near], m[~near].astype(float))
    assert np.any(image[near] != m[near])


# -- gradients -------------------------------------------------------------------------


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.sampled_from(["l2", "l1"]))
def test_screen_gradient_matches_finite_differences(seed, loss):
    mesh, cam = random_mesh_view(seed, res=32)
    uv, z = cam.project(mesh.vertices)
    rng = np.random.default_rng(seed)
    target = rng.random((32, 32)) < 0.4

    def f(q):
        image, ctx = antialias_screen(q, z, mesh.faces, (32, 32))
        return image_loss(image, target, loss)[0], ctx

    image, ctx = antialias_screen(uv, z, mesh.faces, (32, 32))
    grad = antialias_backward(ctx, image_loss(image, target, loss)[1])
    assert np.any(grad != 0)
    h, checked = 1e-6, 0
    for v in np.unique(ctx.edge):
        for k in range(2):
            up, down = uv.copy(), uv.copy()
            up[v, k] += h
            down[v, k] -= h
            (fp, cp), (fm, cm) = f(up), f(down)
            if structure(cp) != structure(ctx) or structure(cm) != structure(ctx):
                continue  # an edge crossed a pixel centre or the 45° line: not differentiable
            checked += 1
            assert grad[v, k] == pytest.approx((fp - fm) / (2 * h), abs=1e-6)
    assert checked >= 0.9 * 2 * np.unique(ctx.edge).size
    moved = np.zeros(len(uv), bool)
    moved[np.unique(ctx.edge)] = True
    assert np.all(grad[~moved] == 0)


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_vertex_gradient_matches_finite_differences(seed, orthographic):
    mesh, cam = random_mesh_view(seed, res=32, orthographic=orthographic)
    rng = np.random.default_rng(seed + 1)
    target = rng.random((32, 32)) < 0.5
    value, grad = silhouette_loss_and_gradient(mesh, cam, target)
    _, ctx = antialias(mesh, cam)
    h, checked, total = 1e-6, 0, 0
    for v in np.unique(ctx.edge):
        for k in range(3):
            total += 1
            fs = []
            for sign in (1, -1):
                x = mesh.vertices.copy()
                x[v, k] += sign * h
                moved = mesh.with_vertices(x)
                fs.append(silhouette_loss_and_gradient(moved, cam, target)[0])
                same = structure(antialias(moved, cam)[1]) == structure(ctx)
                if not same:
                    break
            if not same:
                continue
            checked += 1
            assert grad[v, k] == pytest.approx((fs[0] - fs[1]) / (2 * h), abs=1e-5)
    assert checked >= 0.9 * total
    others = np.setdiff1d(np.arange(mesh.n_vertices), ctx.edge)
    assert np.all(grad[others] == 0)


def _square(centre=(0.013, -0.021), half=0.5) -> Mesh:
    cx, cy = centre
    v = [
        [cx - half, cy - half, 0],
        [cx + half, cy - half, 0],
        [cx + half, cy + half, 0],
        [cx - half, cy + half, 0],
    ]
    return Mesh(v, [[0, 1, 2], [0, 2, 3]])


def test_gradient_vanishes_from_far_targets():
    """Disjoint silhouettes ≥ 2 pixels apart: the target contributes exactly nothing.

    With an image loss the gradient is not zero — the source's own boundary
    pixels still pull it to shrink — but it is *the same* whatever the target
    is, as long as it stays two pixels away: nothing points towards it.
    """
    cam = Camera.look_at((0, 0, 3), resolution=64)
    src = _square(half=0.3)
    m = rasterize(src, cam).mask
    rows, cols = np.nonzero(m)
    far = np.zeros_like(m)
    far[rows.min() : rows.max() + 1, cols.max() + 3 : cols.max() + 12] = True  # 2 free columns
    assert not np.any(far[:, cols.max() + 1 : cols.max() + 3])
    empty = np.zeros_like(m)
    for loss in ("l2", "l1"):
        _, g_far = silhouette_loss_and_gradient(src, cam, far, loss)
        _, g_empty = silhouette_loss_and_gradient(src, cam, empty, loss)
        assert np.array_equal(g_far, g_empty)
        # the target-dependent term −2 Σ image · target has an exactly zero gradient
        image, ctx = antialias(src, cam)
        assert np.all(antialias_backward(ctx, -2.0 * far) == 0)
        # what is left shrinks the square: velocities point inwards
        vel = -g_far
        assert np.all(np.einsum("ij,ij->i", vel[:, :2], src.vertices[:, :2]) < 0)
    touching = far.copy()
    touching[:, cols.max()] = True  # now adjacent: the gradient sees it
    assert not np.array_equal(silhouette_loss_and_gradient(src, cam, touching)[1], g_empty)


def _velocity_sum(cam, offset) -> np.ndarray:
    """Summed velocity of a centred square towards its silhouette translated by ``offset``."""
    target = rasterize(_square(centre=offset), cam).mask
    _, grad = silhouette_loss_and_gradient(_square(centre=(0.0, 0.0)), cam, target)
    return -grad.sum(axis=0)


@pytest.mark.parametrize("orthographic", [False, True])
@pytest.mark.parametrize("offset", [(0.06, 0.0), (-0.02, 0.0), (0.0, -0.05), (0.0, 0.1)])
def test_translated_target_pulls_along_the_offset(orthographic, offset):
    """Axis-aligned offsets: the net in-plane motion is along the offset.

    The square is centred so its two edges parallel to the offset sit
    symmetrically in the pixel grid; only the diagonal split breaks the
    symmetry (at the corners), so the perpendicular part is a few percent.
    """
    cam = Camera.look_at((0, 0, 3), resolution=64, orthographic=orthographic)
    total = _velocity_sum(cam, offset)
    d = np.array([*offset, 0.0]) / np.hypot(*offset)
    along = total @ d
    assert along > 0
    perp = total[:2] - along * d[:2]
    assert np.linalg.norm(perp) < 0.05 * along


@SETTINGS
@given(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.booleans())
def test_translated_target_any_direction(dx, dy, orthographic):
    """Any offset of at least a pixel: the motion has a positive component along it, and
    each axis on which the target moved by more than a pixel is followed in sign."""
    cam = Camera.look_at((0, 0, 3), resolution=64, orthographic=orthographic)
    pixel = 1.0 / (cam.focal / 3.0 if not orthographic else cam.focal)  # world size of a pixel
    off = np.array([dx, dy])
    assume(np.linalg.norm(off) >= pixel)
    total = _velocity_sum(cam, (dx, dy))
    assert total[:2] @ off > 0
    for k in range(2):
        if abs(off[k]) >= 1.2 * pixel:
            assert np.sign(total[k]) == np.sign(off[k])


# -- the strategy --------------------------------------------------------------------


def test_strategy_is_registered_and_returns_minus_the_gradient():
    from otsil.estimator import VelocityEstimator
    from otsil.strategies import Strategy

    assert STRATEGIES["diffrast"] is DiffRast
    # an estimator, not a transport strategy: no sample() that cannot sample
    assert isinstance(DiffRast(), VelocityEstimator) and not isinstance(DiffRast(), Strategy)
    assert not hasattr(DiffRast(), "sample")
    mesh, cam = random_mesh_view(3, res=40)
    target = rasterize(shapes.box((1.2, 0.9, 1.0)), cam).mask
    est = DiffRast().velocity(mesh, cam, Target.from_mask(target))
    value, grad = silhouette_loss_and_gradient(mesh, cam, target)
    assert np.array_equal(est.velocity, -grad)
    assert est.cost == value
    assert est.n_samples == antialias(mesh, cam)[1].n_pairs > 0
    assert est.n_targets == int(target.sum())
    assert est.transport is None and est.warm_start is None
    assert set(est.seconds) == {"sample", "transport", "lift"}
    est1 = DiffRast(loss="l1").velocity(mesh, cam, target)
    assert np.array_equal(est1.velocity, -silhouette_loss_and_gradient(mesh, cam, target, "l1")[1])


def test_morph_runs_with_diffrast():
    from otsil.morph import morph

    res = morph(
        shapes.sphere(2),
        shapes.box((1.6, 1.0, 1.0)),
        strategy="diffrast",
        integrator="adam",
        iterations=4,
        resolution=48,
        progress=False,
    )
    assert len(res.history) == 5
    assert all(r.n_samples > 0 for r in res.history[1:])
    assert res.iou[-1] > res.iou[0]


# -- errors ------------------------------------------------------------------------------


def test_bad_input_raises():
    mesh, cam = random_mesh_view(1, res=16)
    with pytest.raises(ValueError, match="shape"):
        silhouette_loss_and_gradient(mesh, cam, np.zeros((16, 17), bool))
    with pytest.raises(ValueError, match="binary"):
        silhouette_loss_and_gradient(mesh, cam, np.full((16, 16), 0.5))
    with pytest.raises(ValueError, match="loss"):
        silhouette_loss_and_gradient(mesh, cam, np.zeros((16, 16), bool), loss="l3")
    with pytest.raises(ValueError, match="loss"):
        DiffRast(loss="huber")
    with pytest.raises(ValueError, match="color"):
        antialias(mesh, cam, color=np.zeros((15, 16)))
    with pytest.raises(ValueError, match="opposite"):
        antialias(mesh, cam, opposite=np.zeros((2, 3), int))
    _, ctx = antialias(mesh, cam)
    with pytest.raises(ValueError, match="grad_image"):
        antialias_backward(ctx, np.zeros((16, 15)))
    with pytest.raises(ValueError, match="target mask"):
        DiffRast().velocity(mesh, cam, (np.zeros((3, 2)), np.full(3, 1 / 3)))
    with pytest.raises(TypeError, match="transport options"):
        DiffRast().velocity(mesh, cam, np.zeros((16, 16), bool), epsilon=0.1)
    with pytest.raises(TypeError, match="Mesh"):
        antialias(mesh.vertices, cam)
