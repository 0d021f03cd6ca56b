"""Shape metamorphosis: alternate velocity estimation and integration (paper §3).

Each iteration estimates a vertex velocity by transporting the source's
samples to the target silhouette and lifting the result (Eq. 7), hands it to
an integrator (§3.3), and measures the IoU of the new silhouette.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from otsil.camera import Camera
from otsil.mesh import Mesh
from otsil.mesh import normalize as normalize_mesh

__all__ = ["morph", "MorphResult", "IterationRecord", "prepare_target", "STAGES"]

STAGES = ("sample", "transport", "lift", "integrate", "evaluate")
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".webp"}


@dataclass(frozen=True)
class IterationRecord:
    """One row of a morph's history (iteration 0 is the start, before any step)."""

    iteration: int
    iou: float
    cost: float
    n_samples: int
    n_targets: int
    seconds: dict[str, float] = field(default_factory=dict)
    view_iou: tuple[float, ...] = ()

    def row(self) -> dict[str, Any]:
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
        ``"interrupted"``, ``"callback"`` or ``"nan"``.
    message : str
    views : tuple of View
    faces : dict[int, ndarray]
        The faces in use from each iteration on: ``{0: start faces}`` and one
        entry per connectivity change (``morph(refine=...)``).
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

    @property
    def iou(self) -> np.ndarray:
        return np.array([r.iou for r in self.history])

    def mesh_at(self, iteration: int) -> Mesh:
        """The mesh saved at ``iteration`` (a key of :attr:`snapshots`), with its faces."""
        since = [k for k in self.faces if k <= iteration]
        faces = self.faces[max(since)] if since else self.mesh.faces
        return Mesh(self.snapshots[iteration], faces)

    def rows(self) -> list[dict[str, Any]]:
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
    from otsil.io import read_mask
    from otsil.metrics import check_mask
    from otsil.raster import rasterize
    from otsil.targets import is_target, target_mask

    if _is_image(target):
        target = read_mask(target)
    elif is_target(target):  # a procedural mask: drawn at the width of the resolution
        target = target_mask(target, resolution if np.isscalar(resolution) else resolution[0])
    if isinstance(target, np.ndarray):
        mask = check_mask(target, "target mask")
        h, w = mask.shape
        camera = Camera.default((w, h)) if camera is None else camera.with_resolution((w, h))
    else:
        mesh = target if isinstance(target, Mesh) else resolve_mesh(target)
        mesh = normalize_mesh(mesh) if normalize else mesh
        camera = Camera.default(resolution) if camera is None else camera
        mask = rasterize(mesh, camera).mask
    if not mask.any():
        raise ValueError(
            "the target mask is empty (no foreground pixels); check the image or the camera"
        )
    return mask, camera


