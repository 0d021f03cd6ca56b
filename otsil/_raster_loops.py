"""Compiled loop of :func:`otsil.raster.footprint_overlaps`: triangle ∩ pixel-square areas.

Each face's bounding-box pixels are visited once; the area of the triangle
inside a unit square is integrated in closed form along its three edges
(Green's theorem), so no polygon is clipped. Loaded on first use, so that
``import otsil`` and the CLI's ``--help`` do not load numba.
"""

from __future__ import annotations

from pathlib import Path

from otsil.ot._numba_cache import ensure_cache_dir

ensure_cache_dir(Path(__file__).parent)  # before numba reads its configuration

from numba import njit  # noqa: E402

__all__ = ["MIN_OVERLAP", "footprint_pairs", "square_overlap"]

#: Overlaps below this many square pixels are rounding noise of an edge along a pixel side.
MIN_OVERLAP = 1e-10


@njit(cache=True, nogil=True)
def footprint_pairs(x3, y3, c0, c1, r0, r1, live, w, pixel, face, area):
    """Fill (pixel, face, area) with every overlap above ``MIN_OVERLAP``; return the count.

    Face f's candidates are the pixels ``[r0, r1) × [c0, c1)`` of its bounding
    box that are ``live``. A face inside one pixel overlaps it by its whole
    area (most faces of a dense mesh at a coarse render); the others go
    through :func:`square_overlap`.
    """
    k = 0
    for f in range(x3.shape[1]):
        ax, bx, cx = x3[0, f], x3[1, f], x3[2, f]
        ay, by, cy = y3[0, f], y3[1, f], y3[2, f]
        a2 = abs((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
        if a2 == 0.0:
            continue
        single = c1[f] - c0[f] == 1 and r1[f] - r0[f] == 1
        for i in range(r0[f], r1[f]):
            for j in range(c0[f], c1[f]):
                p = i * w + j
                if not live[p]:
                    continue
                a = 0.5 * a2 if single else square_overlap(ax, ay, bx, by, cx, cy, j, i)
                if a > MIN_OVERLAP:  # not rounding noise of an edge along the square's side
                    pixel[k], face[k], area[k] = p, f, a
                    k += 1
    return k


@njit(cache=True, nogil=True)
def square_overlap(ax, ay, bx, by, cx, cy, col, row):
    """Area of triangle abc inside the unit square ``[col, col+1] × [row, row+1]``.

    Green's theorem with ``F = (clamp(x, col, col + 1) − col) · 1[row ≤ y ≤ row + 1]``,
    whose ``∂F/∂x`` is the square's indicator: the area is ``|∮ F dy|`` over
    the triangle's boundary, a sum over its three edges.
    """
    return abs(
        edge_integral(ax, ay, bx, by, col, row)
        + edge_integral(bx, by, cx, cy, col, row)
        + edge_integral(cx, cy, ax, ay, col, row)
    )


@njit(cache=True, nogil=True)
def edge_integral(xa, ya, xb, yb, col, row):
    """``∫ F dy`` along the edge a → b (see :func:`square_overlap`).

    Along the edge ``x`` is affine in ``y``; on its part inside the row the
    integral is the height covered times the mean of ``clamp(u, 0, 1)`` for
    ``u = x − col`` uniform between its two end values — closed form.
    """
    dy = yb - ya
    lo = max(min(ya, yb), row)
    hi = min(max(ya, yb), row + 1.0)
    if dy == 0.0 or hi <= lo:
        return 0.0
    slope = (xb - xa) / dy
    u0 = (xa - col) + (lo - ya) * slope
    u1 = (xa - col) + (hi - ya) * slope
    a, b = min(u0, u1), max(u0, u1)
    m0, m1 = min(max(a, 0.0), 1.0), min(max(b, 0.0), 1.0)
    if b - a > 1e-9:
        # ∫ clamp(u, 0, 1) du over [a, b]: the part in [0, 1], plus 1 per unit above 1
        mean = (0.5 * (m1 - m0) * (m0 + m1) + max(b - max(a, 1.0), 0.0)) / (b - a)
    else:  # u constant along the part: its clamp
        mean = min(max(0.5 * (a + b), 0.0), 1.0)
    return (hi - lo) * mean if dy > 0 else -(hi - lo) * mean
