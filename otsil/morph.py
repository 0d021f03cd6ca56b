"""Shape metamorphosis: alternate velocity estimation and integration (paper §3).

Each iteration of :func:`morph` may first change the mesh's connectivity (a
:class:`Refiner`), then estimates a vertex velocity for every view by
transporting the source's samples to the target silhouette and lifting the
result (Eq. 7; :class:`Estimation`), combines the views, hands the velocity
to an integrator (§3.3), measures the IoU of the new silhouette(s) and checks
the :class:`StopRule`. Each stage of :data:`STAGES` is timed (wall seconds).
"""

from __future__ import annotations

import contextlib
import functools
import numbers
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from otsil.camera import Camera
from otsil.errors import BehindCameraError, DivergedError, IterationError, solver_failures
from otsil.mesh import Mesh
from otsil.mesh import normalize as normalize_mesh

__all__ = [
    "morph",
    "MorphResult",
    "IterationRecord",
    "Refiner",
    "StopRule",
    "StepEstimate",
    "iterations_since_best",
    "Estimation",
    "dump_iteration",
    "first_estimate",
    "prepare_target",
    "view_threads",
    "STAGES",
]

STAGES = ("sample", "transport", "lift", "combine", "integrate", "evaluate")
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".webp"}


@dataclass(frozen=True)
class IterationRecord:
    """One row of a morph's history (iteration 0 is the start, before any step).

    Attributes
    ----------
    iteration : int
    iou : float
        Intersection over union of the silhouette after the step with the
        target, the mean over views.
    cost : float
        The estimators' objective before the step, summed over views (NaN at 0).
    n_samples, n_targets : int
        Source samples and target points, summed over views.
    seconds : dict
        Wall seconds per stage of :data:`STAGES`.
    view_iou : tuple of float
        The IoU of each view.
    """

    iteration: int
    iou: float
    cost: float
    n_samples: int
    n_targets: int
    seconds: dict[str, float] = field(default_factory=dict)
    view_iou: tuple[float, ...] = ()

    def row(self) -> dict[str, Any]:
        """A flat dict for tables: ``seconds_<stage>`` per stage, ``iou_view<k>`` per view."""
        d = asdict(self)
        secs, views = d.pop("seconds"), d.pop("view_iou")
        d.update({f"seconds_{k}": secs.get(k, 0.0) for k in STAGES})
        if len(views) > 1:
            d.update({f"iou_view{k}": v for k, v in enumerate(views)})
        return d


@dataclass(frozen=True, eq=False)
class MorphResult:
    """The outcome of :func:`morph`.

    Attributes
    ----------
    mesh : Mesh
        The last good mesh.
    snapshots : dict[int, ndarray]
        Vertex positions (V, 3) at the saved iterations (their faces: :meth:`mesh_at`).
    history : list[IterationRecord]
    target : ndarray (H, W) bool
        The (first view's) target silhouette at the evaluation resolution.
    camera : Camera
        The (first view's) camera at the evaluation resolution.
    stopped : str
        Why the run ended: ``"iterations"``, ``"target_iou"``, ``"stalled"``,
        ``"interrupted"``, ``"callback"``, ``"diverged"`` (non-finite vertices,
        or their bounding box grown :data:`DIVERGED` times) or ``"error"`` (an
        :class:`otsil.errors.IterationError`: vertices thrown behind the
        camera, a solver failure). After the last two, ``mesh`` is the last
        good mesh and ``message`` says what happened.
    message : str
    views : tuple of View
    faces : dict[int, ndarray]
        The faces in use from each iteration on: ``{0: start faces}`` and one
        entry per connectivity change (``morph(refine=...)``); empty means
        ``mesh.faces`` throughout.
    startup : float
        Wall seconds the first iteration's velocity estimate spent on first use
        of what it needs (imports, loading or compiling the transport kernels),
        outside the history's seconds; 0 when nothing was loaded.
    """

    mesh: Mesh
    snapshots: dict[int, np.ndarray]
    history: list[IterationRecord]
    target: np.ndarray
    camera: Camera
    stopped: str
    message: str = ""
    views: tuple = ()
    faces: dict[int, np.ndarray] = field(default_factory=dict)
    startup: float = 0.0

    @property
    def iou(self) -> np.ndarray:
        """IoU per iteration, iteration 0 first."""
        return np.array([r.iou for r in self.history])

    def mesh_at(self, iteration: int) -> Mesh:
        """The mesh saved at ``iteration`` (a key of :attr:`snapshots`), with its faces."""
        since = [k for k in self.faces if k <= iteration]
        faces = self.faces[max(since)] if since else self.mesh.faces
        return Mesh(self.snapshots[iteration], faces)

    def rows(self) -> list[dict[str, Any]]:
        """:meth:`IterationRecord.row` of every iteration."""
        return [r.row() for r in self.history]