def prepare_views(target, camera: Camera | None, resolution, normalize: bool) -> list:
    """The views of a morph: one (camera, target) pair, or several given as a list of pairs."""
    from otsil.multiview import View
    from otsil.strategies import Target

    pairs = target if _is_view_list(target) else [(camera, target)]
    views = []
    for cam, spec in pairs:
        mask, cam = prepare_target(spec, cam, resolution, normalize)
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
    refine="auto",
) -> MorphResult:
    """Deform ``source`` until its silhouette matches ``target``.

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
    strategy : str or Strategy
        ``"hybrid"`` (default: centroids plus a boundary velocity,
        :class:`otsil.boundary.Hybrid`), ``"centroids"``, ``"vertices"``, ``"pixels"`` (W2 with face
        sums, otsil's), ``"pixels-w1"`` (W1 with face means, the paper's), …
    integrator : str
        ``"largesteps"`` (default), ``"adam"``, ``"gd"``.
    iterations : int
        Maximum number of steps.
    resolution : int or (W, H)
        Evaluation resolution when the target is a mesh (the paper: 1024²).
    normalize : bool
        Centre and scale source and target meshes to unit bounding spheres at
        the origin (a common frame) before starting. Masks are not touched.
    target_iou : float, optional
        Stop once the IoU reaches this value.
    patience, min_delta
        Stop when the best IoU has not improved by ``min_delta`` for
        ``patience`` iterations (off when None).
    save : sequence of int, or int, or None
        Iterations whose meshes to keep (an int k keeps every k-th); the start
        and the last iteration are always kept.
    callback : callable, optional
        ``callback(record, mesh)`` after each iteration; returning True stops.
    progress : bool
        Show a progress bar.
    combine : {"rim", "facing", "mean"}
        How several views' velocities are combined (ignored for one view); see
        :func:`otsil.multiview.combine_velocities`.
    combine_options : dict, optional
        Keyword options of the combination rule, passed on to
        :func:`otsil.multiview.combine_velocities`: ``rim_width`` (the rim
        band σ in pixels) and ``fill`` (the groove-filling gain). Checked
        even for one view, where they have no effect.
    refine : "auto", callable or None
        Called as ``refine(record, mesh)`` with the last record before every
        step; a returned mesh (any faces) replaces the current one, the
        integrator is rebuilt on its faces with its moments carried over
        (:func:`otsil.remesh.transfer`) and the warm starts are dropped.
        ``"auto"`` (default): :class:`otsil.schedule.Remesher` on the first
        view with the default (hybrid) strategy, nothing with any other; None:
        the faces never change.

    Returns
    -------
    MorphResult
    """
    from otsil.data import resolve_mesh
    from otsil.integrators import make_integrator
    from otsil.multiview import combine_velocities
    from otsil.raster import mask_topology
    from otsil.strategies import make_strategy

    if iterations < 0:
        raise ValueError(f"iterations must be non-negative, got {iterations}")
    mesh = source if isinstance(source, Mesh) else resolve_mesh(source)
    mesh = normalize_mesh(mesh) if normalize else mesh
    views = prepare_views(target, camera, resolution, normalize)
    cameras = [v.camera for v in views]
    copts = _combine_options(combine_options)
    strat = make_strategy(strategy, **(strategy_options or {}))
    integ = make_integrator(integrator, mesh.vertices, mesh.faces, **(integrator_options or {}))
    keep, topts = _save_rule(save), transport_options or {}
    topology = mask_topology(mesh.faces)  # rebuilt only when the faces change
    refine = _refiner(refine, strat, views[0].camera)

    scores = _scores(mesh, views, topology)
    n_t = sum(int(v.mask.sum()) for v in views)
    history = [IterationRecord(0, float(np.mean(scores)), np.nan, 0, n_t, {}, scores)]
    snapshots, faces, states = {0: mesh.vertices}, {0: mesh.faces}, [None] * len(views)
    stopped, message, best, since_best = "iterations", "", history[0].iou, 0
    bar = _progress(iterations, progress)
    try:
        for it in range(1, iterations + 1):
            new = None if refine is None else refine(history[-1], mesh)
            if new is not None:  # new faces: rebuild what was built on them
                integ.reset(new.vertices, new.faces, carry=_transfer(mesh, new))
                mesh, states, topology = new, [None] * len(views), mask_topology(new.faces)
                faces[it] = mesh.faces
            ests = [
                strat.velocity(mesh, v.camera, v.target, solver=solver, warm_start=s, **topts)
                for v, s in zip(views, states, strict=True)
            ]
            velocity = combine_velocities(
                mesh, cameras, [e.velocity for e in ests], combine, **copts
            )
            t0 = time.perf_counter()
            x = integ.step(velocity) if np.all(np.isfinite(velocity)) else velocity
            t1 = time.perf_counter()
            if not np.all(np.isfinite(x)):
                stopped, message = "nan", f"NaN or infinite velocity at iteration {it}"
                break
            mesh, states = mesh.with_vertices(x), [e.transport.state for e in ests]
            scores = _scores(mesh, views, topology)
            secs = {
                **_sum_seconds(ests),
                "integrate": t1 - t0,
                "evaluate": time.perf_counter() - t1,
            }
            rec = IterationRecord(
                it, float(np.mean(scores)), sum(e.cost for e in ests),
                sum(e.n_samples for e in ests), sum(e.n_targets for e in ests), secs, scores,
            )  # fmt: skip
            history.append(rec)
            if keep(it):
                snapshots[it] = mesh.vertices
            bar.update(1)
            bar.set_postfix(iou=f"{rec.iou:.4f}", s_per_it=f"{sum(secs.values()):.2f}")
            best, since_best = (
                (rec.iou, 0) if rec.iou > best + min_delta else (best, since_best + 1)
            )
            if callback is not None and callback(rec, mesh):
                stopped = "callback"
                break
            if target_iou is not None and rec.iou >= target_iou:
                stopped = "target_iou"
                break
            if patience is not None and since_best >= patience:
                stopped = "stalled"
                break
    except KeyboardInterrupt:
        stopped, message = "interrupted", f"interrupted after iteration {history[-1].iteration}"
    finally:
        bar.close()
    if stopped == "nan":
        warnings.warn(message + "; keeping the last good mesh", RuntimeWarning, stacklevel=2)
    snapshots[history[-1].iteration] = mesh.vertices
    first = views[0]
    return MorphResult(
        mesh, snapshots, history, first.mask, first.camera, stopped, message, tuple(views), faces
    )


def _refiner(refine, strategy, camera: Camera):
    """The refine hook of :func:`morph` (``"auto"``: remesh with the hybrid strategy only)."""
    from otsil.boundary import Hybrid
    from otsil.schedule import Remesher

    if isinstance(refine, str):
        if refine != "auto":
            raise ValueError(f"refine must be 'auto', a callable or None, got {refine!r}")
        return Remesher(camera) if isinstance(strategy, Hybrid) else None
    if refine is not None and not callable(refine):
        raise TypeError(f"refine must be 'auto', a callable or None, got {type(refine).__name__}")
    return refine


def _transfer(old: Mesh, new: Mesh):
    from otsil.remesh import transfer

    return lambda values: transfer(values, old, new)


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


def _scores(mesh: Mesh, views, topology) -> tuple[float, ...]:
    """IoU per view; ``topology`` is :func:`otsil.raster.mask_topology` of the faces."""
    from otsil.metrics import iou
    from otsil.raster import rasterize_mask

    return tuple(iou(rasterize_mask(mesh, v.camera, topology=topology), v.mask) for v in views)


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
    from tqdm.auto import tqdm

    return tqdm(total=total, disable=not enabled, unit="it", dynamic_ncols=True, leave=False)
