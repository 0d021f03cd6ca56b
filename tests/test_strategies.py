"""Sampling strategies and lifting operators (paper Eq. 9–14)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from otsil.camera import Camera
from otsil.mesh import Mesh
from otsil.ot import transport
from otsil.raster import rasterize
from otsil.strategies import (
    STRATEGIES,
    Centroids,
    Pixels,
    PixelsW1,
    PixelsW2,
    Vertices,
    image_velocity,
    make_strategy,
    vertex_velocity,
)


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def random_mesh(rng, subdivisions=1, jitter=0.05):
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = s.vertices @ random_rotation(rng).T
    v = v * rng.uniform(0.6, 1.0, size=3) + rng.normal(scale=jitter, size=v.shape)
    return Mesh(v, s.faces)


def random_camera(rng, resolution=64, orthographic=False):
    d = rng.normal(size=3)
    eye = 4.0 * d / np.linalg.norm(d)
    up = rng.normal(size=3)
    return Camera.look_at(
        eye,
        target=rng.normal(scale=0.1, size=3),
        up=up,
        fov=35,
        resolution=resolution,
        orthographic=orthographic,
    )


def generic_target(rng, camera, m=17):
    w, h = camera.resolution
    y = rng.uniform([0.3 * w, 0.3 * h], [0.7 * w, 0.7 * h], size=(m, 2))
    b = rng.uniform(0.5, 1.5, size=m)
    return y, b / b.sum()


def exact_cost(strategy, mesh, camera, target):
    s = strategy.sample(mesh, camera)
    return transport(s.positions, s.masses, *target, p=s.p, solver="exact").cost


@pytest.mark.parametrize("cls", [Vertices, Centroids])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_transpose_lift_is_the_gradient_of_the_exact_cost(cls, seed):
    rng = np.random.default_rng(seed)
    mesh = random_mesh(rng, subdivisions=0)
    camera = random_camera(rng)
    target = generic_target(rng, camera)
    strategy = cls(lift="transpose")
    s = strategy.sample(mesh, camera)
    res = transport(s.positions, s.masses, *target, p=2, solver="exact")
    lifted = (s.lift @ res.gradient.ravel()).reshape(-1, 3)

    h = 1e-6
    fd = np.zeros_like(mesh.vertices)
    for i in range(mesh.n_vertices):
        for k in range(3):
            vp = mesh.vertices.copy()
            vm = mesh.vertices.copy()
            vp[i, k] += h
            vm[i, k] -= h
            fd[i, k] = (
                exact_cost(strategy, mesh.with_vertices(vp), camera, target)
                - exact_cost(strategy, mesh.with_vertices(vm), camera, target)
            ) / (2 * h)
    np.testing.assert_allclose(lifted, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def _moved_projection(mesh, camera, velocity, h):
    before, _ = camera.project(mesh.vertices)
    after, _ = camera.project(mesh.vertices + h * velocity)
    return (after - before) / h


# the mean pooling of "pixels-w1" reproduces uniform motions; "pixels" (sum pooling) does not
@pytest.mark.parametrize("name", ["vertices", "centroids", "pixels-w1"])
def test_uniform_translation_lifts_to_that_translation_orthographic(name):
    rng = np.random.default_rng(3)
    mesh = random_mesh(rng, subdivisions=2, jitter=0.0)
    camera = random_camera(rng, resolution=96, orthographic=True)
    strategy = make_strategy(name)
    s = strategy.sample(mesh, camera)
    t = np.array([2.5, -1.25])
    vel = (s.lift @ np.tile(t, s.n)).reshape(-1, 3)
    moved = np.linalg.norm(vel, axis=1) > 0
    assert moved.mean() > 0.4
    np.testing.assert_allclose(
        _moved_projection(mesh, camera, vel, 1e-3)[moved], t[None].repeat(moved.sum(), 0), atol=1e-8
    )


@pytest.mark.parametrize("name", ["vertices", "centroids", "pixels-w1"])
def test_uniform_translation_lifts_to_that_translation_perspective(name):
    rng = np.random.default_rng(4)
    mesh = random_mesh(rng, subdivisions=3, jitter=0.0)
    camera = random_camera(rng, resolution=128)
    s = make_strategy(name).sample(mesh, camera)
    t = np.array([-1.0, 2.0])
    vel = (s.lift @ np.tile(t, s.n)).reshape(-1, 3)
    moved = np.linalg.norm(vel, axis=1) > 0
    got = _moved_projection(mesh, camera, vel, 1e-4)[moved]
    # first order: exact at the vertex itself, within the variation of J over a face otherwise
    tol = 1e-6 if name == "vertices" else 0.05
    assert np.abs(got - t).max() <= tol * np.linalg.norm(t)


@settings(max_examples=20, deadline=None)
@given(
    name=st.sampled_from(["vertices", "centroids", "pixels", "pixels-w1"]),
    lift=st.sampled_from(["pinv", "transpose"]),
    seed=st.integers(0, 2**31 - 1),
    alpha=st.floats(-3, 3),
    beta=st.floats(-3, 3),
)
def test_lift_is_linear_and_zero_preserving(name, lift, seed, alpha, beta):
    rng = np.random.default_rng(seed)
    mesh = random_mesh(rng, subdivisions=1)
    camera = random_camera(rng, resolution=48)
    s = make_strategy(name, lift=lift).sample(mesh, camera)
    u, w = rng.normal(size=(2, 2 * s.n))
    assert np.all(s.lift @ np.zeros(2 * s.n) == 0)
    np.testing.assert_allclose(
        s.lift @ (alpha * u + beta * w),
        alpha * (s.lift @ u) + beta * (s.lift @ w),
        atol=1e-9 * (1 + np.abs(s.lift @ u).max() + np.abs(s.lift @ w).max()),
    )


def _adjoint_by_hand(name, lift, mesh, camera, w):
    """Lᵀ w from per-sample Jacobians, written independently of the strategies."""
    w = w.reshape(-1, 3)
    if name == "vertices":
        jac = camera.jacobian(mesh.vertices)
        out = []
        for i, j in enumerate(jac):
            m = j if lift == "transpose" else np.linalg.pinv(j).T
            out.append(m @ w[i])
        return np.concatenate(out)
    faces = mesh.faces
    cents = mesh.vertices[faces].mean(axis=1)
    jac = camera.jacobian(cents)
    valence = np.zeros(mesh.n_vertices)
    for f in faces:
        for v in f:
            valence[v] += 1
    out = []
    for fi, f in enumerate(faces):
        if lift == "transpose":
            acc = sum(w[v] for v in f) / 3.0
            out.append(jac[fi] @ acc)
        else:
            acc = sum(w[v] / valence[v] for v in f)
            out.append(np.linalg.pinv(jac[fi]).T @ acc)
    return np.concatenate(out)


@pytest.mark.parametrize("name", ["vertices", "centroids"])
@pytest.mark.parametrize("lift", ["pinv", "transpose"])
def test_adjoint_consistency(name, lift):
    rng = np.random.default_rng(5)
    mesh = random_mesh(rng, subdivisions=1)
    camera = random_camera(rng)
    s = make_strategy(name, lift=lift).sample(mesh, camera)
    u = rng.normal(size=2 * s.n)
    w = rng.normal(size=3 * mesh.n_vertices)
    lt_w = _adjoint_by_hand(name, lift, mesh, camera, w)
    np.testing.assert_allclose(np.dot(s.lift @ u, w), np.dot(u, lt_w), rtol=1e-10)
    np.testing.assert_allclose(s.lift.T @ w, lt_w, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", ["vertices", "centroids"])
@pytest.mark.parametrize("lift", ["pinv", "transpose"])
def test_point_lift_matches_its_matrix_by_hand(name, lift):
    """The compiled lift applied to every unit vector gives the matrix assembled by hand
    (each row of 𝔏 is the adjoint by hand of a unit vertex vector)."""
    rng = np.random.default_rng(11)
    mesh = random_mesh(rng, subdivisions=1)
    camera = random_camera(rng)
    s = make_strategy(name, lift=lift).sample(mesh, camera)
    n_rows = 3 * mesh.n_vertices
    by_hand = np.stack([_adjoint_by_hand(name, lift, mesh, camera, e) for e in np.eye(n_rows)])
    got = np.column_stack([s.lift @ e for e in np.eye(2 * s.n)])
    scale = np.abs(by_hand).max()
    np.testing.assert_allclose(got, by_hand, rtol=0, atol=1e-12 * scale)
    assert np.count_nonzero(np.abs(by_hand) > 1e-9 * scale) > n_rows  # not a trivial matrix


def two_layer_mesh():
    """Two parallel squares, each of two triangles, one behind the other."""
    quad = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
    v = np.concatenate([quad + [0.013, 0.007, 0.3], quad + [-0.021, 0.011, -0.3]])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    return Mesh(v, f)


def _inside(tri, pt):
    a, b, c = tri

    def cross(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    d = [cross(a, b, pt), cross(b, c, pt), cross(c, a, pt)]
    return all(x > 0 for x in d) or all(x < 0 for x in d)


@pytest.mark.parametrize("cls", [Pixels, PixelsW1])
def test_pixel_lift_reaches_every_face_in_the_visual_cone(cls):
    mesh = two_layer_mesh()
    camera = Camera.look_at((0, 0, 3), fov=40, resolution=24)
    s = cls(resolution=None).sample(mesh, camera)
    uv, depth = camera.project(mesh.vertices)
    rng = np.random.default_rng(0)
    layers = []
    for i in rng.choice(s.n, size=24, replace=False):
        e = np.zeros(2 * s.n)
        e[2 * i] = 1.0
        vel = (s.lift @ e).reshape(-1, 3)
        hit_vertices = set(np.flatnonzero(np.linalg.norm(vel, axis=1) > 0))
        faces_in_cone = [f for f in mesh.faces if _inside(uv[f], s.positions[i])]
        layers.append(len(faces_in_cone))
        assert hit_vertices == set(np.concatenate(faces_in_cone).tolist())
    assert max(layers) == 2  # where the layers overlap, front and back both receive it


def test_pixel_vertex_velocity_is_mean_of_adjacent_face_velocities():
    mesh = two_layer_mesh()
    camera = Camera.look_at((0.1, 0.2, 3), fov=40, resolution=20)
    strategy = PixelsW1(resolution=None)  # the paper's face means
    s = strategy.sample(mesh, camera)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(s.n, 2))
    uv, depth = camera.project(mesh.vertices)
    # independent: per face, mean over covered pixels of J⁺ at the face point there
    face_vel = {}
    for fi, f in enumerate(mesh.faces):
        acc = []
        for i in range(s.n):
            if _inside(uv[f], s.positions[i]):
                # the point of face fi under pixel i: intersect the pixel ray with the face plane
                a, b, c = mesh.vertices[f]
                n = np.cross(b - a, c - a)
                far = camera.unproject(s.positions[i][None], np.array([1.0]))[0]
                ray = far - camera.eye
                point = camera.eye + ray * np.dot(a - camera.eye, n) / np.dot(ray, n)
                acc.append(np.linalg.pinv(camera.jacobian(point[None])[0]) @ u[i])
        if acc:
            face_vel[fi] = np.mean(acc, axis=0)
    expected = np.zeros((mesh.n_vertices, 3))
    for v in range(mesh.n_vertices):
        adj = [fi for fi, f in enumerate(mesh.faces) if v in f and fi in face_vel]
        if adj:
            expected[v] = np.mean([face_vel[fi] for fi in adj], axis=0)
    got = (s.lift @ u.ravel()).reshape(-1, 3)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("average", ["all", "sum"])
@pytest.mark.parametrize("lift", ["pinv", "transpose"])
def test_pixel_lift_adjoint_is_its_transpose_by_hand(average, lift):
    """The pixel lift's adjoint against the adjoint assembled from its columns (every unit
    sample vector through the forward operator), and each column against Eq. 10 by hand:
    face ``f``'s corners receive ``J(p)ᵀ (J Jᵀ)⁻¹ u`` (or ``J(p)ᵀ u``) at its point ``p``
    under the pixel, weighted by the face's pooling and divided by the corner's count."""
    rng = np.random.default_rng(3)
    mesh = random_mesh(rng, subdivisions=1)
    camera = random_camera(rng, resolution=40)
    strategy = Pixels(resolution=None, average=average, lift=lift)
    s = strategy.sample(mesh, camera)
    frags = s.fragments
    full = np.column_stack([s.lift @ e for e in np.eye(2 * s.n)])
    w = rng.normal(size=3 * mesh.n_vertices)
    np.testing.assert_allclose(s.lift.T @ w, full.T @ w, rtol=1e-9, atol=1e-12)
    count = np.bincount(frags.face, minlength=mesh.n_faces)
    faces = mesh.faces if average == "sum" else mesh.faces[count > 0]
    n_cov = np.bincount(faces.ravel(), minlength=mesh.n_vertices)
    i = int(np.argmax(np.bincount(frags.sample)))  # a sample with several fragments
    for comp in range(2):
        expected = np.zeros((mesh.n_vertices, 3))
        for k in np.flatnonzero(frags.sample == i):
            jac = frags.blocks[k]
            back = np.linalg.pinv(jac) if lift == "pinv" else jac.T
            weight = 1.0 if average == "sum" else 1.0 / count[frags.face[k]]
            for v in mesh.faces[frags.face[k]]:
                expected[v] += weight / n_cov[v] * back[:, comp]
        np.testing.assert_allclose(full[:, 2 * i + comp], expected.ravel(), atol=1e-12)
    assert np.count_nonzero(full[:, 2 * i]) >= 9  # the sample reaches several faces


def test_registry_and_bad_names():
    assert {"pixels", "vertices", "centroids"} <= set(STRATEGIES)
    assert make_strategy("vertices").p == 2
    px = make_strategy("pixels")  # otsil's default: W2, face sums
    assert type(px) is Pixels and (px.p, px.average, px.plan) == (2, "sum", "solver")
    w1 = make_strategy("pixels-w1")  # the paper's: W1, face means
    assert type(w1) is PixelsW1 and (w1.p, w1.average, w1.plan) == (1, "all", "solver")
    w2 = make_strategy("pixels-w2")  # the alias under which W2 was introduced
    assert type(w2) is PixelsW2 and (w2.p, w2.average, w2.plan) == (2, "sum", "solver")
    assert PixelsW1(plan="relay").plan == "relay"
    with pytest.raises(ValueError, match="unknown strategy"):
        make_strategy("voxels")
    with pytest.raises(ValueError, match="lift must be"):
        Vertices(lift="inverse")


def test_image_velocity_is_the_barycentric_displacement_for_p2():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(6, 2)) * 5
    y = rng.normal(size=(9, 2)) * 5 + 3
    a = np.full(6, 1 / 6)
    res = transport(x, a, y, None, p=2, solver="exact")
    np.testing.assert_allclose(image_velocity(res.gradient, a, 2, "pinv"), res.barycenter - x)


def test_mesh_outside_the_view():
    rng = np.random.default_rng(6)
    mesh = random_mesh(rng, subdivisions=1)
    camera = Camera.look_at((30, 0, 3), target=(30, 0, 0), fov=30, resolution=32)
    target = np.zeros((32, 32), bool)
    target[10:20, 12:22] = True
    with pytest.raises(ValueError, match="silhouette is empty"):
        Pixels().sample(mesh, camera)
    est = vertex_velocity(mesh, camera, target, "vertices")  # OT pulls it in from anywhere
    assert np.all(np.isfinite(est.velocity)) and np.abs(est.velocity).max() > 0
    behind = Camera.look_at((0, 0, 0.2), target=(0, 0, -1), fov=30, resolution=32)
    with pytest.raises(ValueError, match="behind the camera"):
        vertex_velocity(mesh, behind, target, "centroids")


def test_pixels_at_a_coarser_grid_land_on_pooled_target_cells():
    rng = np.random.default_rng(7)
    mesh = random_mesh(rng, subdivisions=2)
    camera = Camera.default(128)
    coarse = Pixels(resolution=32)
    s = coarse.sample(mesh, camera)
    # pixel centres of the 32² render, in the 128² camera's units: (j + 0.5) * 4 exactly
    assert np.all(np.isin(s.positions % 4, [2.0]))
    render = rasterize(mesh, camera.with_resolution(32)).mask
    i, j = np.nonzero(render)
    np.testing.assert_array_equal(s.positions, np.column_stack([j + 0.5, i + 0.5]) * 4)
    # the target is pooled to 4x4 cells before transport: a full-cell target is matched exactly
    target = np.kron(render, np.ones((4, 4), bool))
    est = coarse.velocity(mesh, camera, target, solver="exact")
    assert est.n_targets == render.sum()
    assert est.cost == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(est.velocity, 0.0, atol=1e-12)


def _face_point(mesh, camera, f, pixel):
    """The point of face f under a pixel centre: the pixel ray meets the face's plane."""
    a, b, c = mesh.vertices[f]
    n = np.cross(b - a, c - a)
    far = camera.unproject(pixel[None], np.array([1.0]))[0]
    ray = far - camera.eye
    return camera.eye + ray * np.dot(a - camera.eye, n) / np.dot(ray, n)


