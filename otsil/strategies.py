"""Source sampling strategies and their lifting operators (paper §3.2, Eq. 9–14).

A strategy turns the source mesh, seen by a camera, into a discrete 2D
distribution ``S(θ)`` (positions in that camera's pixel units, masses summing
to one, a cost exponent p) and a sparse lifting operator 𝔏 of shape
(3V, 2N) taking stacked per-sample image vectors ``[u₀x, u₀y, u₁x, …]`` to
stacked vertex vectors ``[v₀x, v₀y, v₀z, v₁x, …]``.

Two lifts, one switch (``lift=``), the choice kept in
:func:`otsil.camera.backprojection_matrices`:

``"transpose"``
    𝔏 is the transpose of the Jacobian of the sample positions with respect
    to the vertex positions (for vertices and centroids, exactly): it maps the
    transport gradient ∂W/∂x to the true gradient ∂W/∂θ.
``"pinv"`` (default)
    𝔏 maps an image-space *velocity* of each sample (pixels) to a world-space
    velocity of the vertices: each vertex takes the mean of the velocities
    attached to it, backprojected with the pseudo-inverse J⁺ (the smallest
    world motion with that image motion). A uniform image translation lifts
    to vertex motions whose projections move by that translation. The
    velocity of sample i is ``−∇ᵢW / (p aᵢ)``: for p = 2 the displacement to its
    barycentric target ŷᵢ − xᵢ, for p = 1 the mean unit direction of its mass.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, aslinearoperator

from otsil.camera import DEFAULT_LIFT, LIFT_MODES, Camera, backprojection_matrices
from otsil.mesh import Mesh

__all__ = [
    "Samples",
    "Strategy",
    "Vertices",
    "Centroids",
    "Pixels",
    "PixelsW1",
    "PixelsW2",
    "STRATEGIES",
    "make_strategy",
    "VelocityEstimate",
    "vertex_velocity",
    "image_velocity",
    "Target",
]

Lift = Literal["pinv", "transpose"]


@dataclass(frozen=True, eq=False)
class Samples:
    """A source distribution and the operator that lifts its motions to vertices.

    Attributes
    ----------
    positions : ndarray, shape (N, 2)
        Sample positions in the camera's pixel units.
    masses : ndarray, shape (N,)
        Non-negative, summing to one.
    p : int
        Cost exponent the strategy transports with.
    lift : scipy.sparse matrix or LinearOperator, shape (3V, 2N)
        Lifting operator 𝔏 (see the module docstring).
    lift_mode : str
        ``"pinv"`` or ``"transpose"``.
    """

    positions: np.ndarray
    masses: np.ndarray
    p: int
    lift: Any
    lift_mode: str

    @property
    def n(self) -> int:
        return len(self.positions)


@dataclass(frozen=True, eq=False)
class VelocityEstimate:
    """One view's velocity estimate (Eq. 7) and what it cost.

    Attributes
    ----------
    velocity : ndarray, shape (V, 3)
        Descent direction for the vertices (minus a gradient, up to the lift).
    cost : float
        Transport cost W_p^p between source samples and target.
    n_samples, n_targets : int
        Sizes of the two distributions.
    seconds : dict
        Wall time of the stages ``sample``, ``transport``, ``lift``.
    transport : TransportResult or None
        The solve, whose ``state`` warm-starts the next one.
    samples : Samples or None
    """

    velocity: np.ndarray
    cost: float
    n_samples: int
    n_targets: int
    seconds: dict[str, float]
    transport: Any = None
    samples: Samples | None = None


def _check_lift(lift: str) -> None:
    if lift not in LIFT_MODES:
        raise ValueError(f"lift must be one of {LIFT_MODES}, got {lift!r}")


def _check_cell(cell: float, name: str = "source_cell", unit: str = " of pixels") -> None:
    if not (np.isfinite(cell) and cell >= 0):
        raise ValueError(f"{name} must be a non-negative number{unit}, got {cell!r}")


def _sparse_blocks(blocks, rows_vertex, cols_sample, weight, shape) -> sp.spmatrix:
    """Assemble 3×2 blocks ``weight[e] * blocks[e]`` at (vertex, sample) pairs.

    When every sample owns the same number g of consecutive entries (vertices:
    g = 1, centroids: g = 3) the CSC arrays are laid out directly, which is
    several times faster than a COO build on 10⁵ faces.
    """
    vals = blocks * weight[:, None, None]
    n = shape[1] // 2
    g = len(cols_sample) // n if n else 0
    if n and g * n == len(cols_sample) and np.array_equal(cols_sample, np.repeat(np.arange(n), g)):
        data = vals.reshape(n, g, 3, 2).transpose(0, 3, 1, 2).ravel()
        rows = 3 * rows_vertex.reshape(n, 1, g, 1) + np.arange(3)
        indices = np.broadcast_to(rows, (n, 2, g, 3)).ravel()
        indptr = np.arange(0, 6 * g * n + 1, 3 * g)
        return sp.csc_matrix((data, indices, indptr), shape=shape)
    rows = np.broadcast_to(3 * rows_vertex[:, None, None] + np.arange(3)[:, None], blocks.shape)
    cols = np.broadcast_to(2 * cols_sample[:, None, None] + np.arange(2), blocks.shape)
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=shape)


class Strategy:
    """Base class: a way to sample the source mesh into a 2D distribution.

    Subclasses set ``name`` (the registry key) and ``p`` and implement
    :meth:`sample`; defining the class registers it in :data:`STRATEGIES`.
    """

    name: ClassVar[str] = ""
    p: ClassVar[int] = 2
    lift: str

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.name:
            STRATEGIES[cls.name] = cls

    def sample(self, mesh: Mesh, camera: Camera) -> Samples:
        raise NotImplementedError

    def solver_options(self, solver: str) -> dict:
        """Transport options this strategy adds for ``solver`` (the caller's override them):
        ``source_cell`` and ``relative_blur`` for the auto solver where the strategy has
        those fields."""
        if solver != "auto":
            return {}
        fields = ("source_cell", "relative_blur")
        return {k: getattr(self, k) for k in fields if getattr(self, k, 0.0)}

    def velocity(
        self,
        mesh: Mesh,
        camera: Camera,
        target,
        *,
        solver: str = "auto",
        warm_start=None,
        **transport_options,
    ) -> VelocityEstimate:
        """Sample, transport to ``target``, lift: Eq. 7 for one view."""
        from otsil.ot import transport

        y, b = _target_distribution(target)
        t0 = time.perf_counter()
        samples = self.sample(mesh, camera)
        t1 = time.perf_counter()
        result = transport(
            samples.positions,
            samples.masses,
            y,
            b,
            p=samples.p,
            solver=solver,
            warm_start=warm_start,
            return_plan=False,  # the lift needs gradients only
            **{**self.solver_options(solver), **transport_options},
        )
        t2 = time.perf_counter()
        u = image_velocity(result.gradient, samples.masses, samples.p, samples.lift_mode)
        velocity = np.asarray(samples.lift @ u.ravel()).reshape(-1, 3)
        t3 = time.perf_counter()
        return VelocityEstimate(
            velocity=velocity,
            cost=result.cost,
            n_samples=samples.n,
            n_targets=len(y),
            seconds={"sample": t1 - t0, "transport": t2 - t1, "lift": t3 - t2},
            transport=result,
            samples=samples,
        )


STRATEGIES: dict[str, type[Strategy]] = {}


def image_velocity(gradient: np.ndarray, masses: np.ndarray, p: int, lift: str) -> np.ndarray:
    """Per-sample image vectors fed to the lift: ``−∇W`` or the velocity ``−∇ᵢW / (p aᵢ)``.

    With the transpose lift the input is the plain negative gradient, so that
    ``𝔏 (−∇ₓW) = −∇_θW``; with the pseudo-inverse lift it is the per-sample
    velocity in pixels (samples of zero mass get zero).
    """
    g = np.asarray(gradient, dtype=np.float64)
    if lift == "transpose":
        return -g
    scale = np.divide(1.0, p * masses, out=np.zeros_like(masses), where=masses > 0)
    return -g * scale[:, None]


@dataclass(frozen=True, eq=False)
class Target:
    """A target silhouette: its mask (when known) and its distribution T(I) (Eq. 8)."""

    points: np.ndarray
    masses: np.ndarray
    mask: np.ndarray | None = None

    @classmethod
    def from_mask(cls, mask) -> Target:
        from otsil.distribution import mask_to_points

        points, masses = mask_to_points(mask)
        return cls(points, masses, np.asarray(mask, dtype=bool))

    @classmethod
    def coerce(cls, target) -> Target:
        """A Target from a Target, a boolean mask, or a ``(points, masses)`` pair."""
        if isinstance(target, Target):
            return target
        if isinstance(target, tuple) and len(target) == 2:
            y, b = (np.asarray(t, dtype=np.float64) for t in target)
            return cls(y, b)
        return cls.from_mask(target)


def _target_distribution(target) -> tuple[np.ndarray, np.ndarray]:
    t = Target.coerce(target)
    return t.points, t.masses


@dataclass(frozen=True)
class Vertices(Strategy):
    """Projected vertices, uniform mass, p = 2 (Eq. 11–12).

    Each sample lifts to its own vertex: 𝔏 is block diagonal with the 3×2
    backprojection matrix of each vertex.

    Parameters
    ----------
    lift : {"pinv", "transpose"}
        Backprojection of each vertex's image motion (see :class:`Centroids`).
    source_cell : float
        Cell size of the auto solver's binning of the samples, as for
        :class:`Centroids` (default 2 px; 0: solve on the samples). Measured on
        the vertices of Armadillo against Suzanne at 1024²: transport 0.26 s
        instead of 0.31 s, cost within 0.2% and smoothed-gradient cosine 0.9999.
    relative_blur : float
        The auto solver's ε-scaling stops once the blur is below this fraction
        of the current W2 (:func:`otsil.multiscale.solve_multiscale`; 0: always
        down to its ``blur``), as for :class:`Centroids`.
    """

    name: ClassVar[str] = "vertices"
    p: ClassVar[int] = 2
    lift: str = DEFAULT_LIFT
    source_cell: float = 2.0
    relative_blur: float = 0.05

    def __post_init__(self):
        _check_lift(self.lift)
        _check_cell(self.source_cell)
        _check_cell(self.relative_blur, "relative_blur", "")

    def sample(self, mesh: Mesh, camera: Camera) -> Samples:
        v = mesh.vertices
        uv, _ = camera.project(v)
        n = len(v)
        blocks = backprojection_matrices(camera.jacobian(v), self.lift)
        idx = np.arange(n)
        lift = _sparse_blocks(blocks, idx, idx, np.ones(n), (3 * n, 2 * n))
        return Samples(uv, np.full(n, 1.0 / n), self.p, lift, self.lift)


@dataclass(frozen=True)
class Centroids(Strategy):
    """Projected face centroids, p = 2 (Eq. 13–14).

    Parameters
    ----------
    weights : {"uniform", "area"}
        Sample masses: uniform (the paper) or proportional to each face's
        projected area (the silhouette's density, counting front and back).
        Masses are held fixed when differentiating.
    lift : {"pinv", "transpose"}
        ``transpose``: each sample's backprojected vector goes to its face's
        three vertices with weight 1/3 — the chain rule, since a centroid
        moves by one third of each corner's motion. ``pinv``: each vertex
        takes the mean over its adjacent faces (``1/|T|`` of Eq. 14 with T the
        faces around the vertex), so uniform motions are reproduced.
    source_cell : float
        At the final blur the auto solver keeps the samples on square cells of
        this many pixels, each sample moving with its cell
        (:func:`otsil.multiscale.solve_multiscale`); 0 solves on the samples
        themselves. Default 2: on Armadillo → Suzanne at 1024² (centroids, 100
        iterations) the same IoU to 1e-4 at every iteration checked, the same
        mesh quality, and the transport in 0.28 s instead of 0.51 s.
    relative_blur : float
        The auto solver's ε-scaling stops at the first blur below this fraction
        of the current W2, never below its ``blur`` (0: always down to
        ``blur``). While the mass travels far the velocity field needs no finer
        blur (the entropic bias of the cost is about (σ/W)², 0.25% at 0.05).
        Default 0.05: on Armadillo → Suzanne at 1024² (100 iterations) the IoU
        at iterations 10/25/50/100 moved by at most 4e-4 for centroids and
        vertices; on the 50k-point benchmark against a 1024² mask, 85 px away,
        it takes the solve from 0.24 to 0.10 CPU s (cost +0.2%).
    """

    name: ClassVar[str] = "centroids"
    p: ClassVar[int] = 2
    lift: str = DEFAULT_LIFT
    weights: Literal["uniform", "area"] = "uniform"
    source_cell: float = 2.0
    relative_blur: float = 0.05

    def __post_init__(self):
        _check_lift(self.lift)
        if self.weights not in ("uniform", "area"):
            raise ValueError(f"weights must be 'uniform' or 'area', got {self.weights!r}")
        _check_cell(self.source_cell)
        _check_cell(self.relative_blur, "relative_blur", "")

    def sample(self, mesh: Mesh, camera: Camera) -> Samples:
        v, f = mesh.vertices, mesh.faces
        n_f, n_v = len(f), len(v)
        centroids = (v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]) / 3  # as v[f].mean(1), 2x faster
        uv, _ = camera.project(centroids)
        if self.weights == "area":
            corners, _ = camera.project(v)
            c = corners[f]
            e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
            area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            if area.sum() <= 0:
                raise ValueError("every face projects to zero area; use weights='uniform'")
            masses = area / area.sum()
        else:
            masses = np.full(n_f, 1.0 / n_f)
        blocks = backprojection_matrices(camera.jacobian(centroids), self.lift)
        vert = f.ravel()
        sample = np.repeat(np.arange(n_f), 3)
        if self.lift == "transpose":
            weight = np.full(3 * n_f, 1.0 / 3.0)
        else:
            valence = np.bincount(vert, minlength=n_v)
            weight = 1.0 / valence[vert]
        lift = _sparse_blocks(blocks[sample], vert, sample, weight, (3 * n_v, 2 * n_f))
        return Samples(uv, masses, self.p, lift, self.lift)


#: Plan choices of the pixel strategy (see :class:`Pixels`).
PIXEL_PLANS = ("solver", "relay")
#: Face-averaging rules of the pixel strategy's lift (see :class:`Pixels`).
PIXEL_AVERAGES = ("all", "moving", "sum")


@dataclass(frozen=True, eq=False)
class _PixelFragments:
    """The rendered source silhouette: samples, and every (sample, face) pair of Eq. 10."""

    positions: np.ndarray  # (N, 2) in the transport camera's pixel units
    sample_of_pixel: np.ndarray  # (H·W,) sample index of each rendering pixel, -1 outside
    shape: tuple[int, int]  # rendering (H, W)
    scale: np.ndarray  # transport pixels per rendering pixel, (sx, sy)
    sample: np.ndarray  # (K,) sample of each fragment
    face: np.ndarray  # (K,) face of each fragment
    blocks: np.ndarray  # (K, 3, 2) backprojection at the fragment's point


@dataclass(frozen=True)
class Pixels(Strategy):
    """Pixel centres of the rendered source silhouette, uniform mass (Eq. 9–10).

    The defaults (``p=2, average="sum"``) are otsil's choice, not the paper's:
    the paper's Eq. 9–10 transport the pixels with W1 and pool them by face
    means, which is :class:`PixelsW1` (``"pixels-w1"``). On Armadillo →
    Suzanne at 1024² with Large Steps, this default reaches IoU 0.829 / 0.846 /
    0.905 / 0.947 / 0.977 at iterations 10 / 25 / 50 / 100 / 200 (0.8 first at
    iteration 3, 0.95 at 101; 0.29 CPU s per iteration), meeting issue 6's
    acceptance (0.8 within 50, 0.95 by 200), where the paper's W1 version
    plateaus: 0.805 / 0.771 / 0.782 / 0.810 / 0.806 (``docs/results.md``,
    metamorphosis). W2 gives a unique plan and barycentric velocities that
    shrink as the silhouettes meet; W1 moves every pixel outside the overlap
    at unit speed. The sum pooling makes the velocity's size grow with the
    pixels per face: use it with a scale-free integrator (Large Steps, Adam),
    or a step size tuned for it with plain gradient descent.

    Parameters
    ----------
    lift : {"pinv", "transpose"}
        How each pixel's vector is backprojected at each face in its visual
        cone, at that face's depth there.
    resolution : int or (W, H) or None
        Rendering resolution of the source silhouette; the paper uses 128²
        to 512² and finds the coarser ones converge faster (Fig. 2). Default
        256, or the camera's own resolution when that is coarser; None always
        renders at the camera's resolution. Sample positions
        are always given in the camera's pixel units, so they compare with
        its target (see :meth:`velocity` for how the target is pooled).
    p : {1, 2}
        Cost exponent, default 2. 1 is the paper's (Eq. 10 uses ∇W¹): each pixel outside
        the overlap moves at unit speed, whatever its distance, and at the
        plateau (IoU ≈ 0.8) the lifted W1 velocity no longer lowers W1. 2
        transports the same samples quadratically: a unique plan and
        barycentric velocities ŷᵢ − xᵢ that shrink as the shapes meet.
    plan : {"solver", "relay"}
        Which W1 subgradient to lift (p = 1 only; the W1 plan is not unique
        where the silhouettes overlap). ``"solver"``: the plan the solver
        returns, which keeps the overlap's shared mass in place
        (:func:`otsil.w1.common_mass_reduction`), so only pixels outside the
        target move. ``"relay"``: every source pixel a transport segment passes
        through relays up to its own mass along it (see Notes).
    average : {"all", "moving", "sum"}
        How Eq. 10 pools pixels into faces and faces into vertices, default
        ``"sum"``. ``"all"`` (the paper's, with :class:`PixelsW1`):
        each face takes the mean over the pixels in its cone, each vertex the
        mean over its adjacent faces that received any. ``"moving"``: the same
        counting only pixels with a nonzero velocity (and faces that received
        one), so a face half over stationary pixels moves at the speed of its
        moving ones. ``"sum"``: Eq. 10 as printed — a face's velocity is the
        sum over the pixels in its cone and each vertex divides the sum over
        its faces by |T|, all its adjacent faces; like the chain rule, a face
        then weighs by the number of pixels it covers (stretched faces, such
        as a fin of surface spanning a concavity of the target, get pulled
        harder), and a uniform image motion no longer lifts to that motion;
        the velocity's size grows with the pixels per face, which the
        scale-free Large Steps and Adam steps ignore but plain gradient
        descent does not.

    Notes
    -----
    Lifting (Eq. 10): every face whose projection contains a silhouette
    pixel's centre — front and back alike, from the rasterizer's fragments —
    receives that pixel's backprojected vector; each face pools what it
    received (mean or sum); each vertex averages over its adjacent faces (those
    that received anything, or all of them with ``"sum"``). A vertex none of
    whose faces covers a pixel centre (tiny or edge-on faces) gets zero
    velocity; a regularised integrator (Large Steps) carries it along with its
    neighbours.

    *Relay plan.* If a segment of an optimal W1 plan carries mass w from
    x_k to y_l and passes through the source pixel x_i (whose own mass a_i the
    reduced plan keeps in place), sending x_k's mass to x_i's place and
    x_i's mass on to y_l costs |x_k − x_i| + |x_i − y_l| = |x_k − y_l| (collinear
    points): the plan stays optimal and x_i now moves along the segment. With
    F_i the sum of w · (unit direction) over the segments through pixel i
    (its own included), the relay velocity is F_i / max(|F_i|, a_i): as for any
    plan, at most unit speed. It is the W1 subgradient that moves mass in
    short steps through the overlap (a W1 plan close to W2, like the
    monotone plan in 1D) instead of teleporting it across a stationary
    interior. Collinearity is approximate on the pixel grid.
    """

    name: ClassVar[str] = "pixels"
    lift: str = DEFAULT_LIFT
    resolution: int | tuple[int, int] | None = 256
    p: int = 2
    plan: Literal["solver", "relay"] = "solver"
    average: Literal["all", "moving", "sum"] = "sum"

    def __post_init__(self):
        _check_lift(self.lift)
        if self.p not in (1, 2):
            raise ValueError(f"p must be 1 or 2, got {self.p!r}")
        if self.plan not in PIXEL_PLANS:
            raise ValueError(f"plan must be one of {PIXEL_PLANS}, got {self.plan!r}")
        if self.plan == "relay" and self.p != 1:
            raise ValueError(
                "plan='relay' chooses among W1 plans; use it with p=1 (PixelsW1, 'pixels-w1')"
            )
        if self.average not in PIXEL_AVERAGES:
            raise ValueError(f"average must be one of {PIXEL_AVERAGES}, got {self.average!r}")

    def _render_camera(self, camera: Camera) -> Camera:
        if self.resolution is None:
            return camera
        w, h = (
            (self.resolution, self.resolution) if np.isscalar(self.resolution) else self.resolution
        )
        if w >= camera.width and h >= camera.height:
            return camera  # never render finer than the camera sees
        return camera.with_resolution((w, h))

    @staticmethod
    def _scale(camera: Camera, render_cam: Camera) -> np.ndarray:
        return np.array([camera.width / render_cam.width, camera.height / render_cam.height])

    def velocity(
        self,
        mesh: Mesh,
        camera: Camera,
        target,
        *,
        solver: str = "auto",
        warm_start=None,
        **transport_options,
    ) -> VelocityEstimate:
        """As :meth:`Strategy.velocity`, with the target pooled to the rendering grid.

        When the source renders at an integer fraction 1/k of the camera's
        resolution, the target mask is coarsened to k×k cells (mass-preserving,
        points at the cells' centroids), so both distributions live on the
        same grid and interior pixels of the overlap coincide exactly.
        """
        from otsil.distribution import coarsen_mask
        from otsil.ot import transport

        t = Target.coerce(target)
        scale = self._scale(camera, self._render_camera(camera))
        k = int(round(scale[0]))
        if t.mask is not None and k > 1 and np.allclose(scale, k):
            t = Target(*coarsen_mask(t.mask, k), t.mask)
        t0 = time.perf_counter()
        frags = self._fragments(mesh, camera)
        n = len(frags.positions)
        masses = np.full(n, 1.0 / n)
        lift = None if self.average == "moving" else self._lift(mesh, frags, self.average)
        t1 = time.perf_counter()
        result = transport(
            frags.positions,
            masses,
            t.points,
            t.masses,
            p=self.p,
            solver=solver,
            warm_start=warm_start,
            return_plan=self.plan == "relay",
            **transport_options,
        )
        t2 = time.perf_counter()
        gradient = result.gradient
        if self.plan == "relay":
            if result.plan is None:
                raise RuntimeError("plan='relay' needs the transport plan; raise plan_max_entries")
            gradient = _relay_gradient(frags, masses, t.points, result.plan)
        u = image_velocity(gradient, masses, self.p, self.lift)
        if lift is None:
            lift = self._lift(mesh, frags, "moving", np.any(gradient != 0, axis=1))
        velocity = np.asarray(lift @ u.ravel()).reshape(-1, 3)
        t3 = time.perf_counter()
        return VelocityEstimate(
            velocity=velocity,
            cost=result.cost,
            n_samples=n,
            n_targets=len(t.points),
            seconds={"sample": t1 - t0, "transport": t2 - t1, "lift": t3 - t2},
            transport=result,
            samples=Samples(frags.positions, masses, self.p, lift, self.lift),
        )

    def sample(self, mesh: Mesh, camera: Camera) -> Samples:
        """The silhouette's pixel centres and the lift of Eq. 10 counting every pixel.

        With ``average="moving"`` the lift depends on the velocities, so
        :meth:`velocity` builds it after the transport; this returns the
        ``"all"`` lift then.
        """
        frags = self._fragments(mesh, camera)
        n = len(frags.positions)
        average = "sum" if self.average == "sum" else "all"
        return Samples(
            frags.positions,
            np.full(n, 1.0 / n),
            self.p,
            self._lift(mesh, frags, average),
            self.lift,
        )

    def _fragments(self, mesh: Mesh, camera: Camera) -> _PixelFragments:
        from otsil.raster import rasterize

        render_cam = self._render_camera(camera)
        raster = rasterize(mesh, render_cam, fragments=True)
        pix = np.flatnonzero(raster.mask.ravel())
        if pix.size == 0:
            raise ValueError(
                "the source silhouette is empty (the mesh is outside the view or too small "
                "at this resolution); use the 'vertices' or 'centroids' strategy, which "
                "transport from anywhere, or move the camera"
            )
        w = render_cam.width
        centre = np.column_stack([pix % w + 0.5, pix // w + 0.5])
        # in the transport camera's pixel units: render_cam is a pure rescale of it, so the
        # same ray lands at centre * scale (exactly, for the power-of-two factors used)
        scale = self._scale(camera, render_cam)
        positions = centre * scale

        frag = raster.fragments
        sample_of_pixel = np.full(render_cam.width * render_cam.height, -1, dtype=np.int64)
        sample_of_pixel[pix] = np.arange(pix.size)
        s = sample_of_pixel[frag.pixel]
        keep = s >= 0
        s, face, depth = s[keep], frag.face[keep], frag.depth[keep]
        fcentre = np.column_stack([frag.pixel[keep] % w + 0.5, frag.pixel[keep] // w + 0.5])
        points = render_cam.unproject(fcentre, depth)
        blocks = backprojection_matrices(camera.jacobian(points), self.lift)
        shape = (render_cam.height, render_cam.width)
        return _PixelFragments(positions, sample_of_pixel, shape, scale, s, face, blocks)

    @staticmethod
    def _lift(
        mesh: Mesh, frags: _PixelFragments, average: str = "all", active=None
    ) -> LinearOperator:
        """Eq. 10 as an operator, pooling as ``average`` says (see :class:`Pixels`).

        ``active`` (bool per sample, with ``average="moving"``) names the moving
        pixels.
        """
        s, face, blocks = frags.sample, frags.face, frags.blocks
        if active is not None:
            keep = active[s]
            s, face, blocks = s[keep], face[keep], blocks[keep]
        n_v, n_f, n = mesh.n_vertices, mesh.n_faces, len(frags.positions)
        count = np.bincount(face, minlength=n_f)
        weight = np.ones(face.size) if average == "sum" else 1.0 / count[face]
        to_faces = _sparse_blocks(blocks, face, s, weight, (3 * n_f, 2 * n))
        # vertex = mean over its covered faces (or all its faces, "sum"): column (f, k) of a
        # covered face f holds component k of its three corners, weighted by 1 / (that count)
        covered = count > 0
        corners = mesh.faces[covered]
        n_cov = np.bincount((mesh.faces if average == "sum" else corners).ravel(), minlength=n_v)
        indices = np.broadcast_to(
            3 * corners[:, None, :] + np.arange(3)[:, None], (len(corners), 3, 3)
        )
        data = np.broadcast_to((1.0 / n_cov[corners])[:, None, :], indices.shape)
        indptr = np.concatenate([[0], np.cumsum(np.repeat(3 * covered, 3))])
        to_vertices = sp.csc_matrix(
            (data.ravel(), indices.ravel(), indptr), shape=(3 * n_v, 3 * n_f)
        )
        return aslinearoperator(to_vertices) @ aslinearoperator(to_faces)


@dataclass(frozen=True)
class PixelsW1(Pixels):
    """The paper's pixel strategy: W1 transport, face means (Eq. 9–10).

    :class:`Pixels` with ``p=1, average="all"``, registered as
    ``"pixels-w1"``: each pixel outside the overlap moves at unit speed (the
    mean unit direction of its mass), each face takes the mean over the pixels
    in its cone, each vertex the mean over its adjacent faces that received
    any, so a uniform image motion lifts to that motion. On Armadillo →
    Suzanne at 1024² with Large Steps it passes IoU 0.8 early and then
    plateaus: 0.805 / 0.771 / 0.782 / 0.810 / 0.806 at 10 / 25 / 50 / 100 / 200
    (``docs/results.md``); the paper-reproduction experiments use it.
    ``plan="relay"`` needs it (or ``p=1``).
    """

    name: ClassVar[str] = "pixels-w1"
    p: int = 1
    average: Literal["all", "moving", "sum"] = "all"


@dataclass(frozen=True)
class PixelsW2(Pixels):
    """An alias of :class:`Pixels` (W2, face sums), registered as ``"pixels-w2"``.

    The same defaults as :class:`Pixels` (``p=2, average="sum"``); kept so that
    the name under which the W2 variant was introduced still works.
    """

    name: ClassVar[str] = "pixels-w2"


def _relay_gradient(frags: _PixelFragments, masses: np.ndarray, y: np.ndarray, plan) -> np.ndarray:
    """The W1 gradient of the relay plan (see :class:`Pixels`): ``−aᵢ Fᵢ / max(|Fᵢ|, aᵢ)``.

    Each plan entry (i, j, w) with xᵢ ≠ yⱼ is a segment; it adds
    ``w · (yⱼ − xᵢ)/|yⱼ − xᵢ|`` to the source pixels on its digital line (one
    rendering cell per step along its major axis, from its start cell on).
    """
    x = frags.positions
    P = sp.coo_matrix(plan)
    i, j, w = P.row, P.col, P.data
    d = y[j] - x[i]
    length = np.hypot(d[:, 0], d[:, 1])
    keep = (length > 0) & (w > 0)
    i, j, length, w = i[keep], j[keep], length[keep], w[keep]
    # merge the entries of one source pixel whose ends share a cell of size ~ length / 16
    # (directions change by < 1/10 rad): far pairs of a multiscale plan come in blocks
    lev = np.floor(np.log2(np.maximum(length / 16.0, 1.0))).astype(np.int64)
    cell = np.floor((y[j] - y.min(axis=0)) / (2.0**lev)[:, None]).astype(np.int64)
    key = ((i * 32 + lev) << 40) | (cell[:, 0] << 20) | cell[:, 1]
    _, group = np.unique(key, return_inverse=True)
    group = group.ravel()
    w, i = np.bincount(group, weights=w), i[np.unique(group, return_index=True)[1]]
    end = np.column_stack([np.bincount(group, weights=P.data[keep] * y[j, c]) for c in range(2)])
    d = end / w[:, None] - x[i]
    length = np.hypot(d[:, 0], d[:, 1])
    unit = d / length[:, None]
    start = x[i] / frags.scale
    dr = d / frags.scale  # segment in rendering pixels
    major = np.abs(dr).max(axis=1)
    steps = np.floor(major).astype(np.int64) + 1
    seg = np.repeat(np.arange(len(i)), steps)
    k = np.arange(seg.size) - np.repeat(np.cumsum(steps) - steps, steps)
    t = k / major[seg]  # unit steps along the major axis: each cell once
    h, wd = frags.shape
    col = np.floor(start[seg, 0] + t * dr[seg, 0]).astype(np.int64)
    row = np.floor(start[seg, 1] + t * dr[seg, 1]).astype(np.int64)
    inside = (col >= 0) & (col < wd) & (row >= 0) & (row < h)
    seg = seg[inside]
    sample = frags.sample_of_pixel[row[inside] * wd + col[inside]]
    on = sample >= 0
    seg, sample = seg[on], sample[on]
    flux = np.zeros((len(x), 2))
    for c in range(2):
        flux[:, c] = np.bincount(sample, weights=w[seg] * unit[seg, c], minlength=len(x))
    norm = np.maximum(np.hypot(flux[:, 0], flux[:, 1]), masses)
    return -flux * (masses / norm)[:, None]


def make_strategy(strategy: str | Strategy, **params) -> Strategy:
    """A strategy from its registry name (``"pixels"``, ``"pixels-w1"``, ``"centroids"``, …)."""
    if isinstance(strategy, Strategy):
        if params:
            raise TypeError("parameters go with a strategy name, not a strategy instance")
        return strategy
    try:
        cls = STRATEGIES[strategy]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown strategy {strategy!r}; choose one of {', '.join(sorted(STRATEGIES))}"
        ) from None
    return cls(**params)


def vertex_velocity(
    mesh: Mesh,
    camera: Camera,
    target,
    strategy: str | Strategy = "centroids",
    *,
    solver: str = "auto",
    warm_start=None,
    **transport_options,
) -> VelocityEstimate:
    """Velocity estimation for one view (Eq. 7): sample, transport, lift.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera
    target : ndarray (H, W) bool, Target, or tuple (points (M, 2), masses (M,))
        The target silhouette, or its precomputed distribution (Eq. 8) in the
        camera's pixel units.
    strategy : str or Strategy
        A registry name or a configured strategy instance.
    solver, warm_start, **transport_options
        Passed to :func:`otsil.transport`.

    Returns
    -------
    VelocityEstimate
    """
    return make_strategy(strategy).velocity(
        mesh, camera, target, solver=solver, warm_start=warm_start, **transport_options
    )