def _is_image(spec) -> bool:
    return isinstance(spec, str | Path) and Path(spec).suffix.lower() in IMAGE_SUFFIXES


def prepare_target(target, camera: Camera | None, resolution, normalize: bool):
    """The target mask and the camera at its resolution.

    A mesh (or mesh path / registry name) is rendered once with the camera; a
    mask array or image file is used as it is, its size setting the resolution;
    a name of :mod:`otsil.targets` is drawn at the width ``resolution``.
    """
    from otsil.data import resolve_mesh
    from otsil.interop import is_pil_image, mask_from_image
    from otsil.io import read_mask
    from otsil.limits import check_side
    from otsil.metrics import check_target_mask
    from otsil.raster import rasterize
    from otsil.targets import is_target, target_mask

    if _is_image(target):
        target = read_mask(target)
    elif is_pil_image(target):
        target = mask_from_image(target)
    elif is_target(target):  # a procedural mask, drawn at the width of the camera or resolution
        width = resolution if np.isscalar(resolution) else resolution[0]
        target = target_mask(target, camera.resolution[0] if camera is not None else width)
    if isinstance(target, np.ndarray):
        mask = check_target_mask(target, "target mask", camera)  # its size is the camera's
        camera = Camera.default(mask.shape[::-1]) if camera is None else camera
        return mask, camera
    mesh = target if isinstance(target, Mesh) else resolve_mesh(target)
    mesh = normalize_mesh(mesh) if normalize else mesh
    camera = Camera.default(resolution) if camera is None else camera
    check_side(*camera.resolution, "the evaluation resolution", "pass a resolution in 16..8192")
    mask = rasterize(mesh, camera).mask
    if not mask.any():
        raise ValueError(
            "the target mask is empty (no foreground pixels): the target mesh renders outside "
            "the image; check the camera, or normalise the mesh"
        )
    return mask, camera


def prepare_views(target, camera: Camera | None, resolution, normalize: bool) -> list:
    """The views of a morph: one (camera, target) pair, or several given as a list of pairs."""
    from otsil.multiview import View
    from otsil.strategies import Target

    pairs = target if _is_view_list(target) else [(camera, target)]
    views = []
    for k, (cam, spec) in enumerate(pairs):
        try:
            mask, cam = prepare_target(spec, cam, resolution, normalize)
        except ValueError as err:  # say which view, when there are several
            raise type(err)(f"view {k}: {err}" if len(pairs) > 1 else str(err)) from err
        views.append(View(cam, mask, Target.from_mask(mask)))
    if len(views) > 1:
        _warn_if_inconsistent(views)
    return views


def _warn_if_inconsistent(views, threshold: float = 0.5) -> None:
    from otsil.visual_hull import view_consistency

    score = view_consistency([(v.camera, v.mask) for v in views])
    bad = np.flatnonzero(score < threshold)
    if bad.size:
        warnings.warn(
            f"the views look inconsistent (different objects?): the common visual hull "
            f"explains view(s) {bad.tolist()} with IoU {np.round(score[bad], 2).tolist()}; "
            "the morph will compromise between them",
            UserWarning,
            stacklevel=3,
        )


def _is_view_list(target) -> bool:
    return (
        isinstance(target, list | tuple)
        and len(target) > 0
        and all(isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], Camera) for v in target)
    )


class Refiner(Protocol):
    """A connectivity change between iterations: what ``morph(refine=...)`` calls.

    ``refine(record, mesh)`` receives the last :class:`IterationRecord` and the
    current mesh before every step (the first call gets iteration 0) and
    returns a new :class:`otsil.Mesh` (any vertices and faces) or None to go
    on with ``mesh``. After a new mesh the loop rebinds the integrator
    (:meth:`otsil.Integrator.reset`: hyper-parameters kept, moments reset),
    drops the transport warm starts and recomputes the face topology of the
    silhouette rasterizer (:func:`otsil.raster.mask_topology`).

    A refiner may also have a ``finish(mesh, target)`` method (``target``: the
    first view's mask): called once after the last iteration, its mesh
    becomes the result's, with its faces from the last iteration on, and the
    last record's IoUs are measured again on it
    (:meth:`otsil.schedule.Remesher.finish` removes slivers).
    """

    def __call__(self, record: IterationRecord, mesh: Mesh) -> Mesh | None: ...


