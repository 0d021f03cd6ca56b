"""Structural mesh measures and silhouette jaggedness, against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from otsil import shapes
from otsil.mesh import Mesh
from otsil.quality import (
    _unit_cube,
    collapsed_share,
    count_self_intersections,
    edge_length_ratios,
    intersecting_pairs,
    is_closed,
    mesh_quality,
    signed_volume,
    silhouette_jaggedness,
)

# ----------------------------------------------------------------------------- an independent test


def _segment_hits_triangle(p, q, a, b, c) -> bool:
    """Möller–Trumbore: does pq meet triangle abc (solve p + t(q−p) = a + u(b−a) + v(c−a))."""
    d = q - p
    m = np.column_stack([-d, b - a, c - a])
    if abs(np.linalg.det(m)) < 1e-14:
        return False  # parallel: never happens for the generic inputs used here
    t, u, v = np.linalg.solve(m, p - a)
    return 0 <= t <= 1 and u >= 0 and v >= 0 and u + v <= 1


def _brute_force_pairs(vertices, faces) -> set[tuple[int, int]]:
    out = set()
    for i in range(len(faces)):
        for j in range(i + 1, len(faces)):
            if set(faces[i]) & set(faces[j]):
                continue
            t, u = vertices[faces[i]], vertices[faces[j]]
            if any(
                _segment_hits_triangle(x[k], x[(k + 1) % 3], *y)
                for x, y in ((t, u), (u, t))
                for k in range(3)
            ):
                out.add((i, j))
    return out


# ----------------------------------------------------------------------------- volume


def test_unit_cube_volume_is_one_from_any_origin_and_flips_with_orientation():
    v, f = _unit_cube()
    assert is_closed(f)
    assert signed_volume(v, f) == pytest.approx(1.0, abs=1e-12)
    assert signed_volume(v + [3.0, -2.0, 7.5], f) == pytest.approx(1.0, abs=1e-12)
    assert signed_volume(v, f, origin=[10, 10, 10]) == pytest.approx(1.0, abs=1e-12)
    assert signed_volume(v, f[:, ::-1]) == pytest.approx(-1.0, abs=1e-12)
    assert signed_volume(v * [2, 3, 0.5], f) == pytest.approx(3.0, abs=1e-12)


@pytest.mark.parametrize("level", [1, 3, 5])
def test_icosphere_volume_matches_its_convex_hull_and_tends_to_the_ball(level):
    m = shapes.sphere(level)
    vol = signed_volume(m.vertices, m.faces)
    assert vol == pytest.approx(ConvexHull(m.vertices).volume, rel=1e-10)
    r = np.linalg.norm(m.vertices, axis=1).mean()
    ball = 4 / 3 * np.pi * r**3
    assert vol < ball  # inscribed polyhedron
    if level == 5:
        assert vol == pytest.approx(ball, rel=2e-3)


def test_open_mesh_is_reported_open():
    v, f = _unit_cube()
    assert not is_closed(f[:-2])


# ----------------------------------------------------------------------------- intersections


def test_hand_built_crossing_triangles():
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [-1, 3, 0.2]])
    f = np.array([[0, 1, 2], [3, 4, 5]])
    assert intersecting_pairs(v, f).tolist() == [[0, 1]]
    lifted = v.copy()
    lifted[3:, 2] += 1.5  # the second triangle now lies entirely above the first's plane
    assert len(intersecting_pairs(lifted, f)) == 0
    beside = v.copy()
    beside[3:, 0] += 5.0  # crosses the plane, outside the first triangle
    assert len(intersecting_pairs(beside, f)) == 0


def test_faces_sharing_a_vertex_are_not_counted():
    # The second triangle crosses the first but shares its vertex 0.
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1]], float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    assert len(intersecting_pairs(v, f)) == 0


@pytest.mark.parametrize("level", [2, 4])
def test_icosphere_has_no_self_intersections(level):
    assert count_self_intersections(shapes.sphere(level)) == 0


def test_vertex_pushed_through_the_sphere_matches_brute_force():
    m = shapes.sphere(2)
    v = m.vertices.copy()
    k = 7
    v[k] = -1.6 * v[k]  # through the centre and out of the far side
    pairs = intersecting_pairs(v, m.faces)
    assert len(pairs) > 0
    fan = np.flatnonzero(np.any(m.faces == k, axis=1))
    assert np.all(np.isin(pairs, fan).any(axis=1))  # only the moved fan can cross anything
    assert {tuple(p) for p in pairs.tolist()} == _brute_force_pairs(v, m.faces)
    q = mesh_quality(m, m.with_vertices(v))
    assert q.self_intersections == len(pairs) and q.start_self_intersections == 0


@settings(deadline=None, max_examples=15)
@given(st.integers(0, 10_000), st.integers(5, 40), st.floats(0.1, 0.6))
def test_random_triangle_soup_matches_brute_force(seed, n, size):
    rng = np.random.default_rng(seed)
    centres = rng.random((n, 1, 3))
    v = (centres + size * (rng.random((n, 3, 3)) - 0.5)).reshape(-1, 3)
    f = np.arange(3 * n).reshape(n, 3)
    got = {tuple(p) for p in intersecting_pairs(v, f).tolist()}
    assert got == _brute_force_pairs(v, f)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="vertices must be"):
        intersecting_pairs(np.zeros((4, 2)), np.array([[0, 1, 2]]))


# ----------------------------------------------------------------------------- relative measures


def _heron(v, f):
    a = np.linalg.norm(v[f[:, 1]] - v[f[:, 2]], axis=1)
    b = np.linalg.norm(v[f[:, 2]] - v[f[:, 0]], axis=1)
    c = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
    s = (a + b + c) / 2
    return np.sqrt(np.clip(s * (s - a) * (s - b) * (s - c), 0, None))


@settings(deadline=None, max_examples=10)
@given(st.integers(0, 10_000))
def test_collapsed_share_and_edge_ratios_match_direct_computation(seed):
    rng = np.random.default_rng(seed)
    m = shapes.sphere(2)
    final = m.vertices * rng.uniform(0.05, 1.5, size=(len(m.vertices), 1))
    fm = m.with_vertices(final)
    expected = np.mean(_heron(final, m.faces) < 0.1 * _heron(m.vertices, m.faces))
    assert collapsed_share(m, fm) == pytest.approx(expected, abs=1e-12)
    lengths = {}
    for face in m.faces:
        for a, b in ((face[0], face[1]), (face[1], face[2]), (face[2], face[0])):
            key = (min(a, b), max(a, b))
            lengths[key] = np.linalg.norm(final[a] - final[b]) / np.linalg.norm(
                m.vertices[a] - m.vertices[b]
            )
    ratios = np.array(list(lengths.values()))
    np.testing.assert_allclose(np.sort(edge_length_ratios(m, fm)), np.sort(ratios), rtol=1e-12)
    q = mesh_quality(m, fm)
    assert q.edge_ratio_p5 == pytest.approx(np.percentile(ratios, 5), rel=1e-12)
    assert q.edge_ratio_p95 == pytest.approx(np.percentile(ratios, 95), rel=1e-12)


def test_volume_ratio_of_an_anisotropic_scaling():
    m = shapes.sphere(3)
    q = mesh_quality(m, m.with_vertices(m.vertices * [0.5, 2.0, 0.25]))
    assert q.volume_ratio == pytest.approx(0.25, rel=1e-10)
    assert q.closed


def test_mesh_quality_refuses_different_faces():
    m = shapes.sphere(1)
    other = Mesh(m.vertices, m.faces[:, [1, 0, 2]])
    with pytest.raises(ValueError, match="share their faces"):
        mesh_quality(m, other)


# ----------------------------------------------------------------------------- jaggedness


def _disc(n=256, r=80.0, noise=0.0, seed=0):
    yy, xx = np.mgrid[:n, :n] + 0.5
    theta = np.arctan2(yy - n / 2, xx - n / 2)
    rng = np.random.default_rng(seed)
    # Radial noise with many lobes: a jagged outline around the same disc.
    lobes = sum(rng.normal() * np.sin(k * theta + rng.uniform(0, 2 * np.pi)) for k in range(20, 60))
    radius = r + noise * lobes / np.sqrt(40)
    return np.hypot(xx - n / 2, yy - n / 2) < radius


def _staircase_excess() -> float:
    """Mean excess length of marching squares on a digitised straight line, over directions.

    A line of slope s in [0, 1] crosses a pixel column in one axis step (1 − s of the time)
    or one 45° cut (s of the time, length √2): length (1 − s) + s√2 against √(1 + s²).
    """
    theta = np.linspace(0, np.pi / 4, 100_001)
    s = np.tan(theta)
    return float(np.mean(((1 - s) + s * np.sqrt(2)) / np.sqrt(1 + s * s)) - 1)


def test_clean_disc_jaggedness_is_the_staircase_excess():
    assert silhouette_jaggedness(_disc(r=100)) == pytest.approx(_staircase_excess(), abs=5e-3)


def test_noisy_disc_is_more_jagged_than_a_clean_disc():
    clean = silhouette_jaggedness(_disc())
    noisy = silhouette_jaggedness(_disc(noise=3.0))
    assert noisy > clean + 0.1


def test_jaggedness_grows_with_the_noise():
    values = [silhouette_jaggedness(_disc(noise=s)) for s in (0.0, 1.0, 2.0, 4.0)]
    assert np.all(np.diff(values) > 0)


def test_jaggedness_of_a_clean_outline_hardly_depends_on_size():
    assert silhouette_jaggedness(_disc(r=40)) == pytest.approx(
        silhouette_jaggedness(_disc(r=100)), abs=0.02
    )


def test_jaggedness_input_checks():
    assert np.isnan(silhouette_jaggedness(np.zeros((8, 8), bool)))
    with pytest.raises(ValueError, match="sigma"):
        silhouette_jaggedness(_disc(), sigma=0)
    with pytest.raises(ValueError, match="not binary"):
        silhouette_jaggedness(np.full((4, 4), 0.5))