def test_pixel_moving_average_ignores_stationary_pixels():
    mesh = two_layer_mesh()
    camera = Camera.look_at((0.1, 0.2, 3), fov=40, resolution=20)
    strategy = Pixels(resolution=None, average="moving")
    frags = strategy._fragments(mesh, camera)
    n = len(frags.positions)
    rng = np.random.default_rng(5)
    u = rng.normal(size=(n, 2))
    # stationary pixels: the left half of the image (zero velocity)
    u[frags.positions[:, 0] < 9.0] = 0.0
    moving = np.any(u != 0, axis=1)
    assert 0 < moving.sum() < n
    uv, _ = camera.project(mesh.vertices)
    # independent: per face, mean over covered *moving* pixels; vertices over such faces
    face_vel = {}
    for fi, f in enumerate(mesh.faces):
        acc = [
            np.linalg.pinv(
                camera.jacobian(_face_point(mesh, camera, f, frags.positions[i])[None])[0]
            )
            @ u[i]
            for i in range(n)
            if moving[i] and _inside(uv[f], frags.positions[i])
        ]
        if acc:
            face_vel[fi] = np.mean(acc, axis=0)
    expected = np.zeros((mesh.n_vertices, 3))
    for v in range(mesh.n_vertices):
        adj = [fi for fi, f in enumerate(mesh.faces) if v in f and fi in face_vel]
        if adj:
            expected[v] = np.mean([face_vel[fi] for fi in adj], axis=0)
    got = (strategy._lift(mesh, frags, "moving", moving) @ u.ravel()).reshape(-1, 3)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-12)
    # the paper's rule counts the stationary pixels too, so it moves the faces less
    paper = (strategy._lift(mesh, frags) @ u.ravel()).reshape(-1, 3)
    assert np.linalg.norm(paper) < np.linalg.norm(got)


