"""Silhouette edits: the image-space side of silhouette-driven animation (paper §4.2, Fig. 3).

A user captures a mesh's silhouette, edits it as an image, and the morph makes
the mesh follow. Two edits are offered, both *backward warps*: every output
pixel centre ``p`` looks up the input mask at ``m(p)``, where ``m`` is the
inverse map of the edit, so the result has no holes.

- :func:`rotate_region` rotates the part of the silhouette near a pivot. The
  angle varies in space: full within ``radius`` of the pivot, falling
  smoothly (a smoothstep) to zero over ``falloff`` more pixels. Since a
  rotation about the pivot keeps the distance to it, this "twist" is a
  bijection with an exact inverse.
- :func:`warp_points` moves control points to new positions and carries the
  image with them: moving least squares (Schaefer, McPhail and Warren 2006,
  rigid, similarity or affine) or scikit-image's piecewise-affine transform
  with the image corners pinned. Give a point the same source and destination
  to pin it.

Coordinates are otsil's pixel convention: ``(x, y)`` in pixel units, x right,
y down, pixel (row ``i``, column ``j``) centred at ``(j + 0.5, i + 0.5)``.
Angles are in degrees, positive counter-clockwise *as displayed* (the sense
of :func:`skimage.transform.rotate`). The warped mask is sampled bilinearly
and thresholded at 0.5, so it stays binary.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from otsil.metrics import check_mask

__all__ = [
    "WARP_METHODS",
    "rotation_map",
    "point_warp_map",
    "apply_inverse_map",
    "displacement",
    "rotate_region",
    "warp_points",
]

#: ``(N, 2)`` output positions -> ``(N, 2)`` input positions, in otsil pixel coordinates.
InverseMap = Callable[[np.ndarray], np.ndarray]

WARP_METHODS = ("mls-rigid", "mls-similarity", "mls-affine", "piecewise-affine")
_CHUNK = 1 << 16  # pixels per MLS block: bounds the (pixels, control points) temporaries


def _shape(mask_or_shape) -> tuple[int, int]:
    shape = np.shape(mask_or_shape) if isinstance(mask_or_shape, np.ndarray) else mask_or_shape
    h, w = (int(s) for s in shape)
    return h, w


def _check_edit_mask(mask) -> np.ndarray:
    m = check_mask(mask, "mask to edit")
    if not m.any():
        raise ValueError("the mask to edit is empty (no foreground pixels); render the mesh first")
    return m


def _check_inside(points: np.ndarray, shape: tuple[int, int], name: str) -> None:
    h, w = shape
    x, y = points[:, 0], points[:, 1]
    bad = ~((x >= 0) & (x <= w) & (y >= 0) & (y <= h))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name} {points[k].tolist()} lies outside the {w}x{h} image "
            f"(x in [0, {w}], y in [0, {h}], pixel units)"
        )


def _points(points, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"{name} must be a non-empty (K, 2) array of (x, y), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite")
    if len(np.unique(p, axis=0)) != len(p):
        raise ValueError(f"{name} must be distinct (two control points share a position)")
    return p


def rotation_map(
    pivot, angle_deg: float, radius: float, falloff: float | None = None
) -> InverseMap:
    """Inverse map of a rotation about ``pivot`` whose angle fades with distance.

    The forward edit moves a point at distance ``r`` from the pivot by the
    angle ``angle_deg * w(r)`` with ``w = 1`` for ``r <= radius``,
    ``w = 0`` for ``r >= radius + falloff`` and a smoothstep between; the
    inverse turns back by the same angle (``r`` is unchanged by the turn).

    Parameters
    ----------
    pivot : (x, y)
        Centre of rotation in pixel units.
    angle_deg : float
        Full rotation angle, degrees, counter-clockwise as displayed.
    radius : float
        Radius (pixels) within which the rotation is full; > 0.
    falloff : float, optional
        Width (pixels) of the fade to no rotation; >= 0, default ``radius / 2``.

    Returns
    -------
    callable
        ``(N, 2)`` output positions -> ``(N, 2)`` input positions.

    Examples
    --------
    >>> m = rotation_map((10.0, 10.0), 90.0, radius=5.0, falloff=0.0)
    >>> np.round(m(np.array([[12.0, 10.0], [30.0, 10.0]])), 6).tolist()
    [[10.0, 12.0], [30.0, 10.0]]
    """
    c = np.asarray(pivot, dtype=np.float64)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"pivot must be a finite (x, y) pair, got {pivot!r}")
    if not np.isfinite(angle_deg):
        raise ValueError(f"angle must be finite, got {angle_deg}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number of pixels, got {radius}")
    falloff = radius / 2 if falloff is None else float(falloff)
    if not (np.isfinite(falloff) and falloff >= 0):
        raise ValueError(f"falloff must be a non-negative number of pixels, got {falloff}")
    theta = np.deg2rad(float(angle_deg))

    def inverse(xy: np.ndarray) -> np.ndarray:
        d = xy - c
        r = np.hypot(d[:, 0], d[:, 1])
        if falloff > 0:
            t = np.clip((r - radius) / falloff, 0.0, 1.0)
            weight = 1.0 - t * t * (3.0 - 2.0 * t)
        else:
            weight = (r <= radius).astype(np.float64)
        # counter-clockwise on screen (y down) is a negative angle in (x, y); undo it: +theta
        z = (d[:, 0] + 1j * d[:, 1]) * np.exp(1j * theta * weight)
        return np.stack([z.real, z.imag], axis=1) + c

    return inverse


def point_warp_map(
    src_points, dst_points, shape: tuple[int, int], method: str = "mls-rigid", alpha: float = 1.0
) -> InverseMap:
    """Inverse map of the warp that takes ``src_points`` to ``dst_points``.

    Parameters
    ----------
    src_points, dst_points : array_like (K, 2)
        Control points (x, y) before and after the edit, pixel units, inside
        the image; a point with equal source and destination is a pin.
    shape : (H, W)
        Image size.
    method : str
        ``"mls-rigid"`` (default), ``"mls-similarity"``, ``"mls-affine"``
        (moving least squares with weights ``|p_i - v|^(-2 alpha)``, Schaefer
        et al. 2006, Eqs. 5, 7, 8, fitted from destinations to sources so the
        inverse interpolates the control points exactly), or
        ``"piecewise-affine"`` (:class:`skimage.transform.PiecewiseAffineTransform`
        on the control points plus the four image corners, pinned).
    alpha : float
        MLS weight exponent, > 0.

    Returns
    -------
    callable
        ``(N, 2)`` output positions -> ``(N, 2)`` input positions.

    Examples
    --------
    >>> m = point_warp_map([[2, 2], [8, 8]], [[3, 2], [9, 8]], (10, 10))
    >>> np.round(m(np.array([[3.0, 2.0], [6.0, 5.0]])), 6).tolist()
    [[2.0, 2.0], [5.0, 5.0]]
    """
    h, w = _shape(shape)
    src, dst = _points(src_points, "source points"), _points(dst_points, "destination points")
    if src.shape != dst.shape:
        raise ValueError(
            f"got {len(src)} source and {len(dst)} destination points; give one destination "
            "per source (a pin has equal source and destination)"
        )
    _check_inside(src, (h, w), "source point")
    _check_inside(dst, (h, w), "destination point")
    if method not in WARP_METHODS:
        raise ValueError(f"unknown warp method {method!r}; choose one of {', '.join(WARP_METHODS)}")
    if not (np.isfinite(alpha) and alpha > 0):
        raise ValueError(f"alpha must be positive, got {alpha}")
    if method == "piecewise-affine":
        return _piecewise_affine_map(src, dst, (h, w))
    kind = method.removeprefix("mls-")
    if kind == "affine" and len(src) >= 3:
        centred = dst - dst.mean(axis=0)
        if np.linalg.matrix_rank(centred, tol=1e-9 * max(h, w)) < 2:
            raise ValueError("mls-affine needs three control points not on one line")
    elif kind == "affine":
        raise ValueError(f"mls-affine needs at least 3 control points, got {len(src)}")
    # fit from destinations (p) to sources (q): the map from output to input
    p, q = dst[:, 0] + 1j * dst[:, 1], src[:, 0] + 1j * src[:, 1]

    def inverse(xy: np.ndarray) -> np.ndarray:
        out = np.empty_like(xy, dtype=np.float64)
        for s in range(0, len(xy), _CHUNK):
            v = xy[s : s + _CHUNK, 0] + 1j * xy[s : s + _CHUNK, 1]
            f = _mls(v, p, q, kind, alpha)
            out[s : s + _CHUNK, 0], out[s : s + _CHUNK, 1] = f.real, f.imag
        return out

    return inverse


def _mls(v: np.ndarray, p: np.ndarray, q: np.ndarray, kind: str, alpha: float) -> np.ndarray:
    """MLS deformation of complex points ``v`` by control points ``p -> q`` (complex)."""
    if len(p) == 1:
        return v + (q[0] - p[0])
    d2 = np.abs(p[None, :] - v[:, None]) ** 2
    wgt = 1.0 / np.maximum(d2, 1e-300) ** alpha  # a pixel on a control point: that point wins
    wgt /= wgt.sum(axis=1, keepdims=True)  # normalise first, so huge weights do not overflow
    ps, qs = wgt @ p, wgt @ q
    ph, qh = p[None, :] - ps[:, None], q[None, :] - qs[:, None]
    dv = v - ps
    if kind == "affine":
        # per-pixel 2x2 least squares in real coordinates: M = (sum w ph^T ph)^-1 sum w ph^T qh
        P = np.stack([ph.real, ph.imag], axis=-1)
        Q = np.stack([qh.real, qh.imag], axis=-1)
        A = np.einsum("nk,nki,nkj->nij", wgt, P, P)
        B = np.einsum("nk,nki,nkj->nij", wgt, P, Q)
        x = np.stack([dv.real, dv.imag], axis=-1)
        y = np.einsum("ni,nij->nj", x, np.linalg.solve(A, B))
        return y[:, 0] + 1j * y[:, 1] + qs
    # similarity: the complex a minimising sum w |a ph - qh|^2; rigid: the same a, unit modulus
    s = np.sum(wgt * np.conj(ph) * qh, axis=1)
    if kind == "similarity":
        mu = np.sum(wgt * np.abs(ph) ** 2, axis=1)
        a = np.divide(s, mu, out=np.ones_like(s), where=mu > 0)
    else:
        mod = np.abs(s)
        a = np.divide(s, mod, out=np.ones_like(s), where=mod > 0)
    return a * dv + qs


def _piecewise_affine_map(src: np.ndarray, dst: np.ndarray, shape: tuple[int, int]) -> InverseMap:
    from skimage.transform import PiecewiseAffineTransform

    h, w = shape
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64)
    taken = {tuple(x) for x in np.vstack([src, dst])}
    pins = np.array([c for c in corners if tuple(c) not in taken]).reshape(-1, 2)
    tform = PiecewiseAffineTransform.from_estimate(np.vstack([dst, pins]), np.vstack([src, pins]))
    if not tform:
        raise ValueError(f"the piecewise-affine warp could not be fitted: {tform}")

    def inverse(xy: np.ndarray) -> np.ndarray:
        out = tform(xy)
        outside = np.all(out == -1, axis=1)  # skimage's mark for "in no triangle"
        out[outside] = xy[outside]  # only points exactly on the image border
        return out

    return inverse


def apply_inverse_map(mask, inverse_map: InverseMap) -> np.ndarray:
    """Backward-warp a binary mask: ``out(p) = mask(inverse_map(p))``, binary.

    The mask is sampled bilinearly (background outside the image) and
    thresholded at 0.5.
    """
    from skimage.transform import warp

    m = check_mask(mask, "mask")

    def skimage_map(xy: np.ndarray) -> np.ndarray:  # skimage puts pixel centres on integers
        return inverse_map(xy + 0.5) - 0.5

    out = warp(m.astype(np.float64), skimage_map, order=1, mode="constant", cval=0.0, clip=False)
    return out > 0.5


def displacement(shape: tuple[int, int], inverse_map: InverseMap) -> np.ndarray:
    """How far (pixels) the edit moves the content arriving at each pixel centre, (H, W).

    ``displacement(...) > 0.5`` is the region an edit touches (for
    :func:`rotation_map`, the disc of radius ``radius + falloff`` minus the pivot).
    """
    h, w = _shape(shape)
    jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    xy = np.stack([jj.ravel(), ii.ravel()], axis=1)
    return np.linalg.norm(inverse_map(xy) - xy, axis=1).reshape(h, w)


def rotate_region(
    mask,
    pivot,
    angle_deg: float,
    radius: float,
    falloff: float | None = None,
    *,
    region=None,
) -> np.ndarray:
    """Rotate the part of a silhouette near ``pivot``, fading smoothly to no change.

    With ``region``, only the foreground inside ``region`` turns (a limb cut
    from the body, as in an image editor); the rest of the silhouette stays
    as it was and the turned part is laid over it. Put the pivot where the
    part joins the rest (a shoulder): the turn is small there, so the seam
    stays closed.

    Parameters
    ----------
    mask : ndarray (H, W) bool
        The silhouette to edit (non-empty, binary).
    pivot : (x, y)
        Centre of rotation, pixel units, inside the image.
    angle_deg : float
        Rotation angle in degrees, counter-clockwise as displayed.
    radius : float
        Pixels within ``radius`` of the pivot turn by the full angle.
    falloff : float, optional
        The angle fades to zero over this many more pixels (default ``radius / 2``).
    region : ndarray (H, W) bool, optional
        The pixels of the part to turn (default: all of them).

    Returns
    -------
    ndarray (H, W) bool

    Examples
    --------
    >>> m = np.zeros((32, 32), bool); m[14:18, 4:28] = True
    >>> out = rotate_region(m, (16, 16), 90.0, radius=14.0, falloff=2.0)
    >>> bool(out[6, 16]), bool(out[16, 6])
    (True, False)
    """
    m = _check_edit_mask(mask)
    h, w = m.shape
    c = np.asarray(pivot, dtype=np.float64)
    if c.shape != (2,):
        raise ValueError(f"pivot must be an (x, y) pair, got {pivot!r}")
    _check_inside(c[None], (h, w), "pivot")
    inverse = rotation_map(c, angle_deg, radius, falloff)
    if region is None:
        return apply_inverse_map(m, inverse)
    part = check_mask(region, "region")
    if part.shape != m.shape:
        raise ValueError(f"region has shape {part.shape}, the mask {m.shape}; give one per pixel")
    if not (m & part).any():
        raise ValueError("region holds no foreground pixel of the mask; nothing to rotate")
    return apply_inverse_map(m & part, inverse) | (m & ~part)


def warp_points(mask, src_points, dst_points, method: str = "mls-rigid") -> np.ndarray:
    """Warp a silhouette so the content at ``src_points`` lands on ``dst_points``.

    Parameters
    ----------
    mask : ndarray (H, W) bool
        The silhouette to edit (non-empty, binary).
    src_points, dst_points : array_like (K, 2)
        Control points (x, y) in pixel units; equal pairs pin the image there.
    method : str
        See :func:`point_warp_map` (default ``"mls-rigid"``).

    Returns
    -------
    ndarray (H, W) bool

    Examples
    --------
    >>> m = np.zeros((32, 32), bool); m[4:8, 4:8] = True
    >>> out = warp_points(m, [[6, 6], [26, 26]], [[16, 6], [26, 26]])
    >>> bool(out[5, 15]), bool(out[5, 5])
    (True, False)
    """
    m = _check_edit_mask(mask)
    return apply_inverse_map(m, point_warp_map(src_points, dst_points, m.shape, method))
