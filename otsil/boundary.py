"""A boundary velocity that carves notches and fills holes, and the hybrid strategy using it.

Transport moves mass where the target needs it, but it cannot open a notch:
a flattened surface spanning the gap between two legs covers pixels the
target does not have, and the optimal plan sends them sideways into the legs
(their nearest target mass). A genus-0 surface cannot tear, so those pixels
stay covered: the two layers stretch and the notch never opens. What opens
it is the notch's own outline retracting, the motion of an active contour:

- every *excess* pixel (rendered, not in the target) moves away from the
  outside of the rendered silhouette, along the gradient of its distance to
  the background, by its distance to the target (at most ``reach`` pixels);
  the outline of the excess region then retracts towards the target;
- except on a *thin* excess structure (a strand or ribbon of the surface a
  pixel or two wide, left across a notch once the sheet around it has
  retracted): there that gradient has no direction (the pixel is on the
  ridge of the distance, both sides of the strand are one pixel), so the
  strand would be pushed sideways in an arbitrary direction and never
  retract. A genus-0 surface can lose such a strand only by sliding it into
  the target, so its pixels move towards their nearest target pixel
  instead, by the same distance;
- every rendered pixel within ``grow`` pixels of a *deficit* pixel (in the
  target, not rendered) moves towards the nearest such pixel, so holes in the
  coverage close from their rim; by its distance to that pixel, but at most
  by the *depth* of the deficit region it lies in (the largest distance
  inside the region to its rim). Moved by their whole distance, the band of
  pixels beside a deficit thinner than the band would overshoot it, and the
  excess they leave behind would balance the excess term's retraction with
  the outline about a pixel outside the target.

The image vectors are lifted to vertices as the pixel strategy lifts its own
(Eq. 10, face means, front and back faces alike): both layers of a sheet
move. :class:`Hybrid` adds this velocity to that of a transport strategy
(centroids by default). Pixel convention of :mod:`otsil.distribution`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from otsil.camera import Camera
from otsil.mesh import Mesh

__all__ = ["boundary_velocity", "render_factor", "mismatch"]


def render_factor(camera: Camera, resolution: int) -> int:
    """The integer k such that rendering at 1/k of the camera keeps its aspect.

    The largest k with ``max(W, H) / k ≥ resolution`` that divides both sides
    (1 when none does), so a non-square target is rendered on a grid of the
    same shape, never squashed into a square.
    """
    w, h = camera.width, camera.height
    k = max(1, int(max(w, h) // resolution))
    while k > 1 and (w % k or h % k):
        k -= 1
    return k


def _pool(mask: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return mask
    h, w = mask.shape
    return mask.reshape(h // k, k, w // k, k).mean(axis=(1, 3)) >= 0.5


def mismatch(mesh: Mesh, camera: Camera, mask: np.ndarray, k: int = 1) -> float:
    """``1 − IoU`` of the mesh's silhouette and ``mask``, both at 1/k of the camera's resolution.

    The target is pooled k×k as :func:`boundary_velocity` pools it; ``k`` must
    divide both sides of the camera (:func:`render_factor` gives one).
    """
    from otsil.raster import rasterize_mask

    cam = camera if k == 1 else camera.with_resolution((camera.width // k, camera.height // k))
    rendered = rasterize_mask(mesh, cam)
    target = _pool(np.asarray(mask, dtype=bool), k)
    union = int((rendered | target).sum())
    return float((rendered ^ target).sum() / union) if union else 0.0


def boundary_velocity(
    mesh: Mesh,
    camera: Camera,
    mask: np.ndarray,
    *,
    resolution: int = 256,
    reach: float = 8.0,
    grow: float = 4.0,
    thin: float = 0.5,
) -> tuple[np.ndarray, int, int, int]:
    """The boundary velocity of the module docstring, per vertex.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera
        The camera the mask is seen by.
    mask : ndarray (H, W) bool
        The target at the camera's resolution.
    resolution : int
        Rendering resolution (longer side; see :func:`render_factor`).
    reach : float
        Largest displacement of an excess pixel, in rendering pixels.
    grow : float
        Width of the band around the deficit whose pixels move into it, in
        rendering pixels (0: no growth term); each moves by at most the depth
        of the deficit region it moves into.
    thin : float
        An excess pixel is on a thin structure where the gradient of the
        smoothed distance to the background is shorter than this (it is
        about 1 on a clean outline, about 0 on a ridge of the distance); there
        it moves towards its nearest target pixel (0: never).

    Returns
    -------
    velocity : ndarray (V, 3)
        World-space vertex velocity (the pseudo-inverse lift of Eq. 10 with
        face means).
    n_excess, n_deficit, n_union : int
        Excess and deficit pixels, and the union of rendered and target
        pixels, at the rendering resolution (their ratio is 1 − IoU there).
    """
    from otsil.raster import rasterize_screen, screen_input

    k = render_factor(camera, resolution)
    render_cam = (
        camera if k == 1 else camera.with_resolution((camera.width // k, camera.height // k))
    )
    uv, z, shape, perspective = screen_input(mesh, render_cam)
    raster = rasterize_screen(uv, z, mesh.faces, shape, perspective=perspective, fragments=True)
    h, w = shape
    rendered = raster.mask
    target = _pool(np.asarray(mask, dtype=bool), k)
    excess, deficit = rendered & ~target, target & ~rendered
    u = np.zeros((h, w, 2))
    if excess.any():
        # direction: up the (lightly smoothed) distance to the background, i.e. away from
        # the outline; size: the distance still to go to reach the target, capped
        depth = ndi.gaussian_filter(ndi.distance_transform_edt(rendered), 1.0)
        gy, gx = np.gradient(depth)
        norm = np.hypot(gx, gy)
        dist, (iy, ix) = ndi.distance_transform_edt(~target, return_indices=True)
        speed = np.minimum(dist, reach) * excess
        ridge = excess & (norm < thin)
        norm[norm == 0] = np.inf
        gx, gy = gx / norm, gy / norm
        if ridge.any():  # a strand: towards the nearest target pixel (unit vector)
            yy, xx = np.nonzero(ridge)
            gx[yy, xx] = (ix[yy, xx] - xx) / dist[yy, xx]
            gy[yy, xx] = (iy[yy, xx] - yy) / dist[yy, xx]
        u[..., 0] += speed * gx
        u[..., 1] += speed * gy
    if grow > 0 and deficit.any():
        dist, (iy, ix) = ndi.distance_transform_edt(~deficit, return_indices=True)
        region, n = ndi.label(deficit)
        depth = np.zeros(n + 1)  # per deficit region: its largest distance to its rim
        depth[1:] = ndi.maximum(ndi.distance_transform_edt(deficit), region, np.arange(1, n + 1))
        yy, xx = np.nonzero(rendered & (dist <= grow))
        dx, dy = ix[yy, xx] - xx, iy[yy, xx] - yy
        cap = depth[region[iy[yy, xx], ix[yy, xx]]]
        scale = np.minimum(1.0, cap / np.maximum(np.hypot(dx, dy), 1e-12))
        u[yy, xx, 0] += dx * scale
        u[yy, xx, 1] += dy * scale
    velocity = _face_mean_lift(mesh, camera, render_cam, raster.fragments, rendered, u * k)
    return velocity, int(excess.sum()), int(deficit.sum()), int((rendered | target).sum())


def _face_mean_lift(
    mesh: Mesh, camera: Camera, render_cam: Camera, frags, rendered: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Eq. 10 with face means (``Pixels(average="all")``'s lift) of the pixel vectors ``u``.

    Each face takes the mean of the backprojected vectors of the rendered pixel
    centres it covers, each vertex the mean over its adjacent faces that cover
    any, as :meth:`otsil.strategies.Pixels._lift` does; only the fragments of
    pixels with a nonzero vector are backprojected (the others add zero to
    their face's sum and count only in its mean's denominator), which is most
    of them once the outlines are close.

    ``frags`` are the fragments of ``render_cam`` (a rescale of ``camera``),
    ``u`` (H, W, 2) is in ``camera``'s pixels; the result is (V, 3).
    """
    from otsil.camera import DEFAULT_LIFT, backprojection_matrices

    n_v, n_f = mesh.n_vertices, mesh.n_faces
    on = rendered.ravel()[frags.pixel]  # fragments under a silhouette pixel centre
    pixel, face, depth = frags.pixel[on], frags.face[on], frags.depth[on]
    count = np.bincount(face, minlength=n_f)  # the faces' means divide by all their pixels
    n_cov = np.bincount(mesh.faces[count > 0].ravel(), minlength=n_v)
    vec = u.reshape(-1, 2)[pixel]
    moving = np.any(vec != 0, axis=1)
    if not moving.any():
        return np.zeros((n_v, 3))
    pixel, face, depth, vec = pixel[moving], face[moving], depth[moving], vec[moving]
    w = render_cam.width
    centre = np.column_stack([pixel % w + 0.5, pixel // w + 0.5])
    points = render_cam.unproject(centre, depth)
    blocks = backprojection_matrices(camera.jacobian(points), DEFAULT_LIFT)
    world = np.einsum("kij,kj->ki", blocks, vec) / count[face][:, None]
    per_face = np.column_stack(
        [np.bincount(face, weights=world[:, i], minlength=n_f) for i in range(3)]
    )
    corners = mesh.faces.ravel()
    per_vertex = np.column_stack(
        [
            np.bincount(corners, weights=np.repeat(per_face[:, i], 3), minlength=n_v)
            for i in range(3)
        ]
    )
    return per_vertex / np.maximum(n_cov, 1)[:, None]