def _strip(cols, width):
    """A one-row source 'silhouette' on a (1, width) grid, as the pixel strategy holds it."""
    from otsil.strategies import _PixelFragments

    cols = np.asarray(cols)
    sample_of_pixel = np.full(width, -1, dtype=np.int64)
    sample_of_pixel[cols] = np.arange(len(cols))
    positions = np.column_stack([cols + 0.5, np.full(len(cols), 0.5)])
    empty = np.zeros(0, np.int64)
    return _PixelFragments(
        positions, sample_of_pixel, (1, width), np.ones(2), empty, empty, np.zeros((0, 3, 2))
    )


@settings(max_examples=25, deadline=None)
@given(
    length=st.integers(1, 12),
    start=st.integers(0, 6),
    shift=st.integers(-15, 15).filter(lambda s: s != 0),
)
def test_relay_plan_is_the_monotone_plan_on_a_line(length, start, shift):
    """Shifted pixel runs: the relay velocity equals the 1D monotone (shift) plan's."""
    import ot

    from otsil.ot import transport_w1
    from otsil.strategies import _relay_gradient

    width = 40
    src = np.arange(length) + start + 15
    frags = _strip(src, width)
    x = frags.positions
    y = x + [shift, 0.0]
    a = np.full(length, 1.0 / length)
    res = transport_w1(x, a, y, a)
    got = _relay_gradient(frags, a, y, res.plan)
    # independent: POT's 1D monotone plan, gradient Σ_j P_ij sign(x_i − y_j)
    plan = ot.emd_1d(x[:, 0], y[:, 0], a, a, metric="euclidean")
    expected = np.zeros_like(x)
    expected[:, 0] = (plan * np.sign(x[:, 0][:, None] - y[:, 0][None])).sum(axis=1)
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # the solver's own plan keeps the overlap in place: only the excess moves
    moving = np.any(res.gradient != 0, axis=1)
    assert moving.sum() == min(length, abs(shift))


