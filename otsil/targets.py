"""Hard target silhouettes, built procedurally: thin parts and deep notches.

Each target is a union of round primitives (discs, capsules, tapered
capsules, ellipses) drawn in a unit frame and rasterized at any size: pixel
(row i, column j) is inside when its centre ``(j + 0.5, i + 0.5)`` is inside
the union (the pixel convention of :mod:`otsil.distribution`). Every
primitive has a radius of at least :data:`MIN_RADIUS` of the width, so at a
width of 512 px no part is thinner than about 12 px (a union of discs of
radius r is unchanged by a morphological opening with a disc of radius r),
and every target is simply connected (one component, no hole). Targets are
named in :data:`TARGETS` and accepted as targets by :func:`otsil.morph` and
``otsil morph`` wherever a mask is (``otsil morph sphere star``).

Examples
--------
>>> m = target_mask("star", 128)
>>> m.shape, bool(m[64, 64])
((128, 128), True)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

__all__ = ["TARGETS", "MIN_RADIUS", "HardTarget", "target_mask", "target_names", "is_target"]

#: Smallest primitive radius, as a fraction of the target's width (6 px at 512).
MIN_RADIUS = 6.0 / 512.0


@dataclass(frozen=True)
class HardTarget:
    """A procedural target: its primitives in a frame of width 1 and height ``aspect``.

    Attributes
    ----------
    name : str
    aspect : float
        Height over width.
    discs : ndarray (K, 3)
        ``(x, y, r)`` of discs (y down).
    capsules : ndarray (C, 6)
        ``(x0, y0, r0, x1, y1, r1)``: the union of the discs interpolated
        linearly between the two end discs (a tapered capsule).
    ellipses : ndarray (E, 4)
        ``(x, y, a, b)`` axis-aligned ellipses.
    description : str
    """

    name: str
    aspect: float
    discs: np.ndarray
    capsules: np.ndarray
    ellipses: np.ndarray
    description: str

    def mask(self, size: int) -> np.ndarray:
        """The mask at width ``size`` px (height ``round(size * aspect)``)."""
        if isinstance(size, bool) or int(size) != size or size < 16:
            raise ValueError(f"target size must be an integer of at least 16 px, got {size!r}")
        w = int(size)
        h = int(round(w * self.aspect))
        x = (np.arange(w) + 0.5) / w
        y = (np.arange(h) + 0.5) / w
        px, py = np.meshgrid(x, y)
        inside = np.zeros((h, w), dtype=bool)
        for cx, cy, r in self.discs:
            inside |= (px - cx) ** 2 + (py - cy) ** 2 <= r * r
        for cx, cy, a, b in self.ellipses:
            inside |= ((px - cx) / a) ** 2 + ((py - cy) / b) ** 2 <= 1.0
        for x0, y0, r0, x1, y1, r1 in self.capsules:
            inside |= _tapered_capsule(px, py, x0, y0, r0, x1, y1, r1)
        return inside


def _tapered_capsule(px, py, x0, y0, r0, x1, y1, r1) -> np.ndarray:
    """Inside the union of discs centred on the segment, radii linear between the ends.

    A point is inside when, for the parameter t in [0, 1] minimising
    ``|p − c(t)| − r(t)``, that value is ≤ 0; the minimiser over t of the
    convex function is found on a fine grid of t (the radii vary slowly), which
    is exact to a small fraction of a pixel for the sizes used here.
    """
    lo = np.minimum(x0, x1) - max(r0, r1), np.minimum(y0, y1) - max(r0, r1)
    hi = np.maximum(x0, x1) + max(r0, r1), np.maximum(y0, y1) + max(r0, r1)
    box = (px >= lo[0]) & (px <= hi[0]) & (py >= lo[1]) & (py <= hi[1])
    out = np.zeros(px.shape, dtype=bool)
    if not box.any():
        return out
    qx, qy = px[box], py[box]
    dx, dy = x1 - x0, y1 - y0
    length2 = dx * dx + dy * dy
    if r0 == r1:
        t = np.clip(((qx - x0) * dx + (qy - y0) * dy) / max(length2, 1e-30), 0.0, 1.0)
        out[box] = (qx - x0 - t * dx) ** 2 + (qy - y0 - t * dy) ** 2 <= r0 * r0
        return out
    steps = int(np.ceil(np.sqrt(length2) / (0.25 * min(r0, r1)))) + 1
    hit = np.zeros(qx.shape, dtype=bool)
    for t in np.linspace(0.0, 1.0, steps):
        r = r0 + t * (r1 - r0)
        hit |= (qx - x0 - t * dx) ** 2 + (qy - y0 - t * dy) ** 2 <= r * r
    out[box] = hit
    return out


def _polyline(points, radii) -> list[tuple]:
    """Tapered capsules along a polyline, the radius given at each point."""
    pts = np.asarray(points, dtype=np.float64)
    rad = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(pts),))
    return [(*pts[k], rad[k], *pts[k + 1], rad[k + 1]) for k in range(len(pts) - 1)]


def _make(name, aspect, description, discs=(), capsules=(), ellipses=()) -> HardTarget:
    arr = [np.asarray(a, dtype=np.float64).reshape(-1, n) for a, n in
           ((discs, 3), (capsules, 6), (ellipses, 4))]  # fmt: skip
    radii = np.concatenate([arr[0][:, 2], arr[1][:, 2], arr[1][:, 5], arr[2][:, 2:].ravel()])
    if radii.size and radii.min() < MIN_RADIUS * (1 - 1e-9):
        raise ValueError(f"target {name!r} has a primitive thinner than MIN_RADIUS")
    return HardTarget(name, aspect, *arr, description)


_R = 10.0 / 512.0  # thin parts: 20 px wide at 512


def _star() -> HardTarget:
    angles = -np.pi / 2 + 2 * np.pi * np.arange(5) / 5
    tips = np.column_stack([0.5 + 0.44 * np.cos(angles), 0.5 + 0.44 * np.sin(angles)])
    caps = [(0.5, 0.5, 0.045, x, y, _R) for x, y in tips]
    return _make("star", 1.0, "five-pointed star with thin arms", [(0.5, 0.5, 0.07)], caps)


def _comb() -> HardTarget:
    caps = [(0.1, 0.22, 0.035, 0.9, 0.22, 0.035)]
    caps += [(x, 0.22, _R, x, 0.68, _R) for x in np.linspace(0.12, 0.88, 7)]
    return _make("comb", 0.75, "comb: a bar with seven thin teeth", capsules=caps)


def _fork() -> HardTarget:
    caps = [(0.5, 0.95, 0.03, 0.5, 0.47, 0.035)]  # handle
    caps += [(0.3, 0.47, 0.035, 0.7, 0.47, 0.035)]  # crossbar
    caps += [(x, 0.47, _R, x, 0.06, _R) for x in (0.3, 0.43, 0.57, 0.7)]
    return _make("fork", 1.0, "fork: a handle and four long tines", capsules=caps)


def _hand() -> HardTarget:
    ell = [(0.5, 0.68, 0.17, 0.2)]
    fingers = [(0.36, 0.56, 0.12, 0.32), (0.45, 0.5, 0.36, 0.08), (0.53, 0.5, 0.58, 0.06),
               (0.61, 0.52, 0.76, 0.12), (0.63, 0.74, 0.9, 0.56)]  # fmt: skip
    caps = [(x0, y0, 0.032, x1, y1, 0.026) for x0, y0, x1, y1 in fingers]
    caps += [(0.5, 0.82, 0.1, 0.5, 0.95, 0.1)]  # wrist
    return _make("hand", 1.05, "hand with five spread fingers", capsules=caps, ellipses=ell)


def _quadruped() -> HardTarget:
    ell = [(0.5, 0.38, 0.26, 0.1)]
    legs = [(0.3, 0.4, 0.26, 0.69), (0.38, 0.4, 0.42, 0.69), (0.62, 0.4, 0.6, 0.69),
            (0.7, 0.4, 0.75, 0.69)]  # fmt: skip
    caps = [(x0, y0, 0.035, x1, y1, 0.022) for x0, y0, x1, y1 in legs]
    caps += [(0.26, 0.36, 0.025, 0.05, 0.22, _R)]  # tail
    caps += [(0.72, 0.34, 0.05, 0.84, 0.16, 0.035)]  # neck
    caps += [(0.84, 0.15, 0.06, 0.95, 0.2, 0.035)]  # head and muzzle
    return _make(
        "quadruped", 0.75, "quadruped: body, four legs, tail, neck, head", capsules=caps,
        ellipses=ell,
    )  # fmt: skip


def _letters(name, strokes, aspect=1.0, r=0.045) -> HardTarget:
    caps = [c for s in strokes for c in _polyline(s, r)]
    return _make(name, aspect, f"capital letter {name[-1].upper()}", capsules=caps)


def _crescent() -> HardTarget:
    t = np.linspace(-0.8 * np.pi, 0.8 * np.pi, 25)
    pts = np.column_stack([0.55 + 0.33 * np.cos(t + np.pi), 0.5 + 0.33 * np.sin(t + np.pi)])
    radii = _R + (0.13 - _R) * np.cos(t / 1.6) ** 2
    return _make("crescent", 1.0, "crescent with thin horns", capsules=_polyline(pts, radii))


def _dumbbell() -> HardTarget:
    discs = [(0.2, 0.25, 0.15), (0.8, 0.25, 0.15)]
    return _make(
        "dumbbell", 0.5, "dumbbell: two discs and a thin bar", discs,
        [(0.2, 0.25, _R, 0.8, 0.25, _R)],
    )  # fmt: skip


def _spiral() -> HardTarget:
    t = np.linspace(0.0, 2.6 * np.pi, 60)
    rad = 0.08 + 0.34 * t / t[-1]
    pts = np.column_stack([0.5 + rad * np.cos(t), 0.5 + rad * np.sin(t)])
    radii = 0.05 - (0.05 - _R) * t / t[-1]
    return _make("spiral", 1.0, "spiral arm, narrowing outwards", capsules=_polyline(pts, radii))


def _cross() -> HardTarget:
    caps = [(0.08, 0.5, 0.028, 0.92, 0.5, 0.028), (0.5, 0.08, 0.028, 0.5, 0.92, 0.028)]
    return _make("cross", 1.0, "cross with thin arms", [(0.5, 0.5, 0.05)], caps)


_LETTERS = {
    "letter-e": (
        [[(0.72, 0.12), (0.3, 0.12), (0.3, 0.88), (0.72, 0.88)], [(0.3, 0.5), (0.64, 0.5)]],
        1.0,
    ),
    "letter-m": ([[(0.12, 0.88), (0.12, 0.12), (0.5, 0.7), (0.88, 0.12), (0.88, 0.88)]], 1.0),
    "letter-w": ([[(0.08, 0.12), (0.28, 0.88), (0.5, 0.3), (0.72, 0.88), (0.92, 0.12)]], 1.0),
    "letter-k": ([[(0.25, 0.1), (0.25, 0.9)], [(0.8, 0.1), (0.3, 0.52), (0.8, 0.9)]], 1.0),
}  # fmt: skip

_BUILDERS: dict[str, Callable[[], HardTarget]] = {
    "star": _star,
    "comb": _comb,
    "fork": _fork,
    "hand": _hand,
    "quadruped": _quadruped,
    "crescent": _crescent,
    "dumbbell": _dumbbell,
    "spiral": _spiral,
    "cross": _cross,
    **{n: (lambda n=n, s=s, a=a: _letters(n, s, a)) for n, (s, a) in _LETTERS.items()},
}

#: The hard targets by name.
TARGETS: Mapping[str, HardTarget] = MappingProxyType({n: b() for n, b in _BUILDERS.items()})


def target_names() -> list[str]:
    """The names of :data:`TARGETS`."""
    return list(TARGETS)


def is_target(spec) -> bool:
    """Whether ``spec`` names a hard target (a string in :data:`TARGETS`)."""
    return isinstance(spec, str) and spec in TARGETS


def target_mask(name: str, size: int = 512) -> np.ndarray:
    """The mask of a hard target at width ``size`` px (bool, height set by its aspect).

    Parameters
    ----------
    name : str
        One of :func:`target_names`.
    size : int
        Width in pixels (at least 16).

    Returns
    -------
    ndarray (H, W) bool
    """
    if not is_target(name):
        raise ValueError(f"unknown target {name!r}; choose one of {', '.join(TARGETS)}")
    return TARGETS[name].mask(size)
