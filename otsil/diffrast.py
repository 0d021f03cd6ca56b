"""The differentiable-rasterization baseline: nvdiffrast's antialias pass on a silhouette.

The paper's baseline (§4.1) takes as velocity minus the gradient of an image
loss between the antialiased rendered silhouette and the target mask,
through nvdiffrast (Laine et al. 2020). This module reimplements, in numpy
and float64, the part of nvdiffrast that gives silhouettes a gradient: its
antialiasing pass (``antialias.cu``: discontinuity finder, forward analysis
and gradient kernels).

The pass
--------
Pixel (row ``i``, column ``j``) has its centre at ``(j + 0.5, i + 0.5)``, x
right, y down. For every pixel and its right neighbour, and every pixel and
its down neighbour, whose front-most face ids differ:

1. The pair's *front triangle* is the one of smaller depth at its own pixel
   (background is infinitely far; ties go to the second pixel's face, as in
   nvdiffrast). Its pixel is the *origin* of the pair; ``s = +1`` when that is
   the first (left or top) pixel, ``−1`` otherwise.
2. Along the line through the two centres, the edge of the front triangle
   that the line leaves it through (the largest crossing among the edges
   whose endpoints lie on opposite sides of the line) is taken, at distance
   ``c`` from the origin's centre towards the other centre.
3. The edge counts only if it is a *silhouette edge* — a boundary edge, or
   one whose neighbouring triangle's projection lies on the same side of the
   edge as the triangle's own (it faces the other way) — and it is at least
   45° from the pair's axis (``|Δ across| ≥ |Δ along|``): steeper edges are
   left to the other pair direction; exactly 45° counts in both.
4. If ``−1/16 < c < 1 + 1/16``, ``c`` is clamped to ``[0, 1]`` and with
   ``α = s (½ − c)`` *one* pixel changes: the first when ``α > 0``, else the
   second, by ``α (colour₂ − colour₁)``. Contributions to one pixel add up.

Only ``c`` carries a gradient, through the edge's two projected endpoints
and then through the camera Jacobian (the chain rule, ``Jᵀ``) to the 3D
vertices. As in nvdiffrast, a pair whose ``α`` is saturated (``|α| = ½``,
``c`` at 0 or 1) passes no gradient, nor does one with ``c = ½`` exactly and
``s = +1`` (nvdiffrast tests the bits of ``α``, and ``α = +0.0`` then; with
``s = −1`` it is ``−0.0`` and the gradient from the ``c < ½`` side is kept).

Deviations from nvdiffrast, none of which changes a result: pairs whose two
colours are equal are skipped before the analysis (their blend and their
position gradient are multiplied by the colour difference, zero; for a
binary silhouette that leaves only pairs with one background pixel); the
crossing's derivative has no ``1e-3``-pixel regulariser (float64, and the 45°
rule keeps ``|Δ across|`` at least half the edge length); an edge shared by
more than two triangles is a boundary edge for all of them (nvdiffrast's hash
keeps two of them, whichever come first on the GPU). Signs follow
nvdiffrast's sign-bit test: a zero wing area counts as positive.

Consequences: gradients live on the current silhouette boundary only, and
nothing in them depends on the target where the target is more than one
pixel from the rendered silhouette — the vanishing-gradient failure the
paper builds on. (With an image loss the gradient is not zero there: the
rendered boundary still pulls inwards, towards an empty image.) Only the
triangle at the pixel centre is examined, so when faces are a pixel wide or
less the one at a boundary pixel's centre seldom owns the contour edge, and
that boundary pixel gets no gradient (how often, on a fine mesh:
``benchmarks/bench_diffrast.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from otsil.camera import Camera
from otsil.estimator import Target, VelocityEstimate, register
from otsil.mesh import Mesh
from otsil.raster import Raster, rasterize_screen, screen_input

__all__ = [
    "AAContext",
    "DiffRast",
    "LOSSES",
    "antialias",
    "antialias_backward",
    "antialias_screen",
    "image_loss",
    "opposite_vertices",
    "silhouette_loss_and_gradient",
]

LOSSES = ("l2", "l1")
#: nvdiffrast accepts crossings this far outside the segment (then clamps them).
_CROSSING_SLACK = 1.0 / 16.0


@dataclass(frozen=True, eq=False)
class AAContext:
    """What the antialias pass found: one row per pixel pair it blended.

    Attributes
    ----------
    shape : (H, W)
        Image size.
    pixel0, pixel1 : ndarray, shape (K,)
        Flat indices ``i * W + j`` of the pair: first (left or top) and second
        (right or bottom) pixel.
    down : ndarray, shape (K,), bool
        Vertical pair (``pixel1 = pixel0 + W``) rather than horizontal.
    origin : ndarray, shape (K,)
        The pixel whose front-most face is the pair's front triangle.
    face : ndarray, shape (K,)
        The front triangle.
    edge : ndarray, shape (K, 2)
        Vertex indices of its silhouette edge (corners ``k+1, k+2`` of ``face``).
    crossing : ndarray, shape (K,)
        Where the edge crosses the segment, from the origin's centre towards
        the other centre, clamped to ``[0, 1]``.
    alpha : ndarray, shape (K,)
        Blend weight ``s (½ − crossing)``.
    pixel : ndarray, shape (K,)
        The pixel that changes: ``pixel0`` when ``alpha > 0``, else ``pixel1``.
    delta : ndarray, shape (K, C)
        Colour of ``pixel1`` minus colour of ``pixel0``.
    uv : ndarray, shape (V, 2)
        Projected vertex positions the pass used (pixels).
    raster : Raster
        The rasterization the pass ran on.
    """

    shape: tuple[int, int]
    pixel0: np.ndarray
    pixel1: np.ndarray
    down: np.ndarray
    origin: np.ndarray
    face: np.ndarray
    edge: np.ndarray
    crossing: np.ndarray
    alpha: np.ndarray
    pixel: np.ndarray
    delta: np.ndarray
    uv: np.ndarray
    raster: Raster

    @property
    def n_pairs(self) -> int:
        """Number of blended pixel pairs (silhouette-edge pairs)."""
        return int(self.pixel0.size)


def opposite_vertices(faces) -> np.ndarray:
    """For each face and edge, the far vertex of the triangle across that edge.

    Edge ``k`` of face ``f`` joins corners ``k+1`` and ``k+2`` (mod 3), the one
    opposite corner ``k``. Build this once per connectivity and pass it to
    :func:`antialias` to skip the work on later calls.

    Parameters
    ----------
    faces : array_like, shape (F, 3)

    Returns
    -------
    ndarray, shape (F, 3), int64
        ``opp[f, k]`` is the corner of the other face on edge ``k`` not on that
        edge, or -1 when the edge is a boundary edge, is shared by more than
        two faces, or ``f`` repeats a vertex.

    Examples
    --------
    >>> opposite_vertices([[0, 1, 2], [2, 1, 3]]).tolist()
    [[3, -1, -1], [-1, -1, 0]]
    """
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {f.shape}")
    f = f.astype(np.int64)
    n_f = len(f)
    opp = np.full(3 * n_f, -1, dtype=np.int64)  # half-edge h = 3 f + k
    if n_f == 0:
        return opp.reshape(0, 3)
    a = f[:, [1, 2, 0]].ravel()
    b = f[:, [2, 0, 1]].ravel()
    apex = f.ravel()
    good = np.repeat((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0]), 3)
    h = np.flatnonzero(good)
    n_v = int(f.max()) + 1
    key = np.minimum(a[h], b[h]) * n_v + np.maximum(a[h], b[h])
    order = np.argsort(key, kind="stable")
    h, key = h[order], key[order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    count = np.diff(np.r_[start, key.size])
    pair = start[count == 2]  # manifold edges: exactly two half-edges
    h0, h1 = h[pair], h[pair + 1]
    opp[h0] = apex[h1]
    opp[h1] = apex[h0]
    return opp.reshape(n_f, 3)


def antialias(
    mesh: Mesh, camera: Camera, *, color=None, opposite=None
) -> tuple[np.ndarray, AAContext]:
    """The antialiased silhouette (or colour image) of a mesh, nvdiffrast-style.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera
    color : array_like, shape (H, W) or (H, W, C), optional
        Image to antialias; defaults to the binary silhouette (1 inside, 0 outside).
    opposite : ndarray, shape (F, 3), optional
        :func:`opposite_vertices` of ``mesh.faces``, when already at hand.

    Returns
    -------
    image : ndarray, shape (H, W) (or (H, W, C) with a colour input), float64
    context : AAContext
        Input to :func:`antialias_backward`.

    Examples
    --------
    >>> from otsil import Camera, Mesh
    >>> quad = Mesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    >>> image, ctx = antialias(quad, Camera.look_at((0, 0, 3), resolution=32, orthographic=True))
    >>> bool(image.min() >= 0.0), bool(0 < image.sum() < 32 * 32), ctx.n_pairs > 0
    (True, True, True)
    """
    uv, depth, shape, perspective = screen_input(mesh, camera)
    return antialias_screen(
        uv, depth, mesh.faces, shape, perspective=perspective, color=color, opposite=opposite
    )


def antialias_screen(
    uv,
    depth,
    faces,
    shape: tuple[int, int],
    *,
    perspective: bool = True,
    color=None,
    opposite=None,
) -> tuple[np.ndarray, AAContext]:
    """:func:`antialias` for triangles given by projected positions and depths.

    Parameters
    ----------
    uv : array_like, shape (V, 2)
        Vertex positions in pixels.
    depth : array_like, shape (V,)
        Vertex camera depths (only their order matters here).
    faces : array_like, shape (F, 3)
    shape : (H, W)
    perspective : bool
        As in :func:`otsil.raster.rasterize_screen`.
    color, opposite
        As in :func:`antialias`.

    Returns
    -------
    image : ndarray
    context : AAContext
    """
    raster = rasterize_screen(uv, depth, faces, shape, perspective=perspective)
    uv = np.asarray(uv, dtype=np.float64)
    faces = np.asarray(faces).astype(np.int64)
    h, w = raster.mask.shape
    colour, squeeze = _check_color(color, raster.mask)
    if opposite is None:
        opposite = opposite_vertices(faces)
    else:
        opposite = np.asarray(opposite)
        if opposite.shape != faces.shape:
            raise ValueError(
                f"opposite must have shape {faces.shape} like the faces, got {opposite.shape}; "
                "build it with opposite_vertices(faces)"
            )

    fid2 = raster.face_id
    col = colour if colour.ndim == 3 else colour[:, :, None]
    # Discontinuities: neighbours with different face ids. Pairs of equal
    # colour are dropped here; their blend and gradient carry a zero factor.
    across_x = (fid2[:, :-1] != fid2[:, 1:]) & np.any(col[:, :-1] != col[:, 1:], axis=2)
    across_y = (fid2[:-1] != fid2[1:]) & np.any(col[:-1] != col[1:], axis=2)
    hx = np.flatnonzero(across_x)
    hx = hx // max(w - 1, 1) * w + hx % max(w - 1, 1)
    vy = np.flatnonzero(across_y)  # row-major over (H-1, W): already flat indices
    p0 = np.concatenate([hx, vy])
    down = np.concatenate([np.zeros(hx.size, bool), np.ones(vy.size, bool)])
    p1 = p0 + np.where(down, w, 1)
    fid = fid2.ravel()
    z = raster.depth.ravel()
    flat = col.reshape(h * w, -1)

    # Front triangle: smaller depth; background (inf) loses; ties to pixel1.
    second = ~(z[p0] < z[p1])
    origin = np.where(second, p1, p0)
    face = fid[origin]
    s = np.where(second, -1.0, 1.0)
    corner = faces[face]  # (K, 3)
    cx = (origin % w + 0.5)[:, None]
    cy = (origin // w + 0.5)[:, None]
    x = uv[corner, 0] - cx
    y = uv[corner, 1] - cy
    far = opposite[face]
    far = np.where(far >= 0, far, corner)  # no neighbour: the wing is the triangle itself
    ox = uv[far, 0] - cx
    oy = uv[far, 1] - cy

    n1, n2 = [1, 2, 0], [2, 0, 1]  # edge k joins corners k+1 and k+2
    own = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    wing = (x[:, n1] - ox) * (y[:, n2] - oy) - (x[:, n2] - ox) * (y[:, n1] - oy)
    silhouette = np.signbit(wing) == np.signbit(own)[:, None]

    # Rotate vertical pairs so the pair's axis is x.
    along = np.where(down[:, None], y, x)
    across = np.where(down[:, None], x, y)
    da = along[:, n2] - along[:, n1]
    dc = across[:, n2] - across[:, n1]
    crosses = np.signbit(across[:, n1]) != np.signbit(across[:, n2])
    num = along[:, n1] * dc - across[:, n1] * da
    with np.errstate(divide="ignore", invalid="ignore"):
        hit = np.where(crosses, s[:, None] * num / np.where(crosses, dc, 1.0), -np.inf)
    k = np.argmax(hit, axis=1)
    rows = np.arange(k.size)
    c = hit[rows, k]
    ok = (
        silhouette[rows, k]
        & (np.abs(dc[rows, k]) >= np.abs(da[rows, k]))
        & (c > -_CROSSING_SLACK)
        & (c < 1.0 + _CROSSING_SLACK)
    )
    sel = np.flatnonzero(ok)
    k, c = k[sel], np.clip(c[sel], 0.0, 1.0)
    p0, p1, down, origin, face, s = (t[sel] for t in (p0, p1, down, origin, face, s))
    edge = np.stack([faces[face, np.take(n1, k)], faces[face, np.take(n2, k)]], axis=1)
    alpha = s * (0.5 - c)
    pixel = np.where(alpha > 0, p0, p1)
    delta = flat[p1] - flat[p0]

    out = flat.copy()
    change = alpha[:, None] * delta
    for ch in range(out.shape[1]):
        out[:, ch] += np.bincount(pixel, weights=change[:, ch], minlength=h * w)
    image = out.reshape(h, w) if squeeze else out.reshape(colour.shape)
    ctx = AAContext((h, w), p0, p1, down, origin, face, edge, c, alpha, pixel, delta, uv, raster)
    return image, ctx


def antialias_backward(context: AAContext, grad_image) -> np.ndarray:
    """Gradient of a function of the antialiased image with respect to the projected vertices.

    Parameters
    ----------
    context : AAContext
        From :func:`antialias` or :func:`antialias_screen`.
    grad_image : array_like, shape (H, W) or (H, W, C)
        Derivative of the function with respect to the antialiased image.

    Returns
    -------
    ndarray, shape (V, 2)
        Its derivative with respect to ``context.uv``. Only the endpoints of
        blended silhouette edges are nonzero.

    Notes
    -----
    In the pair's frame (origin's centre at 0, axis along x), the edge
    ``(x₁, y₁)–(x₂, y₂)`` crosses the axis at ``x* = (x₁y₂ − x₂y₁)/(y₂ − y₁)``,
    and ``α = s/2 − x*`` (``c = s x*``). With ``g`` the incoming gradient at the
    changed pixel, ``∂/∂x* = −g·Δcolour``, and ``∂x*/∂x₁ = y₂/Δy``,
    ``∂x*/∂x₂ = −y₁/Δy``, ``∂x*/∂y₁ = (x₁ − x₂) y₂/Δy²``,
    ``∂x*/∂y₂ = (x₂ − x₁) y₁/Δy²``.
    """
    h, w = context.shape
    g = np.asarray(grad_image, dtype=np.float64)
    n_ch = context.delta.shape[1]
    if g.size != h * w * n_ch or g.shape[:2] != (h, w):
        raise ValueError(
            f"grad_image must have the antialiased image's shape {(h, w)} "
            f"({n_ch} channels), got {g.shape}"
        )
    g = g.reshape(h * w, n_ch)
    dd = np.einsum("kc,kc->k", g[context.pixel], context.delta)
    a = context.alpha
    # nvdiffrast skips a pair when the float bits of alpha are zero: +0.0, not −0.0.
    live = np.flatnonzero(((a != 0) | np.signbit(a)) & (np.abs(a) < 0.5) & (dd != 0))
    uv = context.uv
    out = np.zeros_like(uv)
    if live.size == 0:
        return out
    dd = dd[live]
    e = context.edge[live]
    o = context.origin[live]
    dn = context.down[live]
    centre = np.column_stack([o % w + 0.5, o // w + 0.5])
    q1 = uv[e[:, 0]] - centre
    q2 = uv[e[:, 1]] - centre
    ax = np.where(dn, 1, 0)  # the pair's axis in (u, v)
    rows = np.arange(live.size)
    x1, y1 = q1[rows, ax], q1[rows, 1 - ax]
    x2, y2 = q2[rows, ax], q2[rows, 1 - ax]
    dy = y2 - y1
    gx = -dd  # ∂/∂x*
    g1 = np.empty((live.size, 2))
    g2 = np.empty((live.size, 2))
    g1[rows, ax] = gx * y2 / dy
    g2[rows, ax] = -gx * y1 / dy
    g1[rows, 1 - ax] = gx * (x1 - x2) * y2 / dy**2
    g2[rows, 1 - ax] = gx * (x2 - x1) * y1 / dy**2
    n_v = len(uv)
    for col in (0, 1):
        out[:, col] = np.bincount(e[:, 0], weights=g1[:, col], minlength=n_v) + np.bincount(
            e[:, 1], weights=g2[:, col], minlength=n_v
        )
    return out


def image_loss(
    image: np.ndarray, target: np.ndarray, loss: Literal["l2", "l1"] = "l2"
) -> tuple[float, np.ndarray]:
    """Sum over pixels of ``(image − target)²`` (``"l2"``) or ``|image − target|`` (``"l1"``).

    Returns the loss and its derivative with respect to ``image`` (for
    ``"l1"``, ``sign(image − target)``, zero where they are equal).
    """
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    r = image - target
    if loss == "l2":
        return float(np.sum(r * r)), 2.0 * r
    return float(np.sum(np.abs(r))), np.sign(r)


def silhouette_loss_and_gradient(
    mesh: Mesh,
    camera: Camera,
    target_mask,
    loss: Literal["l2", "l1"] = "l2",
    *,
    opposite=None,
) -> tuple[float, np.ndarray]:
    """Image loss between the antialiased silhouette and a target mask, and its vertex gradient.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera
    target_mask : array_like, shape (H, W)
        Binary target at the camera's resolution (bool, or numeric 0/1).
    loss : {"l2", "l1"}
        Squared L2 (default) or L1 distance, summed over pixels.
    opposite : ndarray, optional
        :func:`opposite_vertices` of ``mesh.faces``.

    Returns
    -------
    loss : float
    grad : ndarray, shape (V, 3)
        ∂loss/∂vertices (the chain rule through the camera Jacobian). The
        baseline's velocity is ``−grad``.

    Raises
    ------
    ValueError
        If the target is not binary or its shape is not the camera's (H, W).

    Examples
    --------
    >>> from otsil import Camera, Mesh
    >>> quad = Mesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    >>> cam = Camera.look_at((0, 0, 3), resolution=32)
    >>> value, grad = silhouette_loss_and_gradient(quad, cam, np.zeros((32, 32), bool))
    >>> grad.shape, bool(value > 0)
    ((4, 3), True)
    """
    target = _check_target(target_mask, camera)
    value, grad, _, _ = _loss_and_gradient(mesh, camera, target, loss, opposite)
    return value, grad


def _loss_and_gradient(mesh, camera, target, loss, opposite, clock=None):
    t0 = time.perf_counter()
    image, ctx = antialias(mesh, camera, opposite=opposite)
    t1 = time.perf_counter()
    value, dimage = image_loss(image, target, loss)
    guv = antialias_backward(ctx, dimage)
    t2 = time.perf_counter()
    grad = np.zeros_like(mesh.vertices)
    touched = np.flatnonzero(np.any(guv != 0, axis=1))
    if touched.size:
        jac = camera.jacobian(mesh.vertices[touched])
        grad[touched] = np.einsum("nk,nkc->nc", guv[touched], jac)
    t3 = time.perf_counter()
    if clock is not None:
        clock.update(sample=t1 - t0, transport=t2 - t1, lift=t3 - t2)
    return value, grad, image, ctx


@register
@dataclass(frozen=True)
class DiffRast:
    """Differentiable-rasterization baseline: velocity ``= −∂loss/∂vertices`` (paper §4.1).

    A :class:`otsil.estimator.VelocityEstimator` (not a transport strategy):
    the loss is the L2 (or L1) distance between the nvdiffrast-style
    antialiased silhouette (:func:`antialias`) and the target mask. Used by
    :func:`otsil.morph` with ``strategy="diffrast"`` and the same integrators
    as the transport strategies.

    Parameters
    ----------
    loss : {"l2", "l1"}

    Notes
    -----
    :class:`VelocityEstimate` fields: ``cost`` is the loss, ``n_samples`` the
    number of blended pixel pairs, ``n_targets`` the target's pixel count;
    ``seconds["sample"]`` is rasterization and antialiasing,
    ``["transport"]`` the loss and its image-space gradient, ``["lift"]`` the
    chain rule through the camera; ``transport``, ``samples`` and
    ``warm_start`` are None. The velocity is the true negative gradient (no
    pseudo-inverse lift); ``solver`` and ``warm_start`` are ignored.
    """

    name: ClassVar[str] = "diffrast"
    summary: ClassVar[str] = "differentiable-rasterization baseline, no transport"
    loss: Literal["l2", "l1"] = "l2"

    def __post_init__(self):
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")

    def velocity(
        self,
        mesh: Mesh,
        camera: Camera,
        target,
        *,
        solver: str = "auto",
        warm_start: Any = None,
        **options,
    ) -> VelocityEstimate:
        """Negative gradient of the antialiased silhouette loss, for one view."""
        if options:
            raise TypeError(
                f"the diffrast baseline takes no transport options, got {', '.join(options)}"
            )
        mask = Target.coerce(target).mask
        if mask is None:
            raise ValueError("the diffrast baseline needs a target mask, not (points, masses)")
        mask = _check_target(mask, camera)
        seconds: dict[str, float] = {}
        value, grad, _, ctx = _loss_and_gradient(mesh, camera, mask, self.loss, None, seconds)
        return VelocityEstimate(
            velocity=-grad,
            cost=value,
            n_samples=ctx.n_pairs,
            n_targets=int(np.count_nonzero(mask)),
            seconds=seconds,
        )


# -- helpers -------------------------------------------------------------------


def _check_target(target_mask, camera: Camera) -> np.ndarray:
    from otsil.metrics import check_mask

    m = check_mask(target_mask, "target mask")
    if m.shape != (camera.height, camera.width):
        raise ValueError(
            f"target mask has shape {m.shape} but the camera renders "
            f"{(camera.height, camera.width)}; resize the mask or use camera.with_resolution"
        )
    return m.astype(np.float64)


def _check_color(color, mask: np.ndarray) -> tuple[np.ndarray, bool]:
    if color is None:
        return mask.astype(np.float64), True
    c = np.asarray(color, dtype=np.float64)
    if c.shape[:2] != mask.shape or c.ndim not in (2, 3):
        raise ValueError(
            f"color must have shape {mask.shape} or {mask.shape} + (C,), got {c.shape}"
        )
    if not np.all(np.isfinite(c)):
        raise ValueError("color must be finite; remove NaN or infinite values")
    return c, c.ndim == 2