def test_relay_caps_the_relayed_mass_at_the_pixel_mass():
    from otsil.strategies import _relay_gradient

    # two segments of mass 1/4 each pass through pixel 1 and pixel 2: each relays 1/4
    frags = _strip([0, 1, 2, 3], 8)
    y = np.array([[4.5, 0.5], [5.5, 0.5]])
    a = np.full(4, 0.25)
    plan = np.array([[0.25, 0], [0, 0.25], [0, 0], [0, 0]])  # 0 → 4, 1 → 5; 2, 3 stay
    got = _relay_gradient(frags, a, y, plan)
    # flux: cell 0 carries 1/4, cells 1–3 carry 1/2; speed min(1, flux / a) along +x
    np.testing.assert_allclose(got, [[-0.25, 0]] * 4, atol=1e-15)
    half = _relay_gradient(frags, np.full(4, 0.5), y, plan)  # heavier pixels: not capped
    np.testing.assert_allclose(half[:, 0], [-0.25, -0.5, -0.5, -0.5], atol=1e-15)


def test_pixel_options_are_checked():
    with pytest.raises(ValueError, match="p must be 1 or 2"):
        Pixels(p=3)
    with pytest.raises(ValueError, match="plan must be"):
        Pixels(plan="nearest")
    with pytest.raises(ValueError, match="use it with p=1"):
        Pixels(plan="relay")  # the default is W2
    with pytest.raises(ValueError, match="use it with p=1"):
        PixelsW1(p=2, plan="relay")
    with pytest.raises(ValueError, match="average must be"):
        Pixels(average="some")