@dataclass(frozen=True)
class StopRule:
    """When :func:`morph` stops, checked after each iteration in this order.

    Attributes
    ----------
    iterations : int
        Maximum number of steps (``"iterations"``).
    target_iou : float, optional
        Stop once the IoU reaches it (``"target_iou"``).
    patience, min_delta
        Stop when the best IoU has not risen by more than ``min_delta`` for
        ``patience`` iterations (``"stalled"``; off when ``patience`` is None).
    callback : callable, optional
        ``callback(record, mesh)`` after each iteration; True stops (``"callback"``).
    """

    iterations: int = 100
    target_iou: float | None = None
    patience: int | None = None
    min_delta: float = 1e-4
    callback: Callable[[IterationRecord, Mesh], bool | None] | None = None

    def __post_init__(self):
        if self.iterations < 0:
            raise ValueError(f"iterations must be non-negative, got {self.iterations}")

    def reason(self, history: Sequence[IterationRecord], mesh: Mesh) -> str | None:
        """Why to stop after ``history[-1]`` (calling the callback once), or None."""
        rec = history[-1]
        if self.callback is not None and self.callback(rec, mesh):
            return "callback"
        if self.target_iou is not None and rec.iou >= self.target_iou:
            return "target_iou"
        if self.patience is not None and self._since_best(history) >= self.patience:
            return "stalled"
        return None

    def _since_best(self, history: Sequence[IterationRecord]) -> int:
        return iterations_since_best([r.iou for r in history], self.min_delta)


def iterations_since_best(ious: Sequence[float], min_delta: float) -> int:
    """Iterations since the IoU last rose by more than ``min_delta`` over the best
    before it (``ious[0]`` is the start): the count :class:`StopRule`'s patience is
    compared with."""
    best, since = ious[0], 0
    for value in ious[1:]:
        best, since = (value, 0) if value > best + min_delta else (best, since + 1)
    return since


@dataclass(frozen=True, eq=False)
class StepEstimate:
    """The velocity of one iteration over all views: per view, then combined.

    Attributes
    ----------
    velocity : ndarray, shape (V, 3)
        The combined velocity handed to the integrator.
    views : tuple of VelocityEstimate
        Each view's own estimate.
    seconds : dict
        Wall time per stage, summed over views: ``sample``, ``transport``,
        ``lift``, and ``combine`` (the multi-view combination). With several
        threads the views' stages overlap, so their sum can exceed the
        iteration's wall time.
    """

    velocity: np.ndarray
    views: tuple
    seconds: dict[str, float]

    @property
    def warm_starts(self) -> list:
        """Each view's ``warm_start`` for the next iteration."""
        return [e.warm_start for e in self.views]

    def totals(self) -> tuple[float, int, int]:
        """(cost, samples, targets) summed over views."""
        return (
            sum(e.cost for e in self.views),
            sum(e.n_samples for e in self.views),
            sum(e.n_targets for e in self.views),
        )


@dataclass(frozen=True, eq=False)
class Estimation:
    """How :func:`morph` estimates a velocity: the estimator, its solver, the view combination."""

    strategy: Any
    solver: str = "auto"
    transport_options: Mapping[str, Any] = field(default_factory=dict)
    combine: str = "rim"
    combine_options: Mapping[str, Any] = field(default_factory=dict)

    def __call__(
        self,
        mesh: Mesh,
        views: Sequence,
        warm_starts: Sequence,
        masks: Sequence | None = None,
        executor=None,
    ) -> StepEstimate:
        """Estimate each view's velocity (warm-started) and combine them per vertex.

        ``masks``: the mesh's silhouette in each view when already rendered (the
        loop's IoU of the last step), so the combination does not render it again.
        ``executor`` (a :class:`concurrent.futures.Executor`; :func:`morph` opens a
        thread pool of :func:`view_threads` threads): where the views' estimates and
        rim distances run; None: one after another.
        Each view's estimate is a function of its own inputs and the results are
        combined in the order of the views, so the velocity is the same either way.
        """
        from otsil.multiview import combine_velocities

        def one(view, warm):
            return self.strategy.velocity(
                mesh, view.camera, view.target, solver=self.solver, warm_start=warm,
                **self.transport_options,
            )  # fmt: skip

        ests = tuple(_map(executor, one, views, warm_starts))
        t0 = time.perf_counter()
        velocity = combine_velocities(
            mesh, [v.camera for v in views], [e.velocity for e in ests], self.combine,
            masks=masks, executor=executor, **self.combine_options,
        )  # fmt: skip
        seconds = {**_sum_seconds(ests), "combine": time.perf_counter() - t0}
        return StepEstimate(velocity, ests, seconds)


