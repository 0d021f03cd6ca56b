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
- every rendered pixel within ``grow`` pixels of a *deficit* pixel (in the
  target, not rendered) moves towards the nearest such pixel, so holes in the
  coverage close from their rim.

The image vectors are lifted to vertices as the pixel strategy lifts its own
(Eq. 10, face means, front and back faces alike): both layers of a sheet
move. :class:`Hybrid` adds this velocity to that of a transport strategy
(centroids by default). Pixel convention of :mod:`otsil.distribution`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy import ndimage as ndi

from otsil.camera import Camera
from otsil.mesh import Mesh
from otsil.strategies import Centroids, Pixels, Strategy, Target, VelocityEstimate

__all__ = ["boundary_velocity", "render_factor", "Hybrid"]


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


def boundary_velocity(
    mesh: Mesh,
    camera: Camera,
    mask: np.ndarray,
    *,
    resolution: int = 256,
    reach: float = 8.0,
    grow: float = 4.0,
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
        rendering pixels (0: no growth term).

    Returns
    -------
    velocity : ndarray (V, 3)
        World-space vertex velocity (the pseudo-inverse lift of Eq. 10 with
        face means).
    n_excess, n_deficit, n_union : int
        Excess and deficit pixels, and the union of rendered and target
        pixels, at the rendering resolution (their ratio is 1 − IoU there).
    """
    k = render_factor(camera, resolution)
    pix = Pixels(resolution=(camera.width // k, camera.height // k), average="all")
    frags = pix._fragments(mesh, camera)
    h, w = frags.shape
    rendered = frags.sample_of_pixel.reshape(h, w) >= 0
    target = _pool(np.asarray(mask, dtype=bool), k)
    excess, deficit = rendered & ~target, target & ~rendered
    u = np.zeros((h, w, 2))
    if excess.any():
        # direction: up the (lightly smoothed) distance to the background, i.e. away from
        # the outline; size: the distance still to go to reach the target, capped
        depth = ndi.gaussian_filter(ndi.distance_transform_edt(rendered), 1.0)
        gy, gx = np.gradient(depth)
        norm = np.hypot(gx, gy)
        norm[norm == 0] = np.inf
        speed = np.minimum(ndi.distance_transform_edt(~target), reach) * excess
        u[..., 0] += speed * gx / norm
        u[..., 1] += speed * gy / norm
    if grow > 0 and deficit.any():
        dist, (iy, ix) = ndi.distance_transform_edt(~deficit, return_indices=True)
        yy, xx = np.nonzero(rendered & (dist <= grow))
        u[yy, xx, 0] += ix[yy, xx] - xx
        u[yy, xx, 1] += iy[yy, xx] - yy
    # samples are the rendered pixels in row-major order; vectors in the camera's pixels
    vec = u.reshape(-1, 2)[rendered.ravel()] * frags.scale
    lift = Pixels._lift(mesh, frags, "all")
    velocity = np.asarray(lift @ vec.ravel()).reshape(-1, 3)
    return velocity, int(excess.sum()), int(deficit.sum()), int((rendered | target).sum())


@dataclass(frozen=True)
class Hybrid(Strategy):
    """Transport by centroids plus the boundary velocity (:func:`boundary_velocity`).

    The transport places the mass (global motion, thin parts grown by the
    flow into uncovered target); the boundary term retracts the outline of
    covered pixels that are not in the target (notches between legs, gaps
    between fingers) and closes holes in the coverage, which transport alone
    leaves (``docs/results.md``, hard targets).

    Parameters
    ----------
    gain : float
        Weight of the boundary velocity (both are in pixels of image motion,
        lifted with the pseudo-inverse).
    resolution, reach, grow
        Of :func:`boundary_velocity`.
    fade : float
        The transport's weight is ``min(1, (1 − IoU) / fade)``, with the IoU
        measured at the boundary term's rendering (0: always 1). Near the
        target the boundary term alone fits the outline: uniform-mass
        centroids over-weight the rim, where the surface turns away and its
        faces crowd in projection, so their transport settles about a pixel
        off the outline.
    weights, source_cell, relative_blur
        Of the :class:`otsil.strategies.Centroids` transport.
    """

    name: ClassVar[str] = "hybrid"
    summary: ClassVar[str] = "centroids plus a boundary velocity that carves notches (default)"
    p: ClassVar[int] = 2
    gain: float = 1.0
    resolution: int = 512
    reach: float = 8.0
    grow: float = 4.0
    fade: float = 0.2
    weights: str = "uniform"
    source_cell: float = 2.0
    relative_blur: float = 0.05

    def __post_init__(self):
        for name in ("gain", "reach", "grow", "fade"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")
        if isinstance(self.resolution, bool) or int(self.resolution) != self.resolution:
            raise ValueError(f"resolution must be an integer, got {self.resolution!r}")
        if self.resolution < 16:
            raise ValueError(f"resolution must be at least 16 px, got {self.resolution}")

    def _centroids(self) -> Centroids:
        return Centroids(
            weights=self.weights, source_cell=self.source_cell, relative_blur=self.relative_blur
        )

    def sample(self, mesh: Mesh, camera: Camera):
        return self._centroids().sample(mesh, camera)

    def velocity(
        self, mesh: Mesh, camera: Camera, target, *, solver: str = "auto", warm_start=None,
        **transport_options,
    ) -> VelocityEstimate:  # fmt: skip
        """The (faded) centroids' transport velocity plus ``gain`` times the boundary velocity."""
        t = Target.coerce(target)
        if t.mask is None:
            raise ValueError("the hybrid strategy needs a target mask, not (points, masses)")
        est = self._centroids().velocity(
            mesh, camera, t, solver=solver, warm_start=warm_start, **transport_options
        )
        t0 = time.perf_counter()
        v, n_excess, n_deficit, n_union = boundary_velocity(
            mesh, camera, t.mask, resolution=self.resolution, reach=self.reach, grow=self.grow
        )
        mismatch = (n_excess + n_deficit) / max(n_union, 1)
        weight = 1.0 if self.fade == 0 else min(1.0, mismatch / self.fade)
        seconds = dict(est.seconds)
        seconds["lift"] = seconds.get("lift", 0.0) + time.perf_counter() - t0
        return VelocityEstimate(
            velocity=weight * est.velocity + self.gain * v,
            cost=est.cost,
            n_samples=est.n_samples,
            n_targets=est.n_targets,
            seconds=seconds,
            transport=est.transport,
            samples=est.samples,
            warm_start=est.warm_start,
        )
