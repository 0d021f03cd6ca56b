"""Shape from several silhouettes without hand tuning: find the shape, refine, then carve.

A sphere morphed by several calibrated views first needs large, smooth steps
to find the overall shape (Large Steps, λ = 19, on the coarse start mesh);
then enough vertices that each view's outline can bend into its details, and
a velocity that pulls each view's outline onto its target's outline where the
transport leaves it short (thin parts, whose few pixels weigh little against
the body's) or webbed (notches between parts). :class:`ContourTransport` is
that velocity: faded centroids transport plus the contour force of
:func:`otsil.multiview.contour_force`, an active contour per view whose
direction is read off the mesh's own rendered silhouette, and the growth
force of :func:`otsil.multiview.growth_force`, which pulls an outline along
the whole length of a part it misses; the ``"rim"`` rule
(:func:`otsil.multiview.combine_velocities`) keeps each view's part only on
that view's outline. :func:`carve_views` runs the phases as successive
:func:`otsil.morph` runs in one iteration budget, remeshing every few
iterations after the first (faces stretched into a growing part are split
again). Each remeshing, and a last one after the final iteration, first
projects the mesh onto the visual hull's constraints (``CarvingSchedule.clip``):
the mesh is rebuilt as the outline of the region it encloses inside the
views' visual hull (:func:`project_to_views`: :func:`otsil.untangle.region_field`,
:func:`hull_occupancy`), grown by the hull's cells on every target pixel that
region leaves uncovered (``CarvingSchedule.cover``, :func:`cover_views`).
The velocities grow what is missing; the projection removes what no view
allows, and with it any part of the surface turned inside out or crossing
itself (a flattening sphere's layers pass through each other), and restores
what a view requires and the morph grew at a depth the hull does not allow
(a thin part seen broad in one view and edge-on in another): the result lies
inside every mask and covers it, up to the grid. Nothing is
chosen per model: a phase ends when its mean IoU over the views has stopped
rising (the :class:`otsil.StopRule` plateau, ``patience`` and
``min_delta``; where a phase remeshes, between the IoUs just after consecutive
remeshings: :func:`stalled`)
or its share of the budget is spent, and the refined
mesh's edges are set in image space (about ``edge_pixels`` pixels in the view
that sees them largest, :func:`otsil.remesh.image_edge_length`), so the
vertex count follows the views' resolution and the object's size in them.
:func:`otsil.morph` uses it when it is given several views and its strategy,
integrator and refinement are left at their defaults. What was measured:
``docs/results.md`` (several views with the defaults).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from otsil.mesh import Mesh

__all__ = [
    "Phase",
    "CarvingSchedule",
    "ContourTransport",
    "DEFAULT_PHASES",
    "carve_views",
    "refine_for_views",
    "project_to_views",
    "cover_views",
    "hull_bounds",
    "hull_occupancy",
    "stalled",
]


@dataclass(frozen=True)
class Phase:
    """One phase of a :class:`CarvingSchedule`: a strategy and Large Steps' settings.

    Attributes
    ----------
    name : str
    strategy : str
        A key of :data:`otsil.STRATEGIES`, or ``"contour"`` (:class:`ContourTransport`).
    strategy_options : dict
    lr, lambda_ : float
        Large Steps' step size and smoothing weight (:class:`otsil.LargeSteps`).
    fill : float
        Groove-filling gain of the ``"rim"`` rule (``combine_options["fill"]``).
    refine : bool
        Remesh to the image-space edge length before the phase starts.
    remesh_every : int or None
        Also remesh every this many iterations during the phase (None: never),
        so faces stretched into a growing part are split again.
    share : float
        Largest share of the whole iteration budget the phase may take (the
        last phase takes what is left).
    """

    name: str
    strategy: str
    strategy_options: dict = field(default_factory=dict)
    lr: float = 0.3
    lambda_: float = 19.0
    fill: float = 1.0
    refine: bool = False
    remesh_every: int | None = None
    share: float = 1.0


#: Find the shape on the start mesh; refine and pull the outlines onto the targets'
#: and along the parts they miss (remeshing every 10 iterations); then the same at a
#: smaller step, the transport always at full weight and the forces doubled. No groove
#: filling after the shape phase: the visual-hull clip of :class:`CarvingSchedule`
#: carves the concavities the views show, which the filling would lift back.
DEFAULT_PHASES = (
    Phase("shape", "centroids", {"weights": "area"}, lr=0.3, share=0.3),
    Phase("detail", "contour", {"grow": 1.0}, lr=0.1, lambda_=5.5, fill=0.0, refine=True,
          remesh_every=10, share=0.4),
    Phase("carve", "contour", {"fade": 0.0, "gain": 2.0, "grow": 1.0}, lr=0.03, lambda_=5.5,
          fill=0.0, refine=True, remesh_every=10),
)  # fmt: skip


@dataclass(frozen=True)
class CarvingSchedule:
    """How :func:`carve_views` moves from phase to phase.

    Attributes
    ----------
    phases : tuple of Phase
    edge_pixels : float
        Edge length of a refined mesh in pixels, in the view where the edge
        projects longest.
    patience, min_delta : int, float
        A phase's pass (not the last phase's) ends when the mean IoU has not
        risen by more than ``min_delta`` for ``patience`` iterations; in a
        phase that remeshes, comparing only the IoUs just after consecutive
        remeshings (:func:`stalled`).
    clip : bool
        Project onto the visual hull's constraints: at every remeshing (a
        phase's refinement and its ``remesh_every``), and once more after the
        last iteration on cells half as large, rebuild the mesh as the outline
        of the region it encloses inside the views' visual hull
        (:func:`refine_for_views` with ``clip_to``). No part of the result then
        projects outside any view's mask, and no part of it is turned inside
        out or crosses itself.
    clip_cell : float
        The clip's grid cell during the run, as a share of the median refined
        edge length (the last projection uses half of it); a part thinner than
        about a cell does not survive the rebuild.
    cover : bool
        With ``clip``, also grow each projection onto the target pixels it
        leaves uncovered (:func:`cover_views`): the hull's cells on those rays
        are added, so the surface meets both silhouette constraints, inside
        every mask and covering it.
    """

    phases: tuple[Phase, ...] = DEFAULT_PHASES
    edge_pixels: float = 3.0
    patience: int = 12
    min_delta: float = 1e-3
    clip: bool = True
    clip_cell: float = 1.0
    cover: bool = True

    def __post_init__(self):
        if not self.phases:
            raise ValueError("a carving schedule needs at least one phase")
        if not (np.isfinite(self.edge_pixels) and self.edge_pixels > 0):
            raise ValueError(f"edge_pixels must be a positive number, got {self.edge_pixels!r}")
        c = self.clip_cell
        if isinstance(c, bool) or not (np.isfinite(c) and c > 0):
            raise ValueError(f"clip_cell must be a positive number, got {self.clip_cell!r}")
        p = self.patience
        if isinstance(p, bool) or int(p) != p or p < 1:
            raise ValueError(f"patience must be a positive integer, got {self.patience!r}")
        for phase in self.phases:
            e = phase.remesh_every
            if e is not None and (isinstance(e, bool) or int(e) != e or e < 1):
                raise ValueError(
                    f"phase {phase.name!r}: remesh_every must be a positive integer or None, "
                    f"got {e!r}"
                )


@dataclass(frozen=True)
class ContourTransport:
    """A velocity estimator for one view: faded transport plus the contour force.

    ``min(1, (1 − IoU) / fade) · transport + gain · force + grow · growth``, with the transport
    that of the centroid strategy (:class:`otsil.strategies.Centroids`, masses
    ``weights``), the force :func:`otsil.multiview.contour_force` of the view's
    target (``reach`` pixels at most) and the IoU the view's own at the
    camera's resolution. The transport places the mass while the silhouette
    is far off; the force, kept by the ``"rim"`` rule only on the view's
    outline, pulls that outline onto the target's, which the transport alone
    leaves a few pixels short in thin parts (the mass of a limb's few pixels
    is small against the body's).

    Parameters
    ----------
    gain : float
        Weight of the force (pixels of outline motion per unit step).
    reach : float
        Largest force in pixels.
    fade : float
        0: the transport always at full weight.
    weights : {"area", "uniform"}
        The centroids' masses.
    grow : float
        Weight of :func:`otsil.multiview.growth_force` (0: off), which pulls the
        outline along a missing part's whole length.
    """

    name: ClassVar[str] = "contour"
    summary: ClassVar[str] = "centroids transport plus the contour force (several views)"
    gain: float = 1.0
    reach: float = 8.0
    fade: float = 0.2
    weights: str = "area"
    grow: float = 0.0

    def __post_init__(self):
        for name in ("gain", "reach", "fade", "grow"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")
        if self.weights not in ("area", "uniform"):
            raise ValueError(f"weights must be 'area' or 'uniform', got {self.weights!r}")

    def velocity(self, mesh: Mesh, camera, target, *, solver: str = "auto", warm_start=None,
                 **transport_options):  # fmt: skip
        """The estimate of :class:`otsil.strategies.Centroids` with the force added."""
        from otsil.estimator import Target, VelocityEstimate
        from otsil.metrics import iou
        from otsil.multiview import contour_force, growth_force, signed_distance
        from otsil.raster import rasterize_mask
        from otsil.strategies import Centroids

        t = Target.coerce(target)
        if t.mask is None:
            raise ValueError("the contour force needs a target mask, not (points, masses)")
        est = Centroids(weights=self.weights).velocity(
            mesh, camera, t, solver=solver, warm_start=warm_start, **transport_options
        )
        t0 = time.perf_counter()
        rendered = rasterize_mask(mesh, camera)
        weight = 1.0 if self.fade == 0 else min(1.0, (1.0 - iou(rendered, t.mask)) / self.fade)
        force = contour_force(mesh, camera, signed_distance(t.mask), self.reach, rendered=rendered)
        velocity = weight * est.velocity + self.gain * force
        if self.grow:
            velocity = velocity + self.grow * growth_force(
                mesh, camera, t.mask, self.reach, rendered=rendered
            )
        seconds = dict(est.seconds)
        seconds["lift"] = seconds.get("lift", 0.0) + time.perf_counter() - t0
        return VelocityEstimate(
            velocity, est.cost, est.n_samples, est.n_targets,
            seconds, est.transport, est.samples, est.warm_start,
        )  # fmt: skip


def refine_for_views(
    mesh: Mesh,
    cameras: Sequence,
    edge_pixels: float,
    *,
    clip_to=None,
    cell: float = 1.0,
    cover: bool = False,
) -> Mesh:
    """``mesh`` remeshed isotropically so its edges project to about ``edge_pixels`` pixels.

    The per-vertex target is the smallest over the cameras of
    :func:`otsil.remesh.image_edge_length`: the view that sees a part largest
    sets its resolution. ``clip_to``: (camera, mask) pairs; the mesh is first
    projected onto their silhouettes (:func:`project_to_views`, on cells of
    ``cell`` times the median target length, with ``cover``), which also
    undoes any part turned inside out or crossing itself. A rebuilt surface the
    remesher refuses (marching cubes can leave a non-manifold edge where two
    cells touch along an edge only), or a mesh enclosing no cell inside the
    hull, is left as it was and remeshed.
    """
    from otsil.errors import BehindCameraError
    from otsil.remesh import image_edge_length, remesh

    def lengths(m):
        return np.min([image_edge_length(m, c, edge_pixels) for c in cameras], axis=0)

    if clip_to is not None:
        step = cell * float(np.median(lengths(mesh)))
        try:
            new = project_to_views(mesh, clip_to, step, cover=cover)
            return remesh(new, lengths(new))
        except BehindCameraError:  # a bug, not a clip that fails: say so
            raise
        except ValueError:  # nothing inside the hull, or a non-manifold edge: keep the mesh
            pass
    return remesh(mesh, lengths(mesh))


def project_to_views(mesh: Mesh, views: Sequence, step: float, *, cover: bool = True) -> Mesh:
    """A closed surface inside the views' visual hull, from the region ``mesh`` encloses.

    The region ``mesh`` encloses, cut by the visual hull of ``views`` ((camera,
    mask) pairs): :func:`otsil.untangle.region_field` with
    :func:`hull_occupancy` on a grid of cell size ``step``, its largest part.
    No part of it then projects outside any view's mask (the hull's
    constraint: what no view allows is removed). With ``cover``, the other
    silhouette constraint too (:func:`cover_views`): every target pixel the
    cut region leaves uncovered gets the hull's cells on its ray, so the
    outline covers the masks as well as it stays inside them. Returns the
    outline (:func:`otsil.untangle.outline`; remesh it, marching cubes'
    triangles are uneven).

    Raises
    ------
    ValueError
        If the region has no cell inside the hull (make ``step`` smaller).
    """
    from otsil.untangle import outline, region_field

    bounds = hull_bounds(views, mesh) if cover else None
    grid = region_field(mesh, step, lambda p: hull_occupancy(views, p, step), bounds)
    if cover:
        grid = cover_views(grid, views, outline(grid))
    return outline(grid)


def hull_bounds(views: Sequence, mesh: Mesh, cells: int = 48):
    """A box (two corners (3,)) holding the views' visual hull near ``mesh``, or None.

    The views' :func:`hull_occupancy` on a coarse grid (``cells`` a side) over
    the mesh's bounding box grown to three times its size about its centre;
    the box of the cells that are not outside, one cell wider. None when all
    are outside.
    """
    from otsil.untangle import WindingGrid, cell_centres

    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    size = float(np.max(hi - lo))
    step = 3.0 * size / cells
    origin = 0.5 * (lo + hi) - 1.5 * size
    centres = cell_centres(WindingGrid(np.empty((cells,) * 3), origin, step))
    kept = centres[hull_occupancy(views, centres, step) > 0]
    if not len(kept):
        return None
    return kept.min(axis=0) - step, kept.max(axis=0) + step


def cover_views(grid, views: Sequence, surface: Mesh):
    """A region field (:func:`otsil.untangle.region_field`) grown onto the views' uncovered pixels.

    ``surface`` is the field's outline. In each view, the target pixels its
    silhouette does not cover are the misses; a cell whose centre projects
    onto a miss of any view takes the larger of its value and its
    :func:`hull_occupancy` (so only cells inside the hull are added, up to
    the whole hull on that ray), and the largest connected part is kept. A
    region that misses a thin part of a view (a wing the morph grew at the
    wrong depth, which the hull's cut removed) gets the hull's part there.
    Returns a new :class:`otsil.untangle.WindingGrid`.
    """
    from otsil.raster import rasterize_mask
    from otsil.untangle import WindingGrid, cell_centres, keep_largest

    centres = cell_centres(grid)
    wanted = np.zeros(len(centres), dtype=bool)
    for camera, mask in views:
        miss = np.asarray(mask, dtype=bool) & ~rasterize_mask(surface, camera)
        if not miss.any():
            continue
        uv = _project_in_front(camera, centres)
        with np.errstate(invalid="ignore"):
            j, i = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        seen = np.isfinite(uv).all(axis=1) & (i >= 0) & (i < camera.height)
        seen &= (j >= 0) & (j < camera.width)
        hit = np.flatnonzero(seen)
        wanted[hit[miss[i[hit].astype(np.int64), j[hit].astype(np.int64)]]] = True
    cells = np.flatnonzero(wanted)
    field = grid.values.copy()
    field.flat[cells] = np.maximum(
        field.flat[cells], hull_occupancy(views, centres[cells], grid.step)
    )
    keep_largest(field)
    return WindingGrid(field, grid.origin, grid.step)


def hull_occupancy(views: Sequence, points: np.ndarray, step: float) -> np.ndarray:
    """How far inside the views' visual hull each point (N, 3) lies, as a value in [0, 1].

    ``clip(½ + d / step, 0, 1)`` with d the smallest over the views of the
    target mask's :func:`otsil.multiview.signed_distance` at the point's
    projection (bilinear), turned into world units at the point's depth
    (``Z / f`` per pixel): ½ on the hull's outline, rising to 1 within half
    a ``step`` inside it and falling to 0 within half a step outside. A point
    projecting outside a view's image, or lying behind its camera, is outside.
    """
    from scipy.ndimage import map_coordinates

    from otsil.multiview import signed_distance

    d = np.full(len(points), np.inf)
    for camera, mask in views:
        uv = _project_in_front(camera, points)
        rows, cols = uv[:, 1] - 0.5, uv[:, 0] - 0.5
        sdf = signed_distance(mask)
        if not np.isfinite(sdf).all():  # an empty mask carves everything, a full one nothing
            d = np.minimum(d, sdf.flat[0])
            continue
        seen = np.isfinite(uv).all(axis=1) & (rows >= 0) & (rows <= camera.height - 1)
        seen &= (cols >= 0) & (cols <= camera.width - 1)
        px = np.full(len(points), -np.inf)
        per_pixel = (1.0 / camera.focal if camera.orthographic
                     else camera.to_camera(points[seen])[:, 2] / camera.focal)  # fmt: skip
        px[seen] = map_coordinates(sdf, [rows[seen], cols[seen]], order=1) * per_pixel
        d = np.minimum(d, px)
    return np.clip(0.5 + d / step, 0.0, 1.0)


def _project_in_front(camera, points: np.ndarray) -> np.ndarray:
    """Pixel positions (N, 2) of ``points``, NaN for those at or behind a perspective camera."""
    if camera.orthographic:
        return camera.project(points)[0]
    uv = np.full((len(points), 2), np.nan)
    front = camera.to_camera(points)[:, 2] > camera.near
    uv[front] = camera.project(points[front])[0]
    return uv


def carve_views(
    mesh: Mesh,
    views: Sequence,
    iterations: int,
    *,
    schedule: CarvingSchedule = CarvingSchedule(),
    target_iou: float | None = None,
    patience: int | None = None,
    min_delta: float = 1e-4,
    save=(0, 10, 25, 50, 100, 200),
    callback: Callable | None = None,
    solver: str = "auto",
    transport_options: dict | None = None,
    progress: bool = False,
    combine: str = "rim",
    combine_options: dict | None = None,
):
    """Morph ``mesh`` into several views through the :class:`CarvingSchedule`'s phases.

    Parameters
    ----------
    mesh : Mesh
        The start mesh, already in the views' frame (not normalised here).
    views : list of (Camera, mask) pairs
        As :func:`otsil.morph` takes them.
    iterations : int
        The budget of steps over all phases.
    target_iou, patience, min_delta, save, callback, solver, transport_options, progress
        As in :func:`otsil.morph`, over the whole run (iterations numbered
        across the phases); the stop rules apply to the last phase (its
        ``patience`` read as :func:`stalled` reads it), and
        ``target_iou`` and ``callback`` to every phase.
    combine, combine_options
        The combination rule; ``combine_options["fill"]`` overrides every
        phase's groove-filling gain.

    Returns
    -------
    MorphResult
        One history over the phases (each phase's iteration 0 dropped after
        the first); ``faces`` records the remeshings. With
        ``schedule.clip`` the result is the last iterate projected onto the
        visual hull: the last record's IoUs, the last snapshot and the faces
        recorded at the last iteration are the projected mesh's (the callback
        saw the iterate before the projection).
    """
    from otsil.morph import MorphResult, _save_rule

    keep = _save_rule(save)
    history, snapshots, faces = [], {0: mesh.vertices}, {0: mesh.faces}
    stopped, message, result = "iterations", "", None
    done, startup = 0, 0.0  # the phases' start-ups (what each first loads)
    cams = [c for c, _ in views]
    for k, phase in enumerate(schedule.phases):
        last = k == len(schedule.phases) - 1
        share = iterations if last else max(1, round(phase.share * iterations))
        end = min(iterations, done + share)
        if done >= end and result is not None:
            break
        if phase.refine and done > 0:
            mesh = refine_for_views(
                mesh,
                cams,
                schedule.edge_pixels,
                clip_to=tuple(views) if schedule.clip else None,
                cell=schedule.clip_cell,
                cover=schedule.cover,
            )
            faces[done + 1] = mesh.faces
        result = _run_phase(mesh, views, phase, end - done, done, last, schedule, keep,
                            snapshots, callback, target_iou, patience, min_delta, solver,
                            transport_options, progress, combine, combine_options)  # fmt: skip
        faces.update({done + it: f for it, f in result.faces.items() if it > 0})
        recs = result.history if not history else result.history[1:]
        history += [replace(r, iteration=r.iteration + done) for r in recs]
        mesh, done = result.mesh, done + result.history[-1].iteration
        stopped, message = result.stopped, result.message
        startup += result.startup
        if stopped not in ("iterations", "stalled") or done >= iterations:
            break  # reached the target, stopped by the caller, diverged or failed
    if schedule.clip and stopped in ("iterations", "stalled", "target_iou", "callback"):
        # the last projection on a finer grid: it is the result
        mesh = refine_for_views(
            mesh,
            cams,
            schedule.edge_pixels,
            clip_to=tuple(views),
            cell=0.5 * schedule.clip_cell,
            cover=schedule.cover,
        )
        scores = _view_ious(mesh, views)
        history[-1] = replace(history[-1], iou=float(np.mean(scores)), view_iou=scores)
        faces[history[-1].iteration] = mesh.faces
    snapshots[history[-1].iteration] = mesh.vertices
    first = result.views[0]
    return MorphResult(
        mesh, snapshots, history, first.mask, first.camera, stopped, message, result.views, faces,
        startup,
    )  # fmt: skip


def _run_phase(mesh, views, phase, budget, offset, last, schedule, keep, snapshots, callback,
               target_iou, patience, min_delta, solver, transport_options, progress, combine,
               combine_options):  # fmt: skip
    """One :func:`otsil.morph` run of ``phase``, numbering its iterations from ``offset``."""
    from otsil.morph import morph

    wait = patience if last else schedule.patience
    delta = min_delta if last else schedule.min_delta
    # the phase's IoUs by iteration (morph's hook sees iteration 1 on), where remeshed
    ious, starts = [float(np.mean(_view_ious(mesh, views)))], [0] if phase.remesh_every else None
    faces, stall = [mesh.faces], [False]

    def hook(record, m):
        it = record.iteration + offset
        if keep(it):
            snapshots[it] = m.vertices
        if callback is not None and callback(replace(record, iteration=it), m):
            return True
        # the first record on new faces follows a remeshing (and its clip)
        if starts is not None and m.faces is not faces[0] and not np.array_equal(m.faces, faces[0]):
            starts.append(record.iteration)
        faces[0] = m.faces
        ious.append(record.iou)
        reached = target_iou is not None and record.iou >= target_iou
        stall[0] = wait is not None and not reached and stalled(ious, starts, wait, delta)
        return stall[0]

    result = morph(
        mesh, list(views), strategy=_ESTIMATORS.get(phase.strategy, phase.strategy),
        strategy_options=phase.strategy_options,
        integrator="largesteps", integrator_options={"lr": phase.lr, "lambda_": phase.lambda_},
        iterations=budget, normalize=False, target_iou=target_iou, patience=None,
        save=None, callback=hook, solver=solver, transport_options=transport_options,
        progress=progress, combine=combine,
        combine_options={"fill": phase.fill, **(combine_options or {})},
        refine=_ViewRemesher(tuple(c for c, _ in views), schedule.edge_pixels, phase.remesh_every,
                             tuple(views) if schedule.clip else None, schedule.clip_cell,
                             schedule.cover)
        if phase.remesh_every else None,
    )  # fmt: skip
    # the stall rule stops through the hook: say so as morph's own rule would
    return replace(result, stopped="stalled") if stall[0] else result


def stalled(
    ious: Sequence[float], starts: Sequence[int] | None, patience: int, min_delta: float
) -> bool:
    """The plateau rule of a :class:`CarvingSchedule`'s phases: has the IoU stopped rising?

    ``ious[i]`` is the phase's mean IoU after iteration i (``ious[0]`` its
    start). Without remeshing (``starts`` None) this is the rule of
    :class:`otsil.StopRule`: no rise of more than ``min_delta`` over the best
    for ``patience`` iterations. A remeshing with the visual-hull clip moves
    the iterate at once (the clip removes what lies outside the hull: the
    IoU jumps) and the steps after it move it back towards the velocity's
    balance (the IoU sags), so IoUs on the two sides of a remeshing, or at
    different distances after one, are not comparable. With ``starts``, the
    indices of the first IoU on each remeshed mesh (and 0), only those IoUs
    are compared, and only when one arrives: the phase has stalled when the
    last is ``patience`` or more iterations after the last of them that rose
    by more than ``min_delta`` over the best before it.
    """
    if starts is None:
        from otsil.morph import iterations_since_best

        return iterations_since_best(ious, min_delta) >= patience
    now = len(ious) - 1
    marks = sorted(i for i in starts if i <= now)
    if not marks or marks[-1] != now:  # between remeshings the sag is not read
        return False
    best, at = ious[marks[0]], marks[0]
    for i in marks[1:]:
        if ious[i] > best + min_delta:
            best, at = ious[i], i
    return now - at >= patience


def _view_ious(mesh: Mesh, views) -> tuple[float, ...]:
    from otsil.metrics import iou
    from otsil.raster import rasterize_mask

    return tuple(float(iou(rasterize_mask(mesh, c), m)) for c, m in views)


#: Estimators of this module a :class:`Phase` may name besides :data:`otsil.STRATEGIES`.
_ESTIMATORS = {"contour": ContourTransport}


@dataclass(frozen=True)
class _ViewRemesher:
    """A :class:`otsil.morph.Refiner`: :func:`refine_for_views` every ``every`` iterations."""

    cameras: tuple
    edge_pixels: float
    every: int
    clip_to: tuple | None = None
    cell: float = 1.0
    cover: bool = False

    def __call__(self, record, mesh: Mesh) -> Mesh | None:
        it = record.iteration
        if it == 0 or it % self.every:
            return None
        return refine_for_views(
            mesh,
            self.cameras,
            self.edge_pixels,
            clip_to=self.clip_to,
            cell=self.cell,
            cover=self.cover,
        )
