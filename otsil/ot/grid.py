"""Index helpers on square grids and CSR layouts, written once for the solvers.

Conventions: a CSR pointer ``ptr`` of length ``k + 1`` delimits ``k`` groups;
cells of size ``h`` at ``origin`` are ``floor((x − origin) / h)``, non-negative
for points at or above the origin.
"""

from __future__ import annotations

import numpy as np

from otsil.ot import _loops

__all__ = ["bin_points", "cell_index", "pack_keys", "ragged_arange", "segment_ids"]


def ragged_arange(starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + l)`` over the pairs ``(starts, lens)``.

    Examples
    --------
    >>> ragged_arange(np.array([5, 0]), np.array([2, 3])).tolist()
    [5, 6, 0, 1, 2]
    """
    offsets = np.cumsum(lens) - lens
    return np.arange(int(lens.sum()), dtype=np.int64) + np.repeat(starts - offsets, lens)


def segment_ids(ptr: np.ndarray) -> np.ndarray:
    """The group of each entry of a CSR layout: ``k`` repeated ``ptr[k+1] − ptr[k]`` times."""
    return np.repeat(np.arange(len(ptr) - 1), np.diff(ptr))


def cell_index(x: np.ndarray, origin: np.ndarray, size) -> np.ndarray:
    """Integer cells ``floor((x − origin) / size)`` (``size`` a scalar or one per point)."""
    return np.floor((x - origin) / size).astype(np.int64)


def pack_keys(columns, widths) -> np.ndarray:
    """One int64 key per row from non-negative integer columns of the given bit widths.

    The first column takes the highest bits. Raises ``ValueError`` when a value
    does not fit its width or the widths exceed 63 bits, so distinct rows never
    collide.

    Examples
    --------
    >>> pack_keys([np.array([1, 2]), np.array([3, 0])], [4, 4]).tolist()
    [19, 32]
    """
    if sum(widths) > 63:
        raise ValueError(f"keys of {sum(widths)} bits do not fit an int64")
    key = np.zeros(len(columns[0]), dtype=np.int64)
    for col, width in zip(columns, widths, strict=True):
        col = np.asarray(col, dtype=np.int64)
        if len(col) and (col.min() < 0 or col.max() >= 1 << width):
            raise ValueError(f"key column out of range [0, 2**{width}): {col.min()}..{col.max()}")
        key = (key << width) | col
    return key


def bin_points(x: np.ndarray, a: np.ndarray, h: float, origin: np.ndarray):
    """Bin points on a grid of cell ``h``; returns (centroids, masses, inverse).

    Cells are numbered in row-major order of the occupied ones; a cell of zero
    mass sits at the plain mean of its points.
    """
    x0, x1 = np.ascontiguousarray(x[:, 0]), np.ascontiguousarray(x[:, 1])
    inv, m, sx, sy, cnt = _loops.grid_cells(x0, x1, a, float(h), *map(float, origin))
    if len(inv) == 0 and len(x):  # a sparse grid: number the occupied cells by sorting
        ij = np.maximum(np.floor((x - origin) / h).astype(np.int64), 0)
        _, inv = np.unique(ij[:, 1] * (int(ij[:, 0].max()) + 1) + ij[:, 0], return_inverse=True)
        n = int(inv.max()) + 1
        m = np.bincount(inv, weights=a, minlength=n)
        sx, sy = (np.bincount(inv, weights=a * xk, minlength=n) for xk in (x0, x1))
        cnt = np.bincount(inv, minlength=n)
    c = np.column_stack([sx, sy])
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(m[:, None] > 0, c / m[:, None], 0.0)
    zero = m <= 0
    if np.any(zero):
        mean = np.column_stack([np.bincount(inv, weights=xk, minlength=len(m)) for xk in (x0, x1)])
        c[zero] = mean[zero] / cnt[zero, None]
    return c, m, inv
