"""Catch a surface that has turned inside out or crossed itself, and rebuild it.

A morph moves vertices independently of the faces between them, so two
layers of a flattening surface can pass through each other and a part of it
can turn inside out. Both show in the generalized winding number w of the
surface (Jacobson et al. 2013): at a point of space it is the signed number
of times the surface wraps around the point, 1 inside and 0 outside a closed,
embedded, outward-oriented surface, and −1 in a pocket turned inside out
or 2 where two layers overlap. :func:`enclosed_volume` measures the region
the surface encloses whatever its orientation (``|w| > 1/2``) and
:func:`misfolded_volume` the part of it wrapped the wrong number of times;
:func:`tangled` says whether there is any; :func:`rebuild` replaces the mesh
by the outline of the enclosed region (its largest connected part, marching
cubes at the ½ level of ``|w|``, optionally cut by an allowed space such as a
visual hull): :func:`outline` of :func:`region_field`, which a caller may edit
in between (:func:`otsil.carving.cover_views` adds cells). The result is
closed, embedded and outward-oriented, but it is a new mesh (the vertices do
not correspond to the old ones) and its genus is that of the region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from otsil.mesh import Mesh

__all__ = [
    "WindingGrid",
    "winding_grid",
    "enclosed_volume",
    "misfolded_volume",
    "tangled",
    "region_field",
    "keep_largest",
    "cell_centres",
    "outline",
    "rebuild",
]


@dataclass(frozen=True, eq=False)
class WindingGrid:
    """The winding number of a surface sampled on a regular grid.

    Attributes
    ----------
    values : ndarray (X, Y, Z)
        w at the cell centres ``origin + step · (index + ½)``.
    origin : ndarray (3,)
    step : float
        Cell size in world units.
    """

    values: np.ndarray
    origin: np.ndarray
    step: float

    @property
    def cell_volume(self) -> float:
        return self.step**3


def winding_grid(mesh: Mesh, step: float, margin: int = 2, bounds=None) -> WindingGrid:
    """The generalized winding number of ``mesh`` at the centres of a grid of cell size ``step``.

    The grid covers the mesh's bounding box and ``margin`` cells more on
    every side, and with ``bounds`` (a pair of corners (3,), (3,)) that box
    too; libigl's fast winding number (a tree of dipole expansions)
    evaluates it within the first box, and outside it w is taken as 0 (the
    surface encloses nothing there).
    """
    import igl

    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number, got {step!r}")
    near = mesh.vertices.min(axis=0) - margin * step, mesh.vertices.max(axis=0) + margin * step
    lo, hi = near
    if bounds is not None:
        lo, hi = np.minimum(lo, bounds[0]), np.maximum(hi, bounds[1])
    shape = np.ceil((hi - lo) / step).astype(int)
    axes = [lo[k] + step * (np.arange(shape[k]) + 0.5) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.all((grid >= near[0]) & (grid <= near[1]), axis=1)
    w = np.zeros(len(grid))
    w[inside] = igl.fast_winding_number(
        np.ascontiguousarray(mesh.vertices, dtype=np.float64),
        np.ascontiguousarray(mesh.faces, dtype=np.int64), np.ascontiguousarray(grid[inside]),
    )  # fmt: skip
    return WindingGrid(w.reshape(tuple(shape)), lo, float(step))


def enclosed_volume(grid: WindingGrid) -> float:
    """Volume of the region the surface encloses, whatever its orientation: ``|w| > ½``."""
    return float(np.count_nonzero(np.abs(grid.values) > 0.5)) * grid.cell_volume


def misfolded_volume(grid: WindingGrid) -> float:
    """Volume wrapped the wrong number of times: ``w < −½`` (inside out) or ``w > 3/2`` (twice)."""
    w = grid.values
    return float(np.count_nonzero((w < -0.5) | (w > 1.5))) * grid.cell_volume


def tangled(mesh: Mesh, step: float, tolerance: float = 0.002) -> bool:
    """Whether ``mesh`` is turned inside out or wraps space twice somewhere.

    True when its :func:`misfolded_volume` on a grid of cell size ``step``
    exceeds ``tolerance`` of its :func:`enclosed_volume`. On a closed,
    embedded, outward surface w is 0 or 1 at every cell centre away from the
    surface (and between them within a cell of it), so the misfolded volume
    is 0; a pocket turned inside out (w = −1), a fold whose layers have passed
    through each other (w = 2 in the overlap) or a whole surface with its
    faces reversed all count.
    """
    grid = winding_grid(mesh, step)
    return misfolded_volume(grid) > tolerance * enclosed_volume(grid)


def region_field(mesh: Mesh, step: float, occupancy=None, bounds=None) -> WindingGrid:
    """The region ``mesh`` encloses as a field on a grid: ``min(|w|, 1)``, its largest part kept.

    The :func:`winding_grid` of cell size ``step`` with each value replaced by
    ``min(|w|, 1)`` (``min(|w|, 1, occupancy)`` with ``occupancy`` given, see
    :func:`rebuild`), above ½ inside the region; of the connected parts above
    ½ only the largest is kept (the others' cells are set to 0).
    :func:`outline` meshes it. ``bounds``: a box the grid covers as well
    (:func:`winding_grid`), for a region to be grown beyond the mesh.

    Raises
    ------
    ValueError
        If the mesh encloses no cell of the grid (make ``step`` smaller).
    """
    grid = winding_grid(mesh, step, bounds=bounds)
    field = np.minimum(np.abs(grid.values), 1.0)
    if occupancy is not None:
        # only cells already above the level can cross it (elsewhere min() stays below ½)
        cells = np.flatnonzero(field > 0.5)
        index = np.column_stack(np.unravel_index(cells, field.shape))
        allowed = occupancy(grid.origin + step * (index + 0.5))
        field.flat[cells] = np.minimum(field.flat[cells], allowed)
    if not keep_largest(field):
        raise ValueError(f"the mesh encloses no grid cell of size {step:g}; use a smaller step")
    return WindingGrid(field, grid.origin, grid.step)


def keep_largest(field: np.ndarray) -> bool:
    """Set to 0, in place, every connected part of ``field > ½`` but the largest; False if none."""
    from scipy.ndimage import label

    parts, n = label(field > 0.5)
    if n == 0:
        return False
    sizes = np.bincount(parts.ravel())[1:]
    field[(parts > 0) & (parts != 1 + int(np.argmax(sizes)))] = 0.0
    return True


def cell_centres(grid: WindingGrid) -> np.ndarray:
    """The centres (N, 3) of ``grid``'s cells, in the order of ``grid.values.ravel()``."""
    axes = [grid.origin[k] + grid.step * (np.arange(n) + 0.5)
            for k, n in enumerate(grid.values.shape)]  # fmt: skip
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def outline(grid: WindingGrid) -> Mesh:
    """The ½ level set of a field on a grid (marching cubes, scikit-image), wound outwards.

    Outwards: out of the region where the field is above ½ (the grid's
    outside is taken as 0).
    """
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(np.pad(grid.values, 1), level=0.5)
    verts = grid.origin + grid.step * (verts - 1 + 0.5)
    # marching_cubes winds faces for increasing values: flip so normals point out of the region
    return Mesh(verts, np.ascontiguousarray(faces[:, ::-1], dtype=np.int64))


def rebuild(mesh: Mesh, step: float, occupancy=None) -> Mesh:
    """The outline of the region ``mesh`` encloses (``|w| > ½``, its largest connected part).

    Marching cubes (scikit-image) at the ½ level of ``min(|w|, 1)`` on a grid
    of cell size ``step`` (:func:`winding_grid`), faces wound outwards.
    A surface pushed through itself can enclose separate regions wrapped
    either way (w = 1 and w = −1 with empty space between): the largest is
    kept, as any smaller debris. Remesh
    the result to the edge length the run needs (marching cubes' triangles
    are uneven). ``occupancy``: a function of points (N, 3) returning values
    in [0, 1] (N,), above ½ in the space the region may occupy (e.g. the
    inside of a visual hull) and varying across its boundary over about a
    cell, so the outline is placed between cells; the level set is then that
    of ``min(|w|, 1, occupancy)``, and its largest connected part is kept.
    It is :func:`outline` of :func:`region_field`.

    Raises
    ------
    ValueError
        If the mesh encloses no cell of the grid (make ``step`` smaller).
    """
    return outline(region_field(mesh, step, occupancy))