def test_pixel_sum_pooling_is_eq10_as_printed():
    """``average="sum"`` (default): face = Σ over its pixels, vertex = (1/|T|) Σ over its faces."""
    mesh = two_layer_mesh()
    camera = Camera.look_at((0.1, 0.2, 3), fov=40, resolution=20)
    strategy = Pixels(resolution=None)
    s = strategy.sample(mesh, camera)
    u = np.random.default_rng(8).normal(size=(s.n, 2))
    uv, _ = camera.project(mesh.vertices)
    face_vel = np.zeros((mesh.n_faces, 3))
    for fi, f in enumerate(mesh.faces):
        for i in range(s.n):
            if _inside(uv[f], s.positions[i]):
                point = _face_point(mesh, camera, f, s.positions[i])
                face_vel[fi] += np.linalg.pinv(camera.jacobian(point[None])[0]) @ u[i]
    expected = np.array(
        [
            np.mean([face_vel[fi] for fi, f in enumerate(mesh.faces) if v in f], axis=0)
            for v in range(mesh.n_vertices)
        ]
    )
    got = (s.lift @ u.ravel()).reshape(-1, 3)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-12)
    # and it is not the mean rule: faces covering several pixels weigh more
    mean = PixelsW1(resolution=None).sample(mesh, camera).lift @ u.ravel()
    assert not np.allclose(got, mean.reshape(-1, 3))