def view_threads(threads: int | None, n_views: int) -> int:
    """How many threads :func:`morph` runs the views of a run on (1: no pool).

    ``threads``: the caller's number (None: one per view, at most the cores
    this process may run on, and at most ``NUMBA_NUM_THREADS`` when that is
    set, as otsil's Dask workers set it to 1), never more than the views. The
    per-view work releases the GIL in its compiled loops and array operations
    (numba kernels, scipy's sparse products, the rasterizer's numpy passes),
    so views run side by side.
    """
    if threads is None:
        threads = _usable_cores()
    elif isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1:
        raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
    return int(min(threads, n_views))


def _view_pool(n_threads: int):
    """The views' thread pool and the BLAS limit held while it runs, or (None, None).

    While the views run on their own threads, BLAS runs each call on its
    caller's thread (``threadpoolctl``): OpenBLAS's own pool would otherwise
    spin its threads against the views' for the cores, and serialise
    concurrent calls. A BLAS product computes each entry on one thread
    whatever their number, so the results do not change.
    """
    if n_threads < 2:
        return None, None
    from threadpoolctl import threadpool_limits

    return ThreadPoolExecutor(n_threads, "otsil-view"), threadpool_limits(1, user_api="blas")


def _usable_cores() -> int:
    import os

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    cap = os.environ.get("NUMBA_NUM_THREADS", "")
    return max(1, min(cores, int(cap))) if cap.isdigit() and int(cap) > 0 else max(1, cores)


def _map(executor, fn, *iterables) -> list:
    """``fn`` over ``iterables`` in order: on ``executor`` when given, else here."""
    if executor is None:
        return list(map(fn, *iterables))
    return list(executor.map(fn, *iterables))


