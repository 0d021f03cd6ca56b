"""Silhouette comparison."""

from __future__ import annotations

import numpy as np

__all__ = ["iou", "check_mask"]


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