def test_pixels_p2_transports_the_same_samples_quadratically():
    rng = np.random.default_rng(9)
    mesh = random_mesh(rng, subdivisions=2)
    camera = Camera.default(32)
    target = np.zeros((32, 32), bool)
    target[9:20, 11:24] = True
    est = Pixels(resolution=None).velocity(mesh, camera, target, solver="exact")  # p=2 default
    s = est.samples
    assert s.p == 2 and est.transport.p == 2
    # independent: exact W2² between the same pixel centres and the target's
    i, j = np.nonzero(rasterize(mesh, camera).mask)
    x = np.column_stack([j + 0.5, i + 0.5])
    ti, tj = np.nonzero(target)
    ref = transport(x, None, np.column_stack([tj + 0.5, ti + 0.5]), None, p=2, solver="exact")
    assert est.cost == pytest.approx(ref.cost, rel=1e-9)
    # the lifted vectors are the barycentric displacements ŷ − x
    u = image_velocity(est.transport.gradient, s.masses, 2, "pinv")
    np.testing.assert_allclose(u, est.transport.barycenter - s.positions, atol=1e-9)


@pytest.mark.parametrize("cls", [Vertices, Centroids])
def test_point_strategies_bin_samples_and_stop_the_blur_only_for_the_auto_solver(cls, monkeypatch):
    import importlib

    ot_mod = importlib.import_module("otsil.ot")
    seen = []

    def spy(*args, **kwargs):
        seen.append((kwargs.get("solver"), kwargs.get("source_cell"), kwargs.get("relative_blur")))
        return real(*args, **kwargs)

    real = ot_mod.transport
    monkeypatch.setattr(ot_mod, "transport", spy)
    mesh = random_mesh(np.random.default_rng(0))
    cam = Camera.default(32)
    target = rasterize(mesh, cam).mask
    cls().velocity(mesh, cam, target, solver="auto")
    cls().velocity(mesh, cam, target, solver="auto", source_cell=0.0)
    cls(relative_blur=0.0).velocity(mesh, cam, target, solver="auto")
    cls(source_cell=1.0).velocity(mesh, cam, target, solver="exact")
    assert seen == [
        ("auto", 2.0, 0.05),
        ("auto", 0.0, 0.05),
        ("auto", 2.0, None),
        ("exact", None, None),
    ]
    with pytest.raises(ValueError, match="source_cell"):
        cls(source_cell=-1.0)
    with pytest.raises(ValueError, match="relative_blur"):
        cls(relative_blur=float("nan"))