def morph(
    source,
    target,
    camera: Camera | None = None,
    strategy="hybrid",
    integrator="largesteps",
    iterations: int = 100,
    *,
    resolution: int | tuple[int, int] = 1024,
    normalize: bool = True,
    target_iou: float | None = None,
    patience: int | None = None,
    min_delta: float = 1e-4,
    save: Sequence[int] | int | None = (0, 10, 25, 50, 100, 200),
    callback: Callable[[IterationRecord, Mesh], bool | None] | None = None,
    solver: str = "auto",
    strategy_options: dict | None = None,
    integrator_options: dict | None = None,
    transport_options: dict | None = None,
    progress: bool = False,
    combine: str = "rim",
    combine_options: dict | None = None,
    refine: Refiner | str | None = "auto",
    dump: str | Path | None = None,
    threads: int | None = None,
) -> MorphResult:
    """Deform ``source`` until its silhouette matches ``target``.

    Each iteration (§3): refine the mesh if ``refine`` says so; estimate the
    velocity of every view (Eq. 7) and combine them; take one integrator step
    (§3.3); measure the IoU of the new silhouette(s); check the stop rules.

    Parameters
    ----------
    source : Mesh or str or Path
        The mesh to deform (a mesh, a mesh file, or a registry name).
    target : Mesh, str, Path, ndarray, or list of (Camera, target) pairs
        A mesh to render with ``camera`` (file or registry name), or a binary
        mask (array or image file; its size sets the evaluation resolution).
        A list of pairs gives several views (shape from silhouettes): each
        view's velocity is estimated on its own and the views are combined
        per vertex by ``combine`` (see :func:`otsil.multiview.combine_velocities`);
        the IoU is the mean over views.
    camera : Camera, optional
        Defaults to :meth:`Camera.default` at ``resolution`` (single view).
    strategy : str, type, or VelocityEstimator
        A key of :data:`otsil.STRATEGIES` (``"hybrid"`` by default: centroids
        plus a boundary velocity, :class:`otsil.strategies.Hybrid`; with several
        views and the strategy, integrator and refinement at their defaults, the
        find-refine-carve phases of :func:`otsil.carving.carve_views`; ``"centroids"``,
        ``"vertices"``, ``"pixels"``, ``"pixels-w1"``, ``"diffrast"``, …), an
        estimator class, or a configured instance; ``strategy_options`` are
        the class's fields.
    integrator : str, type, Integrator or IntegratorSpec
        ``"largesteps"`` (default), ``"adam"``, ``"gd"``, an integrator class,
        a spec (``otsil.LargeSteps.spec(lambda_=4)``) or an unbound instance
        (``otsil.Adam(lr=1e-2)``); a bound instance gives its hyper-parameters,
        not its state. Bound to the mesh when the run starts;
        ``integrator_options`` override its options.
    iterations : int
        Maximum number of steps.
    resolution : int or (W, H)
        Evaluation resolution when the target is a mesh (the paper: 1024²).
    normalize : bool
        Centre and scale source and target meshes to unit bounding spheres at
        the origin (a common frame) before starting. Masks are not touched.
    target_iou, patience, min_delta, callback
        Stop rules, see :class:`StopRule`.
    save : sequence of int, or int, or None
        Iterations whose meshes to keep (an int k keeps every k-th); the start
        and the last iteration are always kept.
    solver, transport_options
        Passed to :func:`otsil.transport` by the transport strategies (the
        strategy's own options come first; these override them).
    progress : bool
        Show a progress bar.
    combine : {"rim", "facing", "mean"}
        How several views' velocities are combined (ignored for one view); see
        :func:`otsil.multiview.combine_velocities`.
    combine_options : dict, optional
        ``rim_width`` and ``fill`` of :func:`otsil.multiview.combine_velocities`;
        checked even for one view, where they have no effect.
    refine : Refiner, "auto" or None
        Called before every step; may return a mesh with new connectivity
        (see :class:`Refiner`). ``MorphResult.faces`` records the changes; the
        integrator's moments are carried to the new vertices
        (:func:`otsil.remesh.transfer`). ``"auto"`` (default):
        :class:`otsil.schedule.Remesher` on the first view with the hybrid
        strategy, nothing with any other strategy (so an explicitly chosen
        strategy runs as it always did); None: the faces never change.
    dump : str or Path, optional
        A folder for one ``iteration_NNNN.npz`` per iteration (see
        :func:`dump_iteration`), for comparing another implementation against
        this one; created if missing, refused if it already holds dumps.
    threads : int, optional
        Threads for the views of a multi-view run (:func:`view_threads`; None:
        one per view up to the cores available). Each view's estimate,
        rim distance and IoU runs on its own thread; the results are the same
        as with ``threads=1``.

    Returns
    -------
    MorphResult
    """
    from otsil.data import resolve_mesh
    from otsil.integrators import IntegratorSpec
    from otsil.raster import mask_topology
    from otsil.strategies import make_strategy

    stop = StopRule(iterations, target_iou, patience, min_delta, callback)
    mesh = source if isinstance(source, Mesh) else resolve_mesh(source)
    mesh = normalize_mesh(mesh) if normalize else mesh
    views = prepare_views(target, camera, resolution, normalize)
    n_threads = view_threads(threads, len(views))
    if _uses_carving_schedule(views, strategy, integrator, refine, strategy_options,
                              integrator_options, dump):  # fmt: skip
        from otsil.carving import carve_views

        return carve_views(
            mesh, [(v.camera, v.mask) for v in views], iterations, target_iou=target_iou,
            patience=patience, min_delta=min_delta, save=save, callback=callback, solver=solver,
            transport_options=transport_options, progress=progress, combine=combine,
            combine_options=combine_options,
        )  # fmt: skip
    estimate = Estimation(
        make_strategy(strategy, **(strategy_options or {})), solver,
        dict(transport_options or {}), combine, _combine_options(combine_options),
    )  # fmt: skip
    integrator_options = _integrator_options(estimate.strategy, integrator, integrator_options)
    integ = IntegratorSpec.coerce(integrator, integrator_options).bind(mesh.vertices, mesh.faces)
    keep, dump_dir = _save_rule(save), _dump_folder(dump)
    topology = mask_topology(mesh.faces)  # rebuilt only when the faces change
    refine = _refiner(refine, estimate.strategy, views[0].camera)

    scores, masks = _scores(mesh, views, topology)
    n_t = sum(int(v.mask.sum()) for v in views)
    history = [IterationRecord(0, float(np.mean(scores)), np.nan, 0, n_t, {}, scores)]
    snapshots, faces, warm = {0: mesh.vertices}, {0: mesh.faces}, [None] * len(views)
    stopped, message, startup = "iterations", "", 0.0
    extent = _extent(mesh.vertices)  # divergence: the bounding box growing DIVERGED times
    bar = _progress(stop.iterations, progress)
    pool, blas = _view_pool(n_threads)  # both released in the finally below
    try:
        for it in range(1, stop.iterations + 1):
            new = None if refine is None else _refined(refine(history[-1], mesh))
            if new is not None:  # new connectivity: rebind all that was built on the faces
                integ.reset(new.vertices, new.faces, carry=_transfer(mesh, new))
                mesh, warm, topology = new, [None] * len(views), mask_topology(new.faces)
                masks = None
                faces[it] = mesh.faces
            with solver_failures("the velocity estimate"):
                if it == 1:  # what loads on first use is the run's start-up, not iteration 1
                    call = functools.partial(estimate, masks=masks, executor=pool)
                    est, startup = first_estimate(call, mesh, views, warm)
                    bar.reset()  # and the progress bar's rate starts after it
                else:
                    est = estimate(mesh, views, warm, masks, pool)
            t0 = time.perf_counter()
            with solver_failures("the integrator's step"):
                x = integ.step(est.velocity) if np.all(np.isfinite(est.velocity)) else est.velocity
            t1 = time.perf_counter()
            if dump_dir is not None:
                dump_iteration(dump_dir / f"iteration_{it:04d}.npz", mesh, est, x, integ)
            _check_diverged(x, extent)
            t2 = time.perf_counter()
            moved = mesh.with_vertices(x)
            # may find vertices behind a camera; the masks serve the next step's combination
            scores, masks = _scores(moved, views, topology, pool)
            mesh, warm = moved, est.warm_starts
            secs = {**est.seconds, "integrate": t1 - t0, "evaluate": time.perf_counter() - t2}
            rec = IterationRecord(it, float(np.mean(scores)), *est.totals(), secs, scores)
            history.append(rec)
            if keep(it):
                snapshots[it] = mesh.vertices
            bar.update(1)
            bar.set_postfix(iou=f"{rec.iou:.4f}", s_per_it=f"{sum(secs.values()):.2f}")
            reason = stop.reason(history, mesh)
            if reason is not None:
                stopped = reason
                break
    except (KeyboardInterrupt, SystemError) as err:
        # Ctrl-C or SIGTERM (whose handler raises KeyboardInterrupt) that lands while
        # compiled code is in a call back into Python reaches us as numba's SystemError
        if isinstance(err, SystemError) and not _caused_by_interrupt(err):
            raise
        stopped, message = "interrupted", f"interrupted after iteration {history[-1].iteration}"
    except IterationError as err:  # the last good mesh and the history stay
        stopped = "diverged" if isinstance(err, DivergedError) else "error"
        # mid-run, vertices behind the camera come from the step, not from the camera's place
        what = str(err).split(";")[0] if isinstance(err, BehindCameraError) else str(err)
        message = (
            f"iteration {history[-1].iteration + 1}: {what}; the step size is probably too "
            "large: lower the integrator's lr"
        )
    finally:
        bar.close()
        if pool is not None:  # views not started yet (an error, Ctrl-C) are dropped
            pool.shutdown(cancel_futures=True)
            blas.restore_original_limits()
    if stopped in ("diverged", "error"):
        warnings.warn(message + "; keeping the last good mesh", RuntimeWarning, stacklevel=2)
    mesh = _finished(refine, mesh, faces, history, views)
    snapshots[history[-1].iteration] = mesh.vertices
    first = views[0]
    return MorphResult(
        mesh, snapshots, history, first.mask, first.camera, stopped, message, tuple(views), faces,
        startup,
    )  # fmt: skip


