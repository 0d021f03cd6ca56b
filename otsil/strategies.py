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
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from otsil.camera import DEFAULT_LIFT, LIFT_MODES, Camera, backprojection_matrices
from otsil.diffrast import DiffRast
from otsil.estimator import STRATEGIES, Target, VelocityEstimate, VelocityEstimator, register
from otsil.mesh import Mesh

if TYPE_CHECKING:  # scipy.sparse is imported where used, so the CLI starts without it
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator

__all__ = [
    "DiffRast",
    "PixelSamples",
    "Samples",
    "VelocityEstimator",
    "register",
    "strategy_help",
    "Strategy",
    "Vertices",
    "Centroids",
    "Hybrid",
    "yield_to",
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
    lift : scipy.sparse matrix or LinearOperator, shape (3V, 2N), or None
        Lifting operator 𝔏 (see the module docstring); None when it depends on
        the velocities and is built by :meth:`Strategy.lift_velocity`
        (``Pixels(average="moving")``).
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
        """Number of samples N."""
        return len(self.positions)


def _check_lift(lift: str) -> None:
    if lift not in LIFT_MODES:
        raise ValueError(f"lift must be one of {LIFT_MODES}, got {lift!r}")


def _check_cell(cell: float, name: str = "source_cell", unit: str = " of pixels") -> None:
    if not (np.isfinite(cell) and cell >= 0):
        raise ValueError(f"{name} must be a non-negative number{unit}, got {cell!r}")


def _sparse_blocks(blocks, rows_vertex, cols_sample, weight, shape) -> sp.spmatrix:
    """Assemble 3×2 blocks ``weight[e] * blocks[e]`` at (vertex, sample) pairs.

    When every sample owns the same number g of consecutive entries (vertices:
    g = 1, centroids: g = 3) the CSC arrays are laid out directly instead of
    through a COO build (``benchmarks/bench_strategies.py``).
    """
    import scipy.sparse as sp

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
    """Template of the transport strategies: prepare the target, sample, transport, lift.

    :meth:`velocity` (Eq. 7 for one view) calls four hooks in turn, timing
    the stages ``sample`` (:meth:`sample`), ``transport`` and ``lift``
    (:meth:`lift_velocity`):

    1. :meth:`prepare_target` — the target distribution T(I) the samples are
       transported to (default: :meth:`Target.coerce`);
    2. :meth:`sample` — the source distribution S(θ) and its lift 𝔏;
    3. :func:`otsil.transport` from S(θ) to T(I) with exponent ``samples.p``,
       the solver and options of :meth:`transport_setup` (by default the
       caller's solver and :meth:`transport_options`; the caller's options
       override them) and the plan when :attr:`needs_plan` is true;
    4. :meth:`lift_velocity` — the vertex velocity ``𝔏 u`` from the per-sample
       vectors ``u`` of :func:`image_velocity`.

    A subclass sets ``name`` (the registry key; defining the class lists it in
    :data:`STRATEGIES`), ``summary`` (for ``--help``) and ``p``, implements
    :meth:`sample`, and overrides the other hooks as it needs.
    ``TRANSPORT_OPTIONS`` declares which of its fields become transport
    options, per solver: ``{solver: {field: option}}``; a field whose value
    is 0 (or None) is not passed, so the solver's own default applies.
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    p: ClassVar[int] = 2
    TRANSPORT_OPTIONS: ClassVar[Mapping[str, Mapping[str, str]]] = {}
    lift: str

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("name"):  # its own name: a subclass that inherits one is not listed
            register(cls)

    def prepare_target(self, target, camera: Camera) -> Target:
        """Hook 1: the target distribution in ``camera``'s pixel units."""
        return Target.coerce(target)

    def sample(self, mesh: Mesh, camera: Camera) -> Samples:
        """Hook 2: the source distribution S(θ) and its lifting operator."""
        raise NotImplementedError

    def transport_options(self, solver: str) -> dict[str, Any]:
        """Hook 3: the transport options this strategy passes to ``solver``.

        Read from the declared ``TRANSPORT_OPTIONS[solver]`` (field → option);
        fields set to 0 or None are left out.
        """
        declared = self.TRANSPORT_OPTIONS.get(solver, {})
        return {option: getattr(self, f) for f, option in declared.items() if getattr(self, f)}

    def transport_setup(
        self, solver: str, samples: Samples, target: Target
    ) -> tuple[str, dict[str, Any]]:
        """Hook 3, given the samples: the solver to call for the caller's ``solver``, and
        this strategy's options for it (default: that solver, :meth:`transport_options`)."""
        return solver, self.transport_options(solver)

    @property
    def needs_plan(self) -> bool:
        """Whether :meth:`lift_velocity` reads the transport plan (default: no, gradients only)."""
        return False

    def lift_velocity(
        self, mesh: Mesh, samples: Samples, target: Target, result
    ) -> tuple[np.ndarray, Samples]:
        """Hook 4: the vertex velocity (V, 3) from the transport result, and the samples used.

        The default lifts ``image_velocity(result.gradient)`` with ``samples.lift``.
        """
        u = image_velocity(result.gradient, samples.masses, samples.p, samples.lift_mode)
        return np.asarray(samples.lift @ u.ravel()).reshape(-1, 3), samples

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
        """Sample, transport to ``target``, lift: Eq. 7 for one view (see the class docstring)."""
        from otsil.ot import transport

        t = self.prepare_target(target, camera)
        t0 = time.perf_counter()
        samples = self.sample(mesh, camera)
        t1 = time.perf_counter()
        solver, options = self.transport_setup(solver, samples, t)
        result = transport(
            samples.positions,
            samples.masses,
            t.points,
            t.masses,
            p=samples.p,
            solver=solver,
            warm_start=warm_start,
            return_plan=self.needs_plan,
            **{**options, **transport_options},
        )
        t2 = time.perf_counter()
        velocity, samples = self.lift_velocity(mesh, samples, t, result)
        t3 = time.perf_counter()
        return VelocityEstimate(
            velocity=velocity,
            cost=result.cost,
            n_samples=samples.n,
            n_targets=len(t.points),
            seconds={"sample": t1 - t0, "transport": t2 - t1, "lift": t3 - t2},
            transport=result,
            samples=samples,
            warm_start=result.state,
        )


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


#: Transport options of the point strategies: the multiscale solver (also as picked by
#: "auto") bins the samples and stops its ε-scaling early (see :class:`Centroids`);
#: the dense solvers take neither.
_MULTISCALE_OPTIONS = {"source_cell": "source_cell", "relative_blur": "relative_blur"}
_POINT_OPTIONS = {"auto": _MULTISCALE_OPTIONS, "multiscale": _MULTISCALE_OPTIONS}


@dataclass(frozen=True)
class Vertices(Strategy):
    """Projected vertices, uniform mass, p = 2 (Eq. 11–12).

    Each sample lifts to its own vertex: 𝔏 is block diagonal with the 3×2
    backprojection matrix of each vertex.

    Parameters
    ----------
    lift : {"pinv", "transpose"}
        Backprojection of each vertex's image motion (see :class:`Centroids`).
    source_cell, relative_blur : float
        Passed to the auto solver, as for :class:`Centroids`.
    """

    name: ClassVar[str] = "vertices"
    summary: ClassVar[str] = "projected vertices, W2"
    p: ClassVar[int] = 2
    TRANSPORT_OPTIONS: ClassVar[Mapping[str, Mapping[str, str]]] = _POINT_OPTIONS
    lift: str = DEFAULT_LIFT
    source_cell: float = 2.0
    relative_blur: float = 0.05

    def __post_init__(self):
        _check_lift(self.lift)
        _check_cell(self.source_cell)
        _check_cell(self.relative_blur, "relative_blur", "")

    def sample(self, mesh: Mesh, camera: Camera) -> Samples:
        """The projected vertices, mass 1/V each, and the block-diagonal lift (Eq. 11–12)."""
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
        Pixels per side of the square cells on which the auto solver keeps the
        samples at its final blur, each sample moving with its cell
        (``source_cell`` of :func:`otsil.ot.solve_multiscale`); 0 solves
        on the samples themselves. Default 2.
    relative_blur : float
        The auto solver's ε-scaling stops at the first blur below this fraction
        of the current W2, never below its ``blur`` (0: always down to
        ``blur``): while the mass travels far the velocity field needs no finer
        blur, the entropic bias of the cost being about (σ/W)². Default 0.05.

    Notes
    -----
    Neither option is passed to the ``"exact"`` or ``"sinkhorn"`` solvers.
    How the defaults were chosen (IoU per iteration and transport time with
    and without them): ``docs/results.md`` (metamorphosis) and
    ``benchmarks/RESULTS.md`` (``auto_loop``).
    """

    name: ClassVar[str] = "centroids"
    summary: ClassVar[str] = "projected face centroids, W2"
    p: ClassVar[int] = 2
    TRANSPORT_OPTIONS: ClassVar[Mapping[str, Mapping[str, str]]] = _POINT_OPTIONS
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
        """The projected face centroids, their masses, and the lift of Eq. 14."""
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
PIXEL_PLANS = ("solver", "relay", "entropic")
#: Face-averaging rules of the pixel strategy's lift (see :class:`Pixels`).
PIXEL_AVERAGES = ("all", "moving", "sum")
#: Which faces a pixel's vector reaches (see :class:`Pixels`).
PIXEL_FOOTPRINTS = ("centre", "cone")
#: ``Pixels(plan="entropic")`` solves on a dense kernel up to this many entries N·M.
ENTROPIC_DENSE_ENTRIES = 25_000_000


@dataclass(frozen=True, eq=False)
class _PixelFragments:
    """The rendered source silhouette: samples, and every (sample, face) pair of Eq. 10."""

    positions: np.ndarray  # (N, 2) in the transport camera's pixel units
    sample_of_pixel: np.ndarray  # (H·W,) sample index of each rendering pixel, -1 outside
    shape: tuple[int, int]  # rendering (H, W)
    scale: np.ndarray  # transport pixels per rendering pixel, (sx, sy)
    sample: np.ndarray  # (K,) sample of each fragment
    face: np.ndarray  # (K,) face of each fragment
    blocks: np.ndarray  # (K, 3, 2) backprojection at each fragment's point ("centre"),
    # or (V, 2, 3) projection Jacobian at each vertex ("cone", with weight)
    weight: np.ndarray | None = None  # (K,) overlap area ("cone"); None: 1 each ("centre")
    lift: str = DEFAULT_LIFT  # "cone": how the kernels backproject with the Jacobians


@dataclass(frozen=True, eq=False)
class PixelSamples(Samples):
    """:class:`Samples` of the pixel strategy, with the fragments its lifts are built from."""

    fragments: _PixelFragments | None = None


@dataclass(frozen=True)
class Pixels(Strategy):
    """Pixel centres of the rendered source silhouette, uniform mass (Eq. 9–10).

    The source is rendered at ``resolution``; every silhouette pixel is a
    sample of mass 1/N. After the transport, each pixel's image vector is
    backprojected at every face whose projection contains the pixel's centre
    (front and back alike, at that face's depth there), pooled per face and
    then per vertex (Eq. 10); with ``footprint="cone"`` it reaches every face
    overlapping the pixel's square instead.

    The defaults (``p=2, average="sum"``) are otsil's, not the paper's; the
    paper's Eq. 9–10 (W1 and face means) is :class:`PixelsW1`. How the two
    compare: ``docs/results.md`` (metamorphosis).

    Parameters
    ----------
    lift : {"pinv", "transpose"}
        How each pixel's vector is backprojected at each face in its visual cone.
    resolution : int or (W, H) or None
        Rendering resolution of the source silhouette (the paper uses 128² to
        512², Fig. 2); the camera's own when that is coarser, or when None. An
        int is the longer side: the camera's W × H divided by the integer k
        nearest ``max(W, H) / resolution`` that divides both (so a square
        camera at 1024 and 256 renders at 256²).
        Positions are always in the camera's pixel units. When the rendering
        is an integer fraction 1/k of the camera's resolution, the target mask
        is pooled to k×k cells (mass-preserving, points at the cells'
        centroids; :meth:`prepare_target`), so both live on one grid.
    p : {1, 2}
        Cost exponent. 2: a unique plan and barycentric velocities ŷᵢ − xᵢ
        that shrink as the shapes meet. 1 (the paper's): every pixel outside
        the overlap moves at unit speed, the mean unit direction of its mass.
    plan : {"solver", "relay", "entropic"}
        Which W1 plan to lift (p = 1 only; the W1 plan is not unique where
        the silhouettes overlap): the exact solver's plan, which keeps the
        shared mass in place (:func:`otsil.ot.common_mass_reduction`), the
        relay plan (Notes), or ``"entropic"``: the unique plan of the
        regularised problem ⟨P, C⟩ + ε KL(P | a ⊗ b) (§2.4, Eq. 5, as the
        paper solves it) with ε = ``blur`` (for p = 1, ε is a length), by
        Sinkhorn (multiscale beyond a dense kernel's size); the velocity is
        the gradient of that entropic value.
    blur : float
        ``plan="entropic"`` only: the blur ε in rendering pixels (scaled to
        the transport camera's pixels with the render). The paper gives no
        ε; the sweep behind the default 2: ``docs/results.md``.
    footprint : {"centre", "cone"}
        Which faces receive a pixel's vector (𝒱(p; t) of Eq. 10).
        ``"centre"`` (default): the faces whose projection contains the pixel
        centre, each with weight 1, each backprojected at its point under the
        centre — a ray. ``"cone"``: the faces whose projection overlaps the
        pixel's square footprint, each weighted by the overlap's area in
        rendering pixels (:func:`otsil.raster.footprint_overlaps`) — the
        pixel's "visual cone" as the paper words Eq. 10, so this is the
        paper's reading. Area weights give a face its projected area inside
        the silhouette as total weight, whatever its size against a pixel;
        the centre count is that area rounded to whole centres (zero for a
        face between centres, which ``"centre"`` leaves unmoved), so
        ``"sum"`` keeps its scale. The cone pools the image vectors per face
        and per vertex as ``average`` says and backprojects each vertex's
        mean at the vertex (the paper's single C⁻ᵀ per vertex): a uniform
        image motion then moves every reached vertex's projection by exactly
        that motion. The samples (Eq. 9) are the same pixel centres either
        way. Cost and vertex coverage: ``benchmarks/RESULTS.md``
        (``bench_cone``), ``docs/results.md``.
    average : {"all", "moving", "sum"}
        How Eq. 10 pools. ``"all"``: each face takes the mean over the pixels
        in its cone, each vertex the mean over its adjacent faces that received
        any (a uniform image motion lifts to that motion). ``"moving"``: the
        same counting only pixels with a nonzero velocity, so the lift depends
        on the velocities (:meth:`sample` returns ``lift=None``).
        ``"sum"`` (default): Eq. 10 as printed — a face sums its pixels and each
        vertex divides the sum over its faces by their number |T|; like the
        chain rule, a face weighs by the pixels it covers, and the velocity's
        size grows with the pixels per face (use a scale-free integrator such
        as Large Steps or Adam, or tune the step of plain gradient descent).

    Notes
    -----
    A vertex none of whose faces covers a pixel centre (tiny or edge-on faces)
    gets zero velocity; a regularised integrator carries it with its neighbours.

    *Relay plan.* If a segment of an optimal W1 plan carries mass w from x_k
    to y_l through the source pixel x_i, sending x_k's mass to x_i and x_i's
    on to y_l costs |x_k − x_i| + |x_i − y_l| = |x_k − y_l| (collinear points),
    so the plan stays optimal and x_i moves along the segment. With F_i the
    sum of w · (unit direction) over the segments through pixel i, the relay
    velocity is F_i / max(|F_i|, a_i), at most unit speed: mass moves in short
    steps through the overlap instead of jumping across it. Collinearity is
    approximate on the pixel grid.
    """

    name: ClassVar[str] = "pixels"
    summary: ClassVar[str] = "rendered silhouette pixels, W2 with face sums, otsil's"
    lift: str = DEFAULT_LIFT
    resolution: int | tuple[int, int] | None = 256
    p: int = 2
    plan: Literal["solver", "relay", "entropic"] = "solver"
    average: Literal["all", "moving", "sum"] = "sum"
    footprint: Literal["centre", "cone"] = "centre"
    blur: float = 2.0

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
        if self.plan == "entropic" and self.p != 1:
            raise ValueError(
                "plan='entropic' is the entropic W1 plan; use it with p=1 (PixelsW1), "
                "p=2 is entropic already (solver 'auto')"
            )
        _check_cell(self.blur, "blur", " of rendering pixels")
        if self.plan == "entropic" and self.blur == 0:
            raise ValueError("plan='entropic' needs a positive blur (rendering pixels)")
        if self.average not in PIXEL_AVERAGES:
            raise ValueError(f"average must be one of {PIXEL_AVERAGES}, got {self.average!r}")
        if self.footprint not in PIXEL_FOOTPRINTS:
            raise ValueError(f"footprint must be one of {PIXEL_FOOTPRINTS}, got {self.footprint!r}")

    def _render_camera(self, camera: Camera) -> Camera:
        if self.resolution is None:
            return camera
        if np.isscalar(self.resolution):
            # the camera's pixels pooled k×k with one integer k: square rendering pixels
            # on the target's grid, whatever the camera's aspect (a separate scale per
            # axis would stretch the rendering against the positions' units)
            k = max(1, int(round(max(camera.width, camera.height) / self.resolution)))
            while camera.width % k or camera.height % k:
                k -= 1
            w, h = camera.width // k, camera.height // k
        else:
            w, h = self.resolution
        if w >= camera.width and h >= camera.height:
            return camera  # never render finer than the camera sees
        return camera.with_resolution((w, h))

    @staticmethod
    def _scale(camera: Camera, render_cam: Camera) -> np.ndarray:
        return np.array([camera.width / render_cam.width, camera.height / render_cam.height])

    def prepare_target(self, target, camera: Camera) -> Target:
        """The target, its mask pooled to k×k cells when the source renders at 1/k (see above)."""
        from otsil.distribution import coarsen_mask

        t = Target.coerce(target)
        scale = self._scale(camera, self._render_camera(camera))
        k = int(round(scale[0]))
        if t.mask is not None and k > 1 and np.allclose(scale, k):
            t = Target(*coarsen_mask(t.mask, k), t.mask)
        return t

    def sample(self, mesh: Mesh, camera: Camera) -> PixelSamples:
        """The silhouette's pixel centres and the lift of Eq. 10 (None for ``average="moving"``)."""
        frags = self._fragments(mesh, camera)
        n = len(frags.positions)
        lift = None if self.average == "moving" else self._lift(mesh, frags, self.average)
        return PixelSamples(frags.positions, np.full(n, 1.0 / n), self.p, lift, self.lift, frags)

    @property
    def needs_plan(self) -> bool:
        """The relay plan is built from the solver's plan."""
        return self.plan == "relay"

    def transport_setup(
        self, solver: str, samples: Samples, target: Target
    ) -> tuple[str, dict[str, Any]]:
        """``plan="entropic"``: the entropic solver (dense Sinkhorn while the N × M kernel
        is at most :data:`ENTROPIC_DENSE_ENTRIES`, else multiscale) for ``solver="auto"``,
        with the blur in the transport camera's pixels."""
        if self.plan != "entropic":
            return super().transport_setup(solver, samples, target)
        if solver == "auto":
            dense = samples.n * len(target.points) <= ENTROPIC_DENSE_ENTRIES
            solver = "sinkhorn" if dense else "multiscale"
        if solver not in ("sinkhorn", "multiscale"):
            raise ValueError(
                f"plan='entropic' needs an entropic solver ('auto', 'sinkhorn' or "
                f"'multiscale'), got solver={solver!r}"
            )
        # the samples' positions are in transport pixels, the blur in rendering pixels
        scale = float(np.mean(samples.fragments.scale))
        return solver, {"blur": self.blur * scale}

    def lift_velocity(
        self, mesh: Mesh, samples: Samples, target: Target, result
    ) -> tuple[np.ndarray, Samples]:
        """Lift the solver's (or the relay plan's) gradient; build the ``"moving"`` lift here."""
        frags, gradient = samples.fragments, result.gradient
        if self.plan == "relay":
            if result.plan is None:
                raise RuntimeError("plan='relay' needs the transport plan; raise plan_max_entries")
            gradient = _relay_gradient(frags, samples.masses, target.points, result.plan)
        u = image_velocity(gradient, samples.masses, self.p, self.lift)
        lift = samples.lift
        if lift is None:
            lift = self._lift(mesh, frags, "moving", np.any(gradient != 0, axis=1))
            samples = replace(samples, lift=lift)
        return np.asarray(lift @ u.ravel()).reshape(-1, 3), samples

    def _fragments(self, mesh: Mesh, camera: Camera) -> _PixelFragments:
        from otsil.raster import rasterize_screen, screen_input

        render_cam = self._render_camera(camera)
        cone = self.footprint == "cone"
        uv, z, shape, perspective = screen_input(mesh, render_cam)  # rasterize(), keeping uv
        raster = rasterize_screen(
            uv, z, mesh.faces, shape, perspective=perspective, fragments=not cone
        )
        mask = raster.mask
        pix = np.flatnonzero(mask.ravel())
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

        sample_of_pixel = np.full(render_cam.width * render_cam.height, -1, dtype=np.int64)
        sample_of_pixel[pix] = np.arange(pix.size)
        if cone:
            # every (silhouette pixel, face) overlap, weighted by its area; the pooled
            # image vectors are backprojected once per vertex, at the vertex
            from otsil.raster import footprint_overlaps

            fp = footprint_overlaps(uv, mesh.faces, shape, pixels=mask)
            jac = camera.jacobian(mesh.vertices)  # backprojected by the lift's kernels
            return _PixelFragments(
                positions, sample_of_pixel, shape, scale, sample_of_pixel[fp.pixel], fp.face,
                jac, fp.area, self.lift
            )  # fmt: skip
        frag = raster.fragments
        s = sample_of_pixel[frag.pixel]
        keep = s >= 0
        s, face, depth = s[keep], frag.face[keep], frag.depth[keep]
        fcentre = np.column_stack([frag.pixel[keep] % w + 0.5, frag.pixel[keep] // w + 0.5])
        points = render_cam.unproject(fcentre, depth)
        blocks = backprojection_matrices(camera.jacobian(points), self.lift)
        return _PixelFragments(positions, sample_of_pixel, shape, scale, s, face, blocks)

    @staticmethod
    def _lift(
        mesh: Mesh, frags: _PixelFragments, average: str = "all", active=None
    ) -> LinearOperator:
        """Eq. 10 as an operator, pooling as ``average`` says (see :class:`Pixels`).

        ``active`` (bool per sample, with ``average="moving"``) names the moving
        pixels.
        """
        import scipy.sparse as sp
        from scipy.sparse.linalg import LinearOperator, aslinearoperator

        s, face, blocks = frags.sample, frags.face, frags.blocks
        n_v, n_f, n = mesh.n_vertices, mesh.n_faces, len(frags.positions)
        if frags.weight is not None:  # the cone: Jacobians per vertex, weights per fragment
            a = frags.weight
            if active is not None:
                keep = active[s]
                s, face, a = s[keep], face[keep], a[keep]
            # compiled loops over the fragments, no sparse matrix: the pooled image vectors
            # go straight into the vertices, each backprojected once, at the vertex (not
            # per fragment: J(v) J⁺(v) u = u exactly)
            from otsil._raster_loops import cone_pool, cone_spread, cone_weights

            faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
            mean, every = average != "sum", average == "sum"
            weight, inv_count = cone_weights(face, a, faces, n_v, mean, every)
            args = (s, face, weight, faces, inv_count, blocks, frags.lift == "pinv")
            return LinearOperator(
                (3 * n_v, 2 * n),
                matvec=lambda x: cone_pool(*args, np.reshape(x, (n, 2)).astype(float)).ravel(),
                rmatvec=lambda y: cone_spread(
                    *args, np.reshape(y, (n_v, 3)).astype(float), n
                ).ravel(),
                dtype=np.float64,
            )
        a = np.ones(face.size)
        if active is not None:
            keep = active[s]
            s, face, a, blocks = s[keep], face[keep], a[keep], blocks[keep]
        # a face's total weight: its pixel count
        count = np.bincount(face, weights=a, minlength=n_f)
        weight = a if average == "sum" else a / count[face]
        # vertex = mean over its covered faces (or all its faces, "sum")
        covered = count > 0
        corners = mesh.faces[covered]
        n_cov = np.bincount((mesh.faces if average == "sum" else corners).ravel(), minlength=n_v)
        to_faces = _sparse_blocks(blocks, face, s, weight, (3 * n_f, 2 * n))
        # column (f, k) of a covered face f holds component k of its three corners,
        # weighted by 1 / (the vertex's count)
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
    any, so a uniform image motion lifts to that motion. The
    paper-reproduction experiments use it; ``plan="relay"`` needs it (or
    ``p=1``). Results: ``docs/results.md`` (metamorphosis).

    Two readings closer to the paper's words are options, not defaults (the
    reproductions were run without them): ``footprint="cone"`` gives each
    pixel's vector to every face overlapping the pixel (Eq. 10's "visual
    cone"), and ``plan="entropic"`` transports with the regularised plan of
    §2.4 (Eq. 5) at ``blur`` rendering pixels. ``docs/results.md`` compares them.
    """

    name: ClassVar[str] = "pixels-w1"
    summary: ClassVar[str] = "rendered silhouette pixels, W1 with face means, the paper's"
    p: int = 1
    average: Literal["all", "moving", "sum"] = "all"


@dataclass(frozen=True)
class PixelsW2(Pixels):
    """An alias of :class:`Pixels` (W2, face sums), registered as ``"pixels-w2"``.

    The same defaults as :class:`Pixels` (``p=2, average="sum"``); kept so that
    the name under which the W2 variant was introduced still works.
    """

    name: ClassVar[str] = "pixels-w2"
    summary: ClassVar[str] = "the same as pixels"


def _relay_gradient(frags: _PixelFragments, masses: np.ndarray, y: np.ndarray, plan) -> np.ndarray:
    """The W1 gradient of the relay plan (see :class:`Pixels`): ``−aᵢ Fᵢ / max(|Fᵢ|, aᵢ)``.

    Each plan entry (i, j, w) with xᵢ ≠ yⱼ is a segment; it adds
    ``w · (yⱼ − xᵢ)/|yⱼ − xᵢ|`` to the source pixels on its digital line (one
    rendering cell per step along its major axis, from its start cell on).
    """
    import scipy.sparse as sp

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
    group = _group_rows(i, lev, cell[:, 0], cell[:, 1])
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


def _group_rows(*columns: np.ndarray) -> np.ndarray:
    """The group of each row of equal ``columns`` (integer arrays of one length).

    Groups are numbered 0, 1, … in the lexicographic order of the rows, first
    column first, whatever the columns' ranges (no packed key to overflow).
    """
    order = np.lexsort(columns[::-1])  # lexsort's primary key is its last
    ordered = [c[order] for c in columns]
    new = np.ones(len(order), dtype=bool)
    if len(order) > 1:
        new[1:] = np.any([c[1:] != c[:-1] for c in ordered], axis=0)
    group = np.empty(len(order), dtype=np.int64)
    group[order] = np.cumsum(new) - 1
    return group


@dataclass(frozen=True)
class Hybrid(Strategy):
    """Transport by centroids plus the boundary velocity (:func:`otsil.boundary.boundary_velocity`).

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
    resolution, reach, grow, thin
        Of :func:`boundary_velocity`.
    fade : float
        The transport's weight is ``min(1, (1 − IoU) / fade)``, with the IoU
        measured at the boundary term's rendering (0: always 1). Near the
        target the boundary term alone fits the outline: uniform-mass
        centroids over-weight the rim, where the surface turns away and its
        faces crowd in projection, so their transport settles about a pixel
        off the outline.
    weights, source_cell, relative_blur
        Of the :class:`Centroids` transport.
    yield_ : bool
        The transport yields to the boundary term (:func:`yield_to`): at a
        vertex where the two disagree, the transport's component against the
        boundary velocity is dropped. Without it, the transport pulling a
        sheet towards under-covered parts (the teeth of a comb) cancels the
        retraction of the notch between them.
    transport_blur : float
        The final blur σ of the transport (the auto and multiscale solvers'
        ``blur``), in pixels of an image 512 pixels wide (scaled with the
        camera's longer side); 0: the solver's own. The transport places the
        mass and the boundary term fits the outline, so the transport needs no
        pixel-fine plan: a coarser blur costs fewer Sinkhorn iterations and
        smooths the pull into thin parts. A caller's ``blur`` wins.
    fine_below : float
        When the camera is finer than ``resolution``, the boundary term renders
        at the camera's own resolution once the mismatch ``1 − IoU`` measured
        at ``resolution`` falls below this (0: never), so the last pixels of
        the outline are fitted at the resolution the IoU is measured at;
        ``reach`` and ``grow`` keep their size in the camera's pixels.
    """

    name: ClassVar[str] = "hybrid"
    summary: ClassVar[str] = "centroids plus a boundary velocity that carves notches"
    p: ClassVar[int] = 2
    gain: float = 3.0
    resolution: int = 512
    reach: float = 16.0
    grow: float = 4.0
    thin: float = 0.5
    fade: float = 0.2
    weights: str = "uniform"
    source_cell: float = 2.0
    relative_blur: float = 0.05
    yield_: bool = True
    transport_blur: float = 4.0
    fine_below: float = 0.05

    def __post_init__(self):
        for name in ("gain", "reach", "grow", "thin", "fade", "transport_blur", "fine_below"):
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

    def boundary_resolution(self, mesh: Mesh, camera: Camera, mask: np.ndarray) -> tuple[int, int]:
        """The boundary term's rendering resolution, and its pixels per pixel at ``resolution``.

        ``(self.resolution, 1)``, or ``(max(W, H), k)`` when the camera is k > 1
        times finer and the mismatch at ``resolution`` is below ``fine_below``
        (see the class docstring).
        """
        from otsil.boundary import mismatch, render_factor

        k = render_factor(camera, self.resolution)
        if k == 1 or self.fine_below == 0 or mismatch(mesh, camera, mask, k) >= self.fine_below:
            return self.resolution, 1
        return max(camera.width, camera.height), k

    def velocity(
        self, mesh: Mesh, camera: Camera, target, *, solver: str = "auto", warm_start=None,
        **transport_options,
    ) -> VelocityEstimate:  # fmt: skip
        """The (faded) centroids' transport velocity plus ``gain`` times the boundary velocity."""
        t = Target.coerce(target)
        if t.mask is None:
            raise ValueError("the hybrid strategy needs a target mask, not (points, masses)")
        if self.transport_blur and solver in ("auto", "multiscale"):
            blur = self.transport_blur * max(camera.width, camera.height) / 512
            transport_options = {"blur": blur, **transport_options}
        est = self._centroids().velocity(
            mesh, camera, t, solver=solver, warm_start=warm_start, **transport_options
        )
        from otsil.boundary import boundary_velocity

        t0 = time.perf_counter()
        resolution, k = self.boundary_resolution(mesh, camera, t.mask)
        v, n_excess, n_deficit, n_union = boundary_velocity(
            mesh, camera, t.mask, resolution=resolution, reach=self.reach * k,
            grow=self.grow * k, thin=self.thin,
        )  # fmt: skip
        mismatch = (n_excess + n_deficit) / max(n_union, 1)
        weight = 1.0 if self.fade == 0 else min(1.0, mismatch / self.fade)
        transport = weight * est.velocity
        if self.yield_:
            transport = yield_to(transport, v)
        seconds = dict(est.seconds)
        seconds["lift"] = seconds.get("lift", 0.0) + time.perf_counter() - t0
        return VelocityEstimate(
            velocity=transport + self.gain * v,
            cost=est.cost,
            n_samples=est.n_samples,
            n_targets=est.n_targets,
            seconds=seconds,
            transport=est.transport,
            samples=est.samples,
            warm_start=est.warm_start,
        )


def yield_to(velocity: np.ndarray, priority: np.ndarray) -> np.ndarray:
    """``velocity`` without its component against ``priority``, vertex by vertex.

    Where ``priority · velocity < 0`` the component of ``velocity`` along
    ``priority`` is removed (``v − (v·p̂) p̂``); elsewhere, and where
    ``priority`` is zero, ``velocity`` is unchanged. The motion along
    ``priority`` then never runs backwards, and ``velocity`` keeps its motion
    across it.

    Examples
    --------
    >>> yield_to(np.array([[-1.0, 2.0, 0.0]]), np.array([[3.0, 0.0, 0.0]])).tolist()
    [[0.0, 2.0, 0.0]]
    """
    v, p = np.asarray(velocity, dtype=float), np.asarray(priority, dtype=float)
    if v.shape != p.shape:
        raise ValueError(f"velocity and priority differ in shape: {v.shape} vs {p.shape}")
    pp = np.einsum("ij,ij->i", p, p)
    vp = np.einsum("ij,ij->i", v, p)
    against = (vp < 0) & (pp > 0)
    out = v.copy()
    out[against] -= (vp[against] / pp[against])[:, None] * p[against]
    return out


def make_strategy(strategy, **params) -> VelocityEstimator:
    """A velocity estimator from its registry name, its class, or itself.

    Parameters
    ----------
    strategy : str, type, or VelocityEstimator
        A key of :data:`STRATEGIES` (``"centroids"``, ``"pixels"``,
        ``"diffrast"``, …), an estimator class (built with ``params``), or a
        configured instance (returned as it is; ``params`` must be empty).
    **params
        The class's fields (``Pixels(resolution=128)`` is
        ``make_strategy("pixels", resolution=128)``).
    """
    if isinstance(strategy, type):
        if not callable(getattr(strategy, "velocity", None)):
            raise TypeError(f"{strategy.__name__} has no velocity() method: not a strategy")
        return strategy(**params)
    if isinstance(strategy, VelocityEstimator):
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


def strategy_help(default: str | None = None) -> str:
    """One line listing every registered estimator with its summary (for ``--help``)."""
    parts = []
    for name in sorted(STRATEGIES):
        mark = ", default" if name == default else ""
        parts.append(f"{name} ({STRATEGIES[name].summary}{mark})")
    return "; ".join(parts)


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