def test_relay_groups_do_not_collide_above_two_to_the_nineteen_source_pixels():
    """Pixels i and i + 2**19 with ends in one cell stay two segments (a packed
    ``(i * 32 + level) << 40`` key merged them, moving only pixel i)."""
    import scipy.sparse as sp

    from otsil.strategies import _PixelFragments, _relay_gradient

    h, w = 513, 1024  # 525,312 source pixels > 2**19
    pix = np.arange(h * w)
    positions = np.column_stack([pix % w + 0.5, pix // w + 0.5])
    empty = np.zeros(0, np.int64)
    frags = _PixelFragments(positions, pix, (h, w), np.ones(2), empty, empty, np.zeros((0, 3, 2)))
    a = np.full(h * w, 1.0 / (h * w))
    y = np.array([[3000.5, 256.5]])  # outside the grid, equally far from both rows
    rows = np.array([0, 2**19])  # pixel (0, 0) and pixel (512, 0)
    plan = sp.coo_matrix((a[rows], (rows, [0, 0])), shape=(h * w, 1))
    got = _relay_gradient(frags, a, y, plan)
    for i in rows:  # each start pixel carries its own mass towards y: gradient −aᵢ · unit
        d = y[0] - positions[i]
        np.testing.assert_allclose(got[i], -a[i] * d / np.linalg.norm(d), rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(-2, 2), st.integers(0, 2)), max_size=30))
def test_group_rows_numbers_equal_rows_in_lexicographic_order(rows):
    from otsil.strategies import _group_rows

    cols = [np.array([r[k] for r in rows], dtype=np.int64) for k in range(3)]
    got = _group_rows(*cols)
    distinct = sorted(set(rows))  # independent: Python's tuple order
    assert got.tolist() == [distinct.index(r) for r in rows]


def test_registry_lists_every_estimator_and_a_new_strategy_is_one_class():
    from otsil.estimator import VelocityEstimator
    from otsil.strategies import Samples, Strategy, strategy_help

    assert {"vertices", "centroids", "pixels", "pixels-w1", "pixels-w2", "diffrast"} <= set(
        STRATEGIES
    )
    for name, cls in STRATEGIES.items():
        assert cls.name == name and cls.summary
        assert isinstance(make_strategy(name), VelocityEstimator)
        assert f"{name} ({cls.summary}" in strategy_help()

    class Origin(Strategy):  # one sample at the origin of the image, lifted to nothing
        name = "test-origin"
        summary = "a test strategy"

        def sample(self, mesh, camera):
            import scipy.sparse as sp

            lift = sp.csr_matrix((3 * mesh.n_vertices, 2))
            return Samples(np.zeros((1, 2)), np.ones(1), 2, lift, "pinv")

    try:
        assert STRATEGIES["test-origin"] is Origin
        assert "test-origin (a test strategy)" in strategy_help()
        mesh = random_mesh(np.random.default_rng(1))
        cam = Camera.default(16)
        est = make_strategy("test-origin").velocity(mesh, cam, rasterize(mesh, cam).mask)
        assert est.n_samples == 1 and np.all(est.velocity == 0) and est.cost > 0
        assert isinstance(make_strategy(Origin), Origin)
    finally:
        del STRATEGIES["test-origin"]


def test_a_subclass_that_keeps_its_parents_name_does_not_replace_it_in_the_registry():
    class Tweaked(Centroids):
        pass

    assert STRATEGIES["centroids"] is Centroids and Tweaked.name == "centroids"
