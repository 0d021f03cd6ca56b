"""Compiled exact Euclidean distance transform of a silhouette, both sides at once.

:func:`squared_distances` gives, for every pixel of a binary image, the
squared distance (in pixel centres, an integer) to the nearest pixel of the
*other* value: to the nearest background pixel inside the silhouette, to the
nearest foreground pixel outside it. It is the separable transform of
Felzenszwalb and Huttenlocher (distance along each column, then the lower
envelope of parabolas along each row), exact in integers, so ``sqrt`` of it
equals ``scipy.ndimage.distance_transform_edt`` of the image (inside) and of
its complement (outside) bit for bit; one compiled pass over both sides
instead of two feature transforms, and it releases the GIL, so the views of
a multi-view iteration can run it on several threads
(:func:`otsil.multiview.rim_distance`). Loaded on first use.
"""

from __future__ import annotations

from pathlib import Path

from otsil.ot._numba_cache import ensure_cache_dir

ensure_cache_dir(Path(__file__).parent)  # before numba reads its configuration

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

__all__ = ["squared_distances"]


@njit(cache=True, nogil=True)
def _columns(image, side, far):
    """Rows to the nearest pixel whose value is not ``side``, per column (``far``: none)."""
    h, w = image.shape
    g = np.empty((h, w), dtype=np.int64)
    for j in range(w):
        # down the column, then up: the distance to the nearest other-valued pixel
        run = far
        for i in range(h):
            run = 0 if image[i, j] != side else min(run + 1, far)
            g[i, j] = run
        run = far
        for i in range(h - 1, -1, -1):
            run = 0 if image[i, j] != side else min(run + 1, far)
            g[i, j] = min(g[i, j], run)
    return g


@njit(cache=True, nogil=True)
def _rows(g, out, side_mask, side):
    """Lower envelope of the parabolas ``(j − k)² + g[i, k]²`` along each row, written into
    ``out`` where ``side_mask == side``."""
    h, w = g.shape
    v = np.empty(w, dtype=np.int64)  # columns of the parabolas on the envelope
    z = np.empty(w + 1, dtype=np.float64)  # where each takes over
    f = np.empty(w, dtype=np.int64)
    for i in range(h):
        for k in range(w):
            f[k] = g[i, k] * g[i, k]
        n = 0
        v[0] = 0
        z[0] = -np.inf
        z[1] = np.inf
        for q in range(1, w):
            # the intersection of parabola q with the envelope's last; the numerator and
            # denominator are exact integers, and two parabolas' values at an integer column
            # differ by an integer, so the rounding of s never picks the wrong one
            while True:
                p = v[n]
                s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                if s <= z[n]:
                    n -= 1
                    continue
                break
            n += 1
            v[n] = q
            z[n] = s
            z[n + 1] = np.inf
        k = 0
        for q in range(w):
            while z[k + 1] < q:
                k += 1
            if side_mask[i, q] == side:
                d = q - v[k]
                out[i, q] = d * d + f[v[k]]


@njit(cache=True, nogil=True)
def squared_distances(image):
    """Squared distance (H, W) int64 from each pixel to the nearest pixel of the other value.

    ``image`` (H, W) bool must hold both values (otherwise the distances are
    undefined; the caller checks).
    """
    h, w = image.shape
    far = h + w  # more than any distance inside the image: a column without the other value
    out = np.empty((h, w), dtype=np.int64)
    for side in (True, False):
        g = _columns(image, side, far)
        _rows(g, out, image, side)
    return out