def _uses_carving_schedule(
    views, strategy, integrator, refine, strategy_options, integrator_options, dump
) -> bool:
    """Whether :func:`morph` runs the multi-view default, :func:`otsil.carving.carve_views`.

    It does with several views when the strategy, integrator and refinement
    are left at their defaults, with no options for them and no dump (the
    schedule runs several strategies and integrators, one after the other).
    """
    return (
        len(views) > 1
        and isinstance(strategy, str) and strategy == "hybrid"
        and isinstance(integrator, str) and integrator == "largesteps"
        and isinstance(refine, str) and refine == "auto"
        and not strategy_options and not integrator_options
        and dump is None
    )  # fmt: skip


#: A run has diverged when its vertices' bounding box is this many times the start's.
DIVERGED = 1000.0


def _extent(vertices: np.ndarray) -> float:
    return float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0


def _check_diverged(x: np.ndarray, extent: float) -> None:
    """Raise :class:`DivergedError` for non-finite positions or a box grown ``DIVERGED`` times."""
    if not np.all(np.isfinite(x)):
        raise DivergedError("the step gave NaN or infinite vertex positions")
    grown = _extent(x)
    if extent > 0 and grown > DIVERGED * extent:  # (a start with no extent cannot grow by a factor)
        raise DivergedError(
            f"the vertices' bounding box grew {grown / extent:.3g} times its start's size "
            f"(more than {DIVERGED:g})"
        )


