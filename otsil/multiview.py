"""Several silhouettes at once: views, camera rigs and how their velocities combine.

The paper works with one view and names multi-view integration as future
work (§5). Here each view (a camera and its target mask) gets its own
velocity estimate from the chosen strategy; the per-vertex velocities are
then combined with per-view weights so that views do not fight.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from otsil.camera import DEFAULT_DISTANCE, DEFAULT_FOV, Camera
from otsil.mesh import Mesh, face_normals

__all__ = [
    "View",
    "COMBINE_RULES",
    "RIM_WIDTH",
    "GROOVE_FILL",
    "rim_distance",
    "signed_distance",
    "contour_force",
    "growth_force",
    "groove_fill",
    "vertex_normals",
    "combine_velocities",
    "view_weights",
    "ring_cameras",
    "sphere_cameras",
    "load_views",
    "VIEW_KEYS",
]

COMBINE_RULES = ("rim", "facing", "mean")

#: Width σ in pixels of the ``"rim"`` rule's band around each view's silhouette
#: boundary, at every image size (a band narrower than a pixel would drop
#: vertices for the outline's pixel quantisation). How it was chosen:
#: ``docs/results.md`` (shape from silhouettes).
RIM_WIDTH = 1.5

#: Gain β of the ``"rim"`` rule's groove filling (:func:`groove_fill`): 1 moves a
#: free vertex in a groove to the height of its neighbours' mean in one unit step.
GROOVE_FILL = 1.0

#: Weight every view keeps under the ``"facing"`` rule at a vertex that faces it
#: squarely, so a vertex seen by no view's rim still moves.
RIM_FLOOR = 0.05


@dataclass(frozen=True, eq=False)
class View:
    """One calibrated silhouette: a camera, its binary target mask and that mask's distribution."""

    camera: Camera
    mask: np.ndarray
    target: object  # otsil.strategies.Target


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3); zero where undefined."""
    fn = face_normals(mesh.vertices, mesh.faces, unit=False)
    n = np.zeros_like(mesh.vertices)
    for k in range(3):
        np.add.at(n, mesh.faces[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def groove_fill(mesh: Mesh) -> np.ndarray:
    """Outward-only umbrella velocity (V, 3): ``max(0, n · (x̄ − x)) n``.

    x̄ is the mean of the vertex's edge neighbours and n its unit normal
    (:func:`vertex_normals`). The velocity is nonzero only where the
    neighbours' mean lies outside the surface, i.e. in a groove or a dent;
    convex regions get nothing, so unlike Laplacian smoothing it does not
    shrink the shape.
    """
    import scipy.sparse as sp

    f = mesh.faces
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    adj = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(mesh.n_vertices,) * 2).tocsr()
    adj.data[:] = 1.0  # an edge shared by two faces counts once
    degree = np.asarray(adj.sum(axis=1)).ravel()
    mean = np.divide(
        adj @ mesh.vertices, degree[:, None], out=mesh.vertices.copy(), where=degree[:, None] > 0
    )
    n = vertex_normals(mesh)
    height = np.einsum("ij,ij->i", mean - mesh.vertices, n)
    return np.maximum(height, 0.0)[:, None] * n


def rim_distance(mesh: Mesh, camera: Camera, *, topology=None, mask=None) -> np.ndarray:
    """Distance in pixels (V,) from each projected vertex to the boundary of the mesh's silhouette.

    The silhouette is the mesh's own rendered mask under ``camera``; inside it
    the distance is to the nearest background pixel centre, outside it to the
    nearest foreground one (Euclidean distance transform), less half a pixel
    (the outline lies between the two centres), read at the pixel holding the
    projection. Vertices projecting outside the image get ``inf``.
    Small values mark the vertices that shape this view's silhouette: visible
    contour-generator vertices, not occluded ones or folds inside the outline.
    ``topology`` is :func:`otsil.raster.mask_topology` of the faces (computed
    when None); ``mask``, when given, is the mesh's silhouette under ``camera``
    already rendered (:func:`otsil.raster.rasterize_mask`), so it is not rendered again.

    The transforms run on the smallest window holding the silhouette and the
    projected vertices, one pixel wider where the image allows: the same
    distances as on the whole image (clamping a pixel outside the window onto
    it brings it closer to every pixel inside, and the margin is background),
    at a fraction of the cost. Both sides' transforms are one compiled pass
    (:func:`otsil._distance_loops.squared_distances`, exact: the values of
    ``scipy.ndimage.distance_transform_edt``), which releases the GIL.
    """
    from scipy.ndimage import distance_transform_edt

    from otsil.raster import rasterize_mask

    if mask is None:
        mask = rasterize_mask(mesh, camera, topology=topology)
    if not mask.any():
        return np.full(mesh.n_vertices, np.inf)
    uv, _ = camera.project(mesh.vertices)
    with np.errstate(invalid="ignore"):
        j, i = np.floor(uv[:, 0]), np.floor(uv[:, 1])
    inside = np.isfinite(uv).all(axis=1) & (i >= 0) & (i < camera.height)
    inside &= (j >= 0) & (j < camera.width)
    i, j = i[inside].astype(np.int64), j[inside].astype(np.int64)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    r0 = max(min(rows[0], i.min(initial=rows[0])) - 1, 0)
    r1 = min(max(rows[-1], i.max(initial=rows[-1])) + 2, camera.height)
    c0 = max(min(cols[0], j.min(initial=cols[0])) - 1, 0)
    c1 = min(max(cols[-1], j.max(initial=cols[-1])) + 2, camera.width)
    win = np.ascontiguousarray(mask[r0:r1, c0:c1])
    # the outline runs half a pixel from the centres of the pixels on either side of it
    if win.all():  # no background in the window: scipy's convention, kept as it is
        dist = distance_transform_edt(win)[i - r0, j - c0]
    else:
        from otsil._distance_loops import squared_distances

        dist = np.sqrt(squared_distances(win)[i - r0, j - c0].astype(np.float64))
    out = np.full(mesh.n_vertices, np.inf)
    out[inside] = dist - 0.5
    return out


def view_weights(
    mesh: Mesh,
    cameras: Sequence[Camera],
    rule: str = "rim",
    rim_width: float = RIM_WIDTH,
    masks: Sequence[np.ndarray] | None = None,
    executor=None,
) -> np.ndarray:
    """Per-view, per-vertex weights (K, V) for :func:`combine_velocities`.

    ``"mean"``: every view weighs 1.

    ``"rim"``: ``exp(−(d/σ)²)`` with d the :func:`rim_distance` of the vertex
    in that view and ``σ = rim_width`` pixels: about 1 on the
    boundary of the view's current silhouette, where moving the vertex moves
    that silhouette, and 0 in its interior or far outside it, where it does
    not (first order).

    ``"facing"``: ``RIM_FLOOR + (1 − RIM_FLOOR)(1 − |n·d|)`` at a vertex with
    unit normal n seen along the unit ray d: close to 1 where the vertex lies
    on the view's contour generator, ``RIM_FLOOR`` where it faces the camera.
    It cannot tell a visible rim from an occluded one or a fold.

    ``masks`` (the ``"rim"`` rule only): the mesh's silhouette in each view,
    already rendered, passed on to :func:`rim_distance`. ``executor`` (the
    ``"rim"`` rule only; a :class:`concurrent.futures.Executor`): where the
    views' rim distances run, each on its own inputs (None: one after another);
    the weights are the same.
    """
    if rule not in COMBINE_RULES:
        raise ValueError(f"rule must be one of {COMBINE_RULES}, got {rule!r}")
    k = len(cameras)
    if rule == "mean":
        return np.ones((k, mesh.n_vertices))
    if rule == "rim":
        if not rim_width > 0:
            raise ValueError(f"rim_width must be positive, got {rim_width}")
        from otsil.raster import mask_topology

        # the topology serves only views whose silhouette is still to be rendered
        rendered = masks is not None and all(m is not None for m in masks)
        topology = None if rendered else mask_topology(mesh.faces)

        def weight(i):
            m = None if masks is None else masks[i]
            d = rim_distance(mesh, cameras[i], topology=topology, mask=m)
            return np.exp(-((d / rim_width) ** 2))

        rows = map(weight, range(k)) if executor is None else executor.map(weight, range(k))
        w = np.empty((k, mesh.n_vertices))
        for i, row in enumerate(rows):
            w[i] = row
        return w
    n = vertex_normals(mesh)
    w = np.empty((k, mesh.n_vertices))
    for i, cam in enumerate(cameras):
        if cam.orthographic:
            d = np.broadcast_to(cam.rotation[2], mesh.vertices.shape)
        else:
            d = mesh.vertices - cam.eye
            d = d / np.linalg.norm(d, axis=1, keepdims=True)
        facing = np.abs(np.einsum("ij,ij->i", n, d))
        w[i] = RIM_FLOOR + (1 - RIM_FLOOR) * (1 - facing)
    return w


def combine_velocities(
    mesh: Mesh,
    cameras: Sequence[Camera],
    velocities: Sequence[np.ndarray],
    rule: str = "rim",
    fill: float = GROOVE_FILL,
    rim_width: float = RIM_WIDTH,
    masks: Sequence[np.ndarray] | None = None,
    executor=None,
) -> np.ndarray:
    """Combine the views' per-vertex velocities (K of shape (V, 3)) into one (V, 3).

    With one view the velocity is returned unchanged, whatever the rule.
    ``rim_width`` (σ in pixels) and ``fill`` (the groove-filling gain β) are
    the ``"rim"`` rule's options; the other rules ignore them. ``masks``: the
    mesh's silhouette in each view when already rendered, and ``executor`` where
    the views' rim distances run (see :func:`view_weights`).

    - ``"mean"``: the plain average ``Σₖ vₖ / K``.
    - ``"facing"``: the average weighted by :func:`view_weights` (``"facing"``),
      ``Σₖ wₖ vₖ / Σₖ wₖ``.
    - ``"rim"`` (default): only the normal component of each view's velocity,
      weighted by the view's rim weight wₖ (:func:`view_weights`, ``"rim"``),
      plus groove filling where no view's rim holds the vertex:
      ``n · Σₖ wₖ (vₖ·n) / max(1, Σₖ wₖ) + fill · (1 − min(1, Σₖ wₖ)) · g``
      with n the unit vertex normal and g the :func:`groove_fill` velocity.
      A view speaks for a vertex only where the vertex lies on that view's
      silhouette boundary; there the lifted velocity (perpendicular to the
      ray) is along the normal, and its tangential remainder, which only
      slides vertices and folds the surface when views disagree, is dropped.
      A vertex on no view's rim gets no silhouette velocity and follows its
      neighbours through the integrator's smoothing (Large Steps), instead of
      taking the interior mass redistribution of every view (what ``"mean"``
      does). Large Steps only filters velocities, it has no restoring force:
      a vertex pushed in while it was on some rim and left off every rim
      afterwards stays where it is, and those grooves are invisible to every
      view. ``groove_fill`` lifts them back to their neighbours (outward only,
      so the free surface is not shrunk); ``fill = 0`` turns it off.

    How the rules and the filling compare: ``docs/results.md`` (shape from
    silhouettes).
    """
    if len(velocities) == 1:
        return velocities[0]
    if not fill >= 0:
        raise ValueError(f"fill must be non-negative (0 turns groove filling off), got {fill}")
    w = view_weights(mesh, cameras, rule, rim_width=rim_width, masks=masks, executor=executor)
    v = np.stack(velocities)
    if rule != "rim":
        return np.einsum("kv,kvj->vj", w, v) / w.sum(axis=0)[:, None]
    n = vertex_normals(mesh)
    total = w.sum(axis=0)
    combined = (np.einsum("kv,kvj,vj->v", w, v, n) / np.maximum(total, 1.0))[:, None] * n
    if fill:
        combined += fill * (1.0 - np.minimum(total, 1.0))[:, None] * groove_fill(mesh)
    return combined


def ring_cameras(
    k: int,
    *,
    elevation: float = 0.0,
    distance: float = DEFAULT_DISTANCE,
    fov: float = DEFAULT_FOV,
    resolution: int | tuple[int, int] = 512,
    start: float = 0.0,
) -> list[Camera]:
    """``k`` cameras evenly spaced on a horizontal ring around the origin, looking at it.

    Azimuth 0 is the default front view (+z); ``elevation`` in degrees tilts the
    ring up.
    """
    if k < 1:
        raise ValueError(f"a ring needs at least one camera, got k={k}")
    el = np.radians(elevation)
    cams = []
    for az in np.radians(start) + 2 * np.pi * np.arange(k) / k:
        eye = distance * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        cams.append(Camera.look_at(eye, fov=fov, resolution=resolution))
    return cams


def sphere_cameras(
    k: int,
    *,
    distance: float = DEFAULT_DISTANCE,
    fov: float = DEFAULT_FOV,
    resolution: int | tuple[int, int] = 512,
) -> list[Camera]:
    """``k`` cameras on a Fibonacci sphere around the origin, looking at it.

    The first camera is the default front view; the up vector is +y except
    near the poles, where it is +z.
    """
    if k < 1:
        raise ValueError(f"a sphere rig needs at least one camera, got k={k}")
    i = np.arange(k) + 0.5
    y = 1 - 2 * i / k
    r = np.sqrt(1 - y**2)
    phi = np.pi * (3 - np.sqrt(5)) * np.arange(k)
    dirs = np.column_stack([r * np.sin(phi), y, r * np.cos(phi)])
    # rotate so the first direction is +z (the front view)
    a, b = dirs[0], np.array([0.0, 0.0, 1.0])
    v, c = np.cross(a, b), float(np.dot(a, b))
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    rot = np.eye(3) + vx + vx @ vx / (1 + c)
    dirs = dirs @ rot.T
    cams = []
    for d in dirs:
        up = (0.0, 1.0, 0.0) if abs(d[1]) < 0.99 else (0.0, 0.0, 1.0)
        cams.append(Camera.look_at(distance * d, up=up, fov=fov, resolution=resolution))
    return cams


#: Keys of one entry of a views file and what each holds (the message for a wrong value).
VIEW_KEYS = {
    "mask": "the mask image's path, a string (relative to the views file)",
    "eye": "the camera position, a list of 3 numbers",
    "target": "the point looked at, a list of 3 numbers (default [0, 0, 0])",
    "up": "the world direction that is up in the image, a list of 3 numbers (default [0, 1, 0])",
    "fov": f"the vertical field of view, a number of degrees in (0, 180) (default {DEFAULT_FOV:g})",
    "orthographic": "true or false (a JSON boolean, default false)",
}


def load_views(path) -> list[tuple[Camera, np.ndarray]]:
    """Read a views file: JSON ``{"views": [{"mask": ..., "eye": ..., ...}, ...]}``.

    Each entry names a mask image (relative to the file) and a look-at camera:
    ``eye`` (required), ``target`` (default origin), ``up`` (default +y),
    ``fov`` (vertical degrees, default 40) and ``orthographic`` (a JSON
    boolean, default false); :data:`VIEW_KEYS` lists them. The schema is
    strict: an unknown key (a misspelling) or a value of the wrong type is an
    error naming the view's index and the key, never silently a default. The
    mask's size sets that camera's resolution. Returns the ``(camera, mask)``
    pairs :func:`otsil.morph` accepts.

    Examples
    --------
    A two-view file::

        {"views": [{"mask": "front.png", "eye": [0, 0, 3.5]},
                   {"mask": "right.png", "eye": [3.5, 0, 0]}]}
    """
    import json
    from pathlib import Path

    from otsil.io import read_mask
    from otsil.metrics import check_target_mask

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"views file {path} does not exist; check the path") from None
    except IsADirectoryError:
        raise ValueError(f"views file {path} is a folder; give the JSON file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read views file {path} ({err}); it must be JSON") from None
    if not isinstance(doc, dict) or set(doc) - {"views"}:
        extra = sorted(set(doc) - {"views"}) if isinstance(doc, dict) else None
        raise ValueError(
            f"views file {path} must be a JSON object with the single key 'views'"
            + (f", not {extra}" if extra else "")
            + '; e.g. {"views": [{"mask": "front.png", "eye": [0, 0, 3.5]}]}'
        )
    entries = doc.get("views")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"views file {path} needs a non-empty list under the key 'views'")
    pairs = []
    for k, entry in enumerate(entries):
        where = f"views file {path}, view {k}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected an object with keys {list(VIEW_KEYS)}")
        unknown = sorted(set(entry) - set(VIEW_KEYS))
        if unknown:
            raise ValueError(
                f"{where}: unknown key {unknown[0]!r}; the valid keys are {', '.join(VIEW_KEYS)}"
            )
        missing = [key for key in ("mask", "eye") if key not in entry]
        if missing:
            raise ValueError(f"{where} needs at least 'mask' and 'eye' (missing {missing[0]!r})")
        if not isinstance(entry["mask"], str) or not entry["mask"]:
            raise ValueError(f"{where}, key 'mask': expected {VIEW_KEYS['mask']}")
        point = {key: _view_point(entry, key, where) for key in ("eye", "target", "up")}
        fov = entry.get("fov", DEFAULT_FOV)
        if isinstance(fov, bool) or not isinstance(fov, int | float) or not 0 < fov < 180:
            raise ValueError(f"{where}, key 'fov': expected {VIEW_KEYS['fov']}, got {fov!r}")
        ortho = entry.get("orthographic", False)
        if not isinstance(ortho, bool):
            raise ValueError(
                f"{where}, key 'orthographic': expected {VIEW_KEYS['orthographic']}, got {ortho!r}"
            )
        try:
            mask = read_mask(path.parent / entry["mask"])
            mask = check_target_mask(mask, f"mask {path.parent / entry['mask']}")
        except ValueError as err:
            raise type(err)(f"{where}, key 'mask': {err}") from None
        h, w = mask.shape
        try:
            cam = Camera.look_at(
                point["eye"], point["target"], point["up"], fov=float(fov),
                resolution=(w, h), orthographic=ortho,
            )  # fmt: skip
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
        pairs.append((cam, mask))
    return pairs


def _view_point(entry: dict, key: str, where: str) -> tuple[float, float, float] | None:
    defaults = {"target": (0.0, 0.0, 0.0), "up": (0.0, 1.0, 0.0)}
    if key not in entry:
        return defaults[key]
    value = entry[key]
    ok = isinstance(value, list) and len(value) == 3
    ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    try:
        point = tuple(float(x) for x in value) if ok else ()
    except OverflowError:  # an integer too large for a float
        point = ()
    if len(point) != 3 or not np.all(np.isfinite(point)):
        raise ValueError(f"{where}, key {key!r}: expected {VIEW_KEYS[key]}, got {value!r}")
    return point


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """Signed distance (H, W) in pixels from each pixel centre to the mask's outline.

    Positive inside the mask, negative outside; the outline runs half a pixel
    from the centres on either side of it, so a pixel next to it is at ±0.5.
    An empty or full mask has no outline: every value is then −inf or +inf.
    """
    from scipy.ndimage import distance_transform_edt

    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return np.full(mask.shape, -np.inf)
    if mask.all():
        return np.full(mask.shape, np.inf)
    return np.where(mask, distance_transform_edt(mask) - 0.5, 0.5 - distance_transform_edt(~mask))


def contour_force(
    mesh: Mesh, camera: Camera, sdf: np.ndarray, reach: float = 8.0, *, rendered=None
) -> np.ndarray:
    """Per-vertex velocity (V, 3) that moves the mesh's outline onto a target's outline.

    Each vertex's projection moves along the outward normal of the mesh's own
    rendered silhouette (the unit gradient of minus its :func:`signed_distance`,
    lightly smoothed, σ = 1 pixel, read bilinearly at the projection) by the
    target's signed distance ``sdf`` (:func:`signed_distance`, pixels, bilinear
    between pixel centres) there, clipped to ``±reach`` pixels: outwards where
    it projects inside the target, inwards outside it. That image motion is
    lifted with the pseudo-inverse of the projection's Jacobian (the
    minimal-norm world motion, perpendicular to the ray). On the rendered
    outline this is an active contour towards the target's outline, the
    silhouette force of deformable visual-hull models; elsewhere it means
    nothing, and the ``"rim"`` rule of :func:`combine_velocities` keeps it
    only on each view's outline (and only its component along the vertex
    normal). The direction comes from the image, not from the normals, so a
    surface turned inside out in places is pulled the right way.
    Vertices projecting outside the image get 0. ``rendered``: the mesh's
    mask under ``camera`` (:func:`otsil.raster.rasterize_mask`; rendered when
    None).
    """
    from scipy.ndimage import gaussian_filter, map_coordinates

    from otsil.raster import rasterize_mask

    out = np.zeros_like(mesh.vertices)
    rendered = rasterize_mask(mesh, camera) if rendered is None else rendered
    if not rendered.any():
        return out
    depth = gaussian_filter(np.clip(signed_distance(rendered), -reach, reach), 1.0)
    gy, gx = np.gradient(depth)
    inside, at = _pixel_coordinates(mesh, camera, sdf.shape)
    s = map_coordinates(np.clip(sdf, -reach, reach), at, order=1)
    # outward: down the rendered silhouette's depth
    e = -np.column_stack([map_coordinates(g, at, order=1) for g in (gx, gy)])
    norm = np.linalg.norm(e, axis=1, keepdims=True)
    e = np.divide(e, norm, out=np.zeros_like(e), where=norm > 0)
    out[inside] = camera.backproject(mesh.vertices[inside], s[:, None] * e)
    return out


def _pixel_coordinates(mesh: Mesh, camera: Camera, shape) -> tuple[np.ndarray, list]:
    """Which vertices project within the image's pixel centres, and their (row, column) indices.

    For ``scipy.ndimage.map_coordinates``: pixel centres sit at half-integers,
    so an array index is the position − 0.5.
    """
    uv, _ = camera.project(mesh.vertices)
    h, w = shape
    rows, cols = uv[:, 1] - 0.5, uv[:, 0] - 0.5
    inside = np.isfinite(uv).all(axis=1) & (rows >= 0) & (rows <= h - 1)
    inside &= (cols >= 0) & (cols <= w - 1)
    return inside, [rows[inside], cols[inside]]


def growth_force(
    mesh: Mesh, camera: Camera, mask: np.ndarray, reach: float = 8.0, *, rendered=None
) -> np.ndarray:
    """Per-vertex velocity (V, 3) that grows the mesh's outline into the target pixels it misses.

    Every target pixel the mesh's rendered silhouette does not cover is
    assigned to its nearest covered pixel (Euclidean distance transform);
    each covered pixel near the outline gets the mean of the offsets to the
    pixels assigned to it (both sums lightly smoothed, σ = 1.5 pixels, so
    the field reaches the vertices around that pixel), clipped to ``reach``
    pixels. A vertex moves its projection by that field, read bilinearly,
    lifted with the pseudo-inverse of the projection's Jacobian (as
    :func:`contour_force`). Unlike the contour force, which is the target's
    distance to its own outline and so at most half the width of a thin
    part the mesh has not grown yet, this pulls an outline along the whole
    length of the missing part: a wing missing beyond the mesh's shoulder
    pulls the shoulder's outline towards the wing's tip. The ``"rim"`` rule
    keeps it only on the view's outline. ``rendered``: the mesh's mask under
    ``camera`` (rendered when None).
    """
    from scipy.ndimage import distance_transform_edt, gaussian_filter, map_coordinates

    from otsil.raster import rasterize_mask

    out = np.zeros_like(mesh.vertices)
    rendered = rasterize_mask(mesh, camera) if rendered is None else rendered
    missing = np.asarray(mask, dtype=bool) & ~rendered
    if not rendered.any() or not missing.any():
        return out
    _, (ii, jj) = distance_transform_edt(~rendered, return_indices=True)
    pi, pj = np.nonzero(missing)
    qi, qj = ii[pi, pj], jj[pi, pj]
    # sums of the offsets (rows, columns) and counts at the covered pixel each is assigned to
    sums = np.zeros((3,) + rendered.shape)
    np.add.at(sums, (0, qi, qj), pi - qi)
    np.add.at(sums, (1, qi, qj), pj - qj)
    np.add.at(sums, (2, qi, qj), 1.0)
    sums = np.stack([gaussian_filter(a, 1.5) for a in sums])
    count = sums[2]
    field = np.divide(sums[:2], count, out=np.zeros_like(sums[:2]), where=count > 1e-3)
    length = np.linalg.norm(field, axis=0)
    field *= np.minimum(1.0, reach / np.maximum(length, 1e-12))
    inside, at = _pixel_coordinates(mesh, camera, rendered.shape)
    # image motion (u, v) = (columns, rows)
    motion = np.column_stack([map_coordinates(field[1], at, order=1),
                              map_coordinates(field[0], at, order=1)])  # fmt: skip
    out[inside] = camera.backproject(mesh.vertices[inside], motion)
    return out
