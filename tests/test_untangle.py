"""Catching a mesh turned inside out or crossing itself, and rebuilding it."""

from __future__ import annotations

import numpy as np
import pytest

from otsil import shapes
from otsil.mesh import Mesh
from otsil.quality import count_self_intersections, is_closed, signed_volume
from otsil.untangle import enclosed_volume, misfolded_volume, rebuild, tangled, winding_grid


def _pushed_through(k: float):
    """A unit sphere whose cap z > 0.2 is mapped to 0.2 + k (z − 0.2).

    k = −1.2 folds the cap into a dent that stays inside the sphere (embedded,
    no crossing); k = −2 pushes it out through the far side, so the cap's layer
    crosses the back of the sphere and a pocket of space is wrapped inside out.
    """
    m = shapes.sphere(3)
    v = m.vertices.copy()
    cap = v[:, 2] > 0.2
    v[cap, 2] = 0.2 + k * (v[cap, 2] - 0.2)
    return m.with_vertices(v)


def test_winding_grid_counts_the_ball():
    # independent reference: the volume of the polyhedron inscribed in the unit sphere
    m = shapes.sphere(3)
    g = winding_grid(m, 0.05)
    assert abs(enclosed_volume(g) - signed_volume(m.vertices, m.faces)) < 0.02 * 4.19
    assert np.abs(g.values).max() < 1.01 and g.values.min() > -0.01


def test_a_clean_or_dented_surface_is_not_tangled():
    assert not tangled(shapes.sphere(3), 0.05)
    dented = _pushed_through(-1.2)
    assert count_self_intersections(dented) == 0  # the premise: embedded
    assert not tangled(dented, 0.05)


def test_a_surface_pushed_through_itself_is_caught():
    t = _pushed_through(-2.0)
    assert count_self_intersections(t) > 0  # the premise: it crosses itself
    assert tangled(t, 0.05)
    assert misfolded_volume(winding_grid(shapes.sphere(3), 0.05)) == 0.0


def test_a_fold_wrapping_space_twice_is_caught():
    # two unit balls' surfaces in one mesh, overlapping: the lens between them has w = 2
    a = shapes.sphere(3)
    b = a.with_vertices(a.vertices + [1.0, 0, 0])
    both = Mesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + a.n_vertices]))
    g = winding_grid(both, 0.05)
    # independent reference: the lens of two unit balls 1 apart has volume 5π/12
    assert misfolded_volume(g) == pytest.approx(5 * np.pi / 12, rel=0.1)
    assert tangled(both, 0.05)


def test_a_surface_inside_out_is_caught():
    m = shapes.sphere(3)
    assert tangled(Mesh(m.vertices, m.faces[:, ::-1]), 0.05)


@pytest.mark.parametrize("k", [-2.0, -3.0])
def test_rebuild_gives_a_clean_outward_surface_of_the_largest_enclosed_region(k):
    t = _pushed_through(k)
    g = winding_grid(t, 0.04)
    # the premise: the cap's pocket, wrapped inside out (w = -1), and what is left of the ball
    # (w = 1) are apart; the rebuild keeps the larger (the pocket for k = -2 and -3)
    pocket = np.count_nonzero(g.values < -0.5) * g.cell_volume
    assert pocket > np.count_nonzero(g.values > 0.5) * g.cell_volume
    r = rebuild(t, 0.04)
    assert is_closed(r.faces)
    assert count_self_intersections(r) == 0
    vol = signed_volume(r.vertices, r.faces)
    assert vol > 0  # outward, although the pocket counts negatively in the input's signed volume
    assert abs(vol - pocket) < 0.05 * pocket
    assert not tangled(r, 0.04)


def test_rebuild_within_an_occupancy_cuts_the_region():
    # half space x < 0.3, its outline spread over a cell like hull_occupancy's
    step = 0.04
    r = rebuild(shapes.sphere(3), step,
                occupancy=lambda p: np.clip(0.5 + (0.3 - p[:, 0]) / step, 0, 1))  # fmt: skip
    assert r.vertices[:, 0].max() < 0.3 + 0.5 * step
    # independent reference: the unit ball's cap beyond x = 0.3 has volume π h² (3 − h) / 3, h = 0.7
    h = 0.7
    expected = 4 * np.pi / 3 - np.pi * h**2 * (3 - h) / 3
    assert abs(signed_volume(r.vertices, r.faces) - expected) < 0.04 * expected


def test_rebuild_keeps_the_largest_part_and_refuses_nothing_enclosed():
    a = shapes.sphere(2)
    b = a.with_vertices(a.vertices * 0.3 + [3.0, 0, 0])
    both = Mesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + a.n_vertices]))
    r = rebuild(both, 0.05)
    assert r.vertices[:, 0].max() < 1.1  # the small ball is gone
    with pytest.raises(ValueError, match="smaller step"):
        rebuild(a.with_vertices(a.vertices * 0.01), 0.5)
    with pytest.raises(ValueError, match="step"):
        winding_grid(a, 0.0)


def test_a_winding_grid_over_a_larger_box_is_zero_beyond_the_mesh():
    m = shapes.sphere(2)
    plain = winding_grid(m, 0.1)
    wide = winding_grid(m, 0.1, bounds=(np.array([-3.0, -1.5, -1.5]), np.array([1.5, 1.5, 2.5])))
    assert np.all(wide.origin <= plain.origin) and wide.origin[0] == -3.0
    assert wide.values.shape[0] > plain.values.shape[0] + 10
    # the cells the plain grid covers hold the same w (the grids share the step, not the origin)
    offset = np.rint((plain.origin - wide.origin) / 0.1).astype(int)
    assert np.allclose((plain.origin - wide.origin) / 0.1, offset)  # the premise: aligned cells
    x, y, z = offset
    nx, ny, nz = plain.values.shape
    np.testing.assert_allclose(
        wide.values[x : x + nx, y : y + ny, z : z + nz], plain.values, atol=1e-9
    )
    # outside the mesh's box there is nothing enclosed
    assert enclosed_volume(wide) == pytest.approx(enclosed_volume(plain))
    assert np.abs(wide.values[:5]).max() == 0.0