def dump_iteration(path: str | Path, mesh: Mesh, estimate: StepEstimate, new_vertices, integrator):
    """Write one iteration's inputs and outputs to ``path`` (``.npz``, atomically).

    Arrays: ``vertices`` (V, 3) and ``faces`` (F, 3) the velocity was estimated
    on; per view k, ``view{k}_velocity`` (V, 3), ``view{k}_cost`` and, for the
    transport strategies, ``view{k}_positions`` (N, 2) and ``view{k}_masses``
    (N,) of the samples and ``view{k}_gradient`` (N, 2), the transport
    gradient ∂W/∂x at the samples; ``velocity`` (V, 3) the combined velocity;
    ``new_vertices`` (V, 3) after the step; ``integrator_<name>`` the
    integrator's state after the step (:meth:`otsil.Integrator.state_arrays`).
    Positions are in each view's pixel units; velocities are descent
    directions (minus a gradient, up to the lift).
    """
    from otsil.io import atomic_path

    arrays = {"vertices": mesh.vertices, "faces": mesh.faces, "velocity": estimate.velocity}
    for k, e in enumerate(estimate.views):
        arrays[f"view{k}_velocity"] = e.velocity
        arrays[f"view{k}_cost"] = np.array(e.cost)
        if e.samples is not None:
            arrays[f"view{k}_positions"] = e.samples.positions
            arrays[f"view{k}_masses"] = e.samples.masses
        if e.transport is not None:
            arrays[f"view{k}_gradient"] = e.transport.gradient
    arrays["new_vertices"] = np.asarray(new_vertices)
    arrays.update({f"integrator_{k}": v for k, v in integrator.state_arrays().items()})
    with atomic_path(path, overwrite=False) as tmp:
        np.savez(tmp, **arrays)


def _dump_folder(dump) -> Path | None:
    if dump is None:
        return None
    folder = Path(dump)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"dump folder {folder} is a file; give a folder")
    if folder.is_dir() and any(folder.glob("iteration_*.npz")):
        raise ValueError(
            f"dump folder {folder} already holds iteration dumps; empty it or pick another"
        )
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _refiner(refine, strategy, camera: Camera):
    """The refine hook of :func:`morph` (``"auto"``: remesh with the hybrid strategy only)."""
    from otsil.schedule import Remesher
    from otsil.strategies import Hybrid

    if isinstance(refine, str):
        if refine != "auto":
            raise ValueError(f"refine must be 'auto', a callable or None, got {refine!r}")
        return Remesher(camera) if isinstance(strategy, Hybrid) else None
    if refine is not None and not callable(refine):
        raise TypeError(f"refine must be 'auto', a callable or None, got {type(refine).__name__}")
    return refine


#: Large Steps' λ when the hybrid strategy runs with ``integrator="largesteps"`` and no
#: integrator options: the boundary velocity moves a narrow band (a notch's mouth), which
#: the default λ smooths away faster than it carves (measured in docs/results.md, hard targets).
HYBRID_LAMBDA = 4.0

#: Large Steps' moment decay rates (β₁, β₂) with the hybrid strategy, as for
#: :data:`HYBRID_LAMBDA`: the step is normalised by the largest running second moment,
#: and with β₂ = 0.999 that remembers the early, large velocities for hundreds of
#: iterations, so the last pixels of an outline are fitted ever more slowly; β₂ = 0.99
#: forgets them within about a hundred (docs/results.md, hard targets).
HYBRID_BETAS = (0.9, 0.99)


def _integrator_options(strategy, integrator, options):
    """``options``, with :data:`HYBRID_LAMBDA` and :data:`HYBRID_BETAS` for the hybrid
    strategy's named Large Steps.

    Only when the options give neither ``lambda_`` nor ``alpha`` (an ``lr`` alone
    keeps the hybrid's λ and betas; given ``betas`` win).
    """
    from otsil.strategies import Hybrid

    named = isinstance(integrator, str) and integrator == "largesteps"
    chosen = options is not None and ("lambda_" in options or "alpha" in options)
    if named and isinstance(strategy, Hybrid) and not chosen:
        return {"lambda_": HYBRID_LAMBDA, "betas": HYBRID_BETAS, **(options or {})}
    return options


