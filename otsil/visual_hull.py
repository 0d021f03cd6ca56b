"""The classical anchor for shape from silhouettes: a visual hull carved on a voxel grid.

A voxel survives when its centre projects inside the target mask of every
view (Laurentini 1994); the surviving occupancy is meshed with scikit-image's
marching cubes. Also: a consistency check of several views against their
common hull, and the symmetric Chamfer distance used to compare shapes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from otsil.camera import Camera
from otsil.mesh import Mesh

__all__ = ["carve", "visual_hull", "view_consistency", "chamfer_distance", "surface_distance"]


def _grid(resolution: int, bound: float) -> tuple[np.ndarray, float]:
    step = 2 * bound / resolution
    axis = -bound + step * (np.arange(resolution) + 0.5)
    return axis, step


def carve(
    views: Sequence[tuple[Camera, np.ndarray]], resolution: int = 96, bound: float = 1.1
) -> np.ndarray:
    """Occupancy (R, R, R) bool, indexed [x, y, z], of the cube [−bound, bound]³.

    A voxel is kept when its centre projects inside every view's mask; a
    centre outside a view's image is carved away (the view sees everything
    it can constrain).
    """
    if not views:
        raise ValueError("carving needs at least one (camera, mask) view")
    axis, _ = _grid(resolution, bound)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    centres = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    keep = np.ones(len(centres), dtype=bool)
    for camera, mask in views:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (camera.height, camera.width):
            raise ValueError(
                f"mask shape {mask.shape} does not match its camera ({camera.height}, "
                f"{camera.width})"
            )
        idx = np.flatnonzero(keep)
        uv, _ = camera.project(centres[idx])
        j = np.floor(uv[:, 0]).astype(np.int64)
        i = np.floor(uv[:, 1]).astype(np.int64)
        inside = (i >= 0) & (i < camera.height) & (j >= 0) & (j < camera.width)
        hit = np.zeros(len(idx), dtype=bool)
        hit[inside] = mask[i[inside], j[inside]]
        keep[idx[~hit]] = False
    return keep.reshape(resolution, resolution, resolution)


def visual_hull(
    views: Sequence[tuple[Camera, np.ndarray]], resolution: int = 96, bound: float = 1.1
) -> Mesh:
    """The visual hull of the views as a triangle mesh (marching cubes at the 0.5 level).

    Raises
    ------
    ValueError
        If the views carve everything away (they are inconsistent or miss the
        cube).
    """
    from skimage.measure import marching_cubes

    occ = carve(views, resolution, bound)
    if not occ.any():
        raise ValueError("the views carve the whole grid away: they share no common shape")
    padded = np.pad(occ.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(padded, level=0.5)
    _, step = _grid(resolution, bound)
    verts = (verts - 1) * step - bound + 0.5 * step
    # marching_cubes winds faces for increasing values; flip so normals point out of the solid
    return Mesh(verts, faces[:, ::-1].astype(np.int64))


def view_consistency(
    views: Sequence[tuple[Camera, np.ndarray]], resolution: int = 48, bound: float = 1.1
) -> np.ndarray:
    """Per view, the IoU between its mask and the silhouette of the common visual hull.

    Consistent views of one object score close to 1 (up to the voxel size);
    a view of a different object leaves the others' hull much smaller than
    its own mask.
    """
    from otsil.metrics import iou
    from otsil.raster import rasterize

    try:
        hull = visual_hull(views, resolution, bound)
    except ValueError:
        return np.zeros(len(views))
    return np.array([iou(rasterize(hull, cam).mask, mask) for cam, mask in views])


def chamfer_distance(a: Mesh, b: Mesh, samples: int = 20000, seed: int = 0) -> float:
    """Symmetric Chamfer distance between two surfaces.

    The mean distance from points sampled uniformly on each surface (by area)
    to the nearest sampled point of the other, averaged over both directions.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    pa, pb = _sample_surface(a, samples, rng), _sample_surface(b, samples, rng)
    da, _ = cKDTree(pb).query(pa)
    db, _ = cKDTree(pa).query(pb)
    return 0.5 * (float(da.mean()) + float(db.mean()))


def surface_distance(a: Mesh, b: Mesh, samples: int = 20000, seed: int = 0) -> float:
    """Symmetric point-to-surface distance between two surfaces.

    As :func:`chamfer_distance` (the same samples for the same ``seed``), but
    each sample's distance is to the nearest point of the other *surface*, not
    of its samples, so two samplings of one surface score 0 instead of the
    sampling floor (about 0.008 for 20,000 samples of a unit-sphere-sized
    mesh).
    """
    rng = np.random.default_rng(seed)
    pa, pb = _sample_surface(a, samples, rng), _sample_surface(b, samples, rng)
    return 0.5 * (
        float(point_surface_distance(pa, b).mean()) + float(point_surface_distance(pb, a).mean())
    )


def point_surface_distance(points: np.ndarray, mesh: Mesh) -> np.ndarray:
    """Distance (N,) from each point (N, 3) to the nearest point of the mesh's triangles."""
    import igl

    sq, _, _ = igl.point_mesh_squared_distance(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(mesh.vertices, dtype=np.float64),
        np.ascontiguousarray(mesh.faces, dtype=np.int64),
    )
    return np.sqrt(np.maximum(sq, 0.0))


def _sample_surface(mesh: Mesh, n: int, rng: np.random.Generator) -> np.ndarray:
    from otsil.mesh import face_areas

    area = face_areas(mesh.vertices, mesh.faces)
    if area.sum() <= 0:
        raise ValueError("cannot sample a surface of zero area")
    f = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.column_stack([1 - s, s * (1 - r2), s * r2])
    tri = mesh.vertices[mesh.faces[f]]
    return np.einsum("nk,nkj->nj", w, tri)
