"""Silhouette comparison."""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["iou", "check_mask", "check_target_mask"]


def check_mask(mask, name: str = "mask") -> np.ndarray:
    """Validate a binary image and return it as a bool array.

    Accepts bool arrays and numeric arrays holding only 0 and 1; anything else
    (a grey-level or colour image, NaN) is refused: threshold it first, for
    instance with :func:`otsil.read_mask`.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"{name} must be a 2D array (H, W), got shape {m.shape}")
    if m.dtype == bool:
        return m
    if not np.issubdtype(m.dtype, np.number):
        raise TypeError(f"{name} must be boolean or numeric, got dtype {m.dtype}")
    if not np.all((m == 0) | (m == 1)):
        raise ValueError(
            f"{name} is not binary (values other than 0 and 1); threshold it first, "
            "e.g. mask > 0.5, or read it with otsil.read_mask"
        )
    return m.astype(bool)


def check_target_mask(mask, name: str = "target mask", camera=None) -> np.ndarray:
    """Validate a target silhouette: :func:`check_mask`, a usable size, not empty.

    A target must be at least :data:`otsil.limits.MIN_SIDE` pixels a side and
    at most :data:`otsil.limits.MAX_SIDE`, hold a foreground pixel, and, when
    ``camera`` is given, have the camera's resolution (a mask of another size
    would be compared with renders it does not line up with). A mask whose
    whole image border is foreground warns: object silhouettes rarely fill
    the frame's edge, inverted ones (object black on white) always do.

    Returns
    -------
    numpy.ndarray of bool, shape (H, W)
    """
    from otsil.limits import check_side

    m = check_mask(mask, name)
    h, w = m.shape
    check_side(w, h, name, "give a larger mask" if min(w, h) < 64 else "downscale the mask")
    if camera is not None and (w, h) != tuple(camera.resolution):
        cw, ch = camera.resolution
        raise ValueError(
            f"{name} is {w}x{h} pixels but its camera renders {cw}x{ch}; render the mask "
            f"at the camera's size or pass camera.with_resolution(({w}, {h}))"
        )
    if not m.any():
        raise ValueError(f"{name} is empty (no foreground pixels); check the image or the camera")
    border = np.concatenate([m[0], m[-1], m[:, 0], m[:, -1]])
    if border.all():
        what = "every pixel is foreground" if m.all() else "its whole border is foreground"
        warnings.warn(
            f"{name}: {what}; is it inverted? The object must be white (or opaque) on a "
            "black (or transparent) background",
            UserWarning,
            stacklevel=3,
        )
    return m


def iou(a, b) -> float:
    """Intersection over union of two binary masks of the same shape.

    Two empty masks agree perfectly: their IoU is 1.0.

    Examples
    --------
    >>> a = np.zeros((4, 4), bool); a[:2] = True
    >>> b = np.zeros((4, 4), bool); b[1:3] = True
    >>> iou(a, b)
    0.3333333333333333
    """
    a = check_mask(a, "first mask")
    b = check_mask(b, "second mask")
    if a.shape != b.shape:
        raise ValueError(f"masks differ in shape: {a.shape} vs {b.shape}; render both at one size")
    union = np.count_nonzero(a | b)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b) / union)  # a Python float, as annotated