def _transfer(old: Mesh, new: Mesh):
    """Carry per-vertex arrays from ``old`` to its remeshed ``new`` (optimiser moments)."""
    from otsil.remesh import transfer

    return lambda values: transfer(values, old, new)


def _finished(refine, mesh: Mesh, faces: dict, history: list, views) -> Mesh:
    """The refiner's ``finish`` (:class:`Refiner`): its faces and the last record's IoUs."""
    from otsil.raster import mask_topology

    finish = getattr(refine, "finish", None)
    new = None if finish is None else _refined(finish(mesh, views[0].mask))
    if new is None or new is mesh:
        return mesh
    last = history[-1]
    faces[last.iteration] = new.faces
    scores, _ = _scores(new, views, mask_topology(new.faces))
    history[-1] = replace(last, iou=float(np.mean(scores)), view_iou=scores)
    return new


def _caused_by_interrupt(err: BaseException) -> bool:
    """Whether a KeyboardInterrupt is among the causes (or contexts) of ``err``."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False


def _refined(mesh) -> Mesh | None:
    if mesh is not None and not isinstance(mesh, Mesh):
        raise TypeError(f"refine must return an otsil.Mesh or None, got {type(mesh).__name__}")
    return mesh


def _combine_options(options: dict | None) -> dict:
    """``combine_options`` checked by name, so a misspelt option is not silently ignored."""
    allowed = ("rim_width", "fill")
    options = dict(options or {})
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise TypeError(
            f"unknown combine_options {unknown}; the combination rules take {list(allowed)}"
        )
    return options


def _scores(
    mesh: Mesh, views, topology, executor=None
) -> tuple[tuple[float, ...], list[np.ndarray]]:
    """IoU per view and the mesh's masks; ``topology``: :func:`otsil.raster.mask_topology`;
    ``executor``: where the views run (see :meth:`Estimation.__call__`)."""
    from otsil.metrics import iou
    from otsil.raster import rasterize_mask

    def one(view):
        mask = rasterize_mask(mesh, view.camera, topology=topology)
        return iou(mask, view.mask), mask

    scores = _map(executor, one, views)
    return tuple(s for s, _ in scores), [m for _, m in scores]


def first_estimate(estimate: Callable, mesh: Mesh, views, warm) -> tuple[StepEstimate, float]:
    """The first iteration's estimate, and the wall seconds of its start-up (0 if none).

    The first estimate of a process imports modules on first use (scipy, POT,
    numba) and loads the compiled transport kernels, compiling them the first
    time after an install. When it imported a module or compiled (or loaded) a
    kernel, its time is returned as the start-up and the estimate is made again,
    so the history's first stage seconds are those of a warm process. An
    estimate is a function of its inputs: both calls give the same result.
    """
    modules = len(sys.modules)
    t0 = time.perf_counter()
    with _kernel_loads() as loads:
        est = estimate(mesh, views, warm)
    if len(sys.modules) == modules and not loads:
        return est, 0.0
    startup = time.perf_counter() - t0
    return estimate(mesh, views, warm), startup


@contextlib.contextmanager
def _kernel_loads():
    """A list that gets one entry per numba compilation or cache load while open.

    numba takes its compiler lock for either; when numba is not imported yet,
    importing it shows in ``sys.modules`` instead.
    """
    loads: list[float] = []
    numba = sys.modules.get("numba")
    if numba is None:
        yield loads
        return
    from numba.core import event

    with event.install_timer("numba:compiler_lock", loads.append):
        yield loads


def _sum_seconds(estimates) -> dict[str, float]:
    out: dict[str, float] = {}
    for e in estimates:
        for k, v in e.seconds.items():
            out[k] = out.get(k, 0.0) + v
    return out


def _save_rule(save) -> Callable[[int], bool]:
    if save is None:
        return lambda it: False
    if isinstance(save, int):
        if save < 1:
            raise ValueError(f"save every k iterations needs k >= 1, got {save}")
        return lambda it: it % save == 0
    chosen = set(save)
    return lambda it: it in chosen


def _progress(total: int, enabled: bool):
    if not enabled:  # tqdm.auto would pick the notebook bar, which warns without ipywidgets
        from tqdm import tqdm

        return tqdm(total=total, disable=True)
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="it", dynamic_ncols=True, leave=False)
