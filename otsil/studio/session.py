"""One studio page's state: the mesh, its silhouette, the edits, and at most one morph run.

Nothing here knows about HTTP: :mod:`otsil.studio.server` turns requests into
calls on a :class:`Session` and streams a :class:`Run`'s events. The edit
maths is :mod:`otsil.edit`'s; this module only chooses the parameters a
page's gestures imply (a rotation turns a whole selected box rigidly about a
pivot the page proposes where the selection joins the rest) and keeps an
undo stack.

Coordinates are otsil's pixel convention: ``(x, y)`` in pixels, x right, y
down, pixel (row ``i``, column ``j``) centred at ``(j + 0.5, i + 0.5)``.
"""

from __future__ import annotations

import base64
import io
import math
import tempfile
import threading
import traceback
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from otsil.camera import Camera
from otsil.mesh import Mesh

__all__ = [
    "STRATEGIES",
    "FollowOptions",
    "Session",
    "Run",
    "Busy",
    "edit_region",
    "region_iou",
    "png_bytes",
]

#: The morph strategies the page offers, its default first (``otsil animate``'s).
STRATEGIES = ("hybrid", "pixels-w1", "pixels", "centroids", "vertices")
#: The warp methods of :func:`otsil.edit.warp_points` the page offers.
WARP_METHODS = ("mls-rigid", "mls-similarity", "mls-affine")
MAX_CONTROL_POINTS = 64
MAX_ITERATIONS = 1000
REGION_MARGIN = 5  # pixels: the edited region is the changed pixels dilated by this much


class Busy(RuntimeError):
    """A page asked for a second morph while its first is still running."""


def _number(value, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must lie in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _integer(value, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be a whole number, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must lie in [{lo}, {hi}], got {value}")
    return value


def _point_list(value, name: str) -> np.ndarray:
    if not isinstance(value, list) or not 1 <= len(value) <= MAX_CONTROL_POINTS:
        raise ValueError(f"{name} must be a list of 1 to {MAX_CONTROL_POINTS} [x, y] points")
    for p in value:
        if not isinstance(p, list) or len(p) != 2:
            raise ValueError(f"{name} must hold [x, y] pairs, got {p!r}")
        for v in p:
            _number(v, f"a coordinate in {name}")
    return np.asarray(value, dtype=np.float64)


@dataclass(frozen=True)
class FollowOptions:
    """How the mesh follows an edit: :func:`otsil.morph` settings the page can change.

    The defaults are ``otsil animate``'s (:mod:`otsil.animation`): the hybrid
    strategy, Large Steps with the strategy's step size
    (:func:`otsil.animation.step_size`), no remeshing, 100 iterations, a
    frame every 2.
    """

    strategy: str = STRATEGIES[0]
    lr: float | None = None  # None: otsil animate's Large Steps step size for the strategy
    iterations: int = 100
    save_every: int = 2

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(
                f"unknown strategy {self.strategy!r}; choose one of {', '.join(STRATEGIES)}"
            )
        if self.lr is None:
            from otsil.animation import step_size

            object.__setattr__(self, "lr", step_size(self.strategy))
        _number(self.lr, "step size", 1e-6, 10.0)
        _integer(self.iterations, "iterations", 1, MAX_ITERATIONS)
        _integer(self.save_every, "frame interval", 1, MAX_ITERATIONS)

    @classmethod
    def from_json(cls, obj) -> FollowOptions:
        """Options from a page's JSON object; unknown keys are refused by name."""
        if not isinstance(obj, Mapping):
            raise ValueError("follow options must be a JSON object")
        known = {"strategy", "lr", "iterations", "save_every"}
        unknown = sorted(set(obj) - known)
        if unknown:
            raise ValueError(f"unknown follow options {unknown}; known: {sorted(known)}")
        return cls(**obj)

    def to_json(self) -> dict:
        return asdict(self)


def png_bytes(image: np.ndarray) -> bytes:
    """PNG file contents of a bool mask (grey 0/255, as :func:`otsil.io.write_mask`) or RGB."""
    from PIL import Image

    a = np.asarray(image)
    if a.dtype == np.bool_:
        a = np.where(a, 255, 0).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def edit_region(original: np.ndarray, edited: np.ndarray, margin: int = REGION_MARGIN):
    """The pixels an edit changed, dilated by ``margin`` pixels, (H, W) bool."""
    from scipy.ndimage import binary_dilation

    changed = np.asarray(original, bool) ^ np.asarray(edited, bool)
    return binary_dilation(changed, iterations=margin) if margin > 0 and changed.any() else changed


def region_iou(mask: np.ndarray, target: np.ndarray, region: np.ndarray) -> float:
    """IoU of ``mask`` and ``target`` counted on the pixels of ``region`` (1 when both empty)."""
    a, b = mask & region, target & region
    union = int((a | b).sum())
    return 1.0 if union == 0 else int((a & b).sum()) / union


def _box_mask(shape, box) -> np.ndarray:
    x0, y0, x1, y1 = box
    x, y = np.arange(shape[1]) + 0.5, np.arange(shape[0]) + 0.5  # pixel centres
    return ((y0 <= y) & (y <= y1))[:, None] & ((x0 <= x) & (x <= x1))[None, :]


class Session:
    """A page's mesh, camera, original silhouette and stack of edited masks.

    Parameters
    ----------
    mesh : Mesh
        The mesh to edit, in the frame the camera sees (normalise it first).
    resolution : int
        Square image size in pixels.
    view : str
        :meth:`otsil.Camera.default` view.
    name : str
        Shown on the page.
    """

    def __init__(self, mesh: Mesh, resolution: int = 256, view: str = "front", name: str = "mesh"):
        from otsil.raster import rasterize_mask

        if not isinstance(mesh, Mesh):
            raise TypeError(f"mesh must be an otsil Mesh, got {type(mesh).__name__}")
        if isinstance(resolution, bool) or not isinstance(resolution, int) or resolution < 16:
            raise ValueError(
                f"resolution must be an integer of at least 16 pixels, got {resolution}"
            )
        self.mesh, self.name = mesh, name
        self.camera = Camera.default(resolution, view=view)
        self.original = rasterize_mask(mesh, self.camera)
        if not self.original.any():
            raise ValueError("the mesh's silhouette is empty in this view; normalise the mesh")
        self._masks = [self.original]
        self._lock = threading.Lock()
        self.run: Run | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.original.shape

    @property
    def edited(self) -> np.ndarray:
        with self._lock:
            return self._masks[-1]

    @property
    def n_edits(self) -> int:
        with self._lock:
            return len(self._masks) - 1

    # ------------------------------------------------------------------ edits

    def compute(self, edit) -> np.ndarray:
        """The current mask with ``edit`` applied (not kept): a page's JSON edit.

        ``{"kind": "warp", "src": [[x, y], ...], "dst": [[x, y], ...], "method": "mls-rigid"}``
        moves control points (equal pairs pin), :func:`otsil.edit.warp_points`.
        ``{"kind": "rotate", "box": [x0, y0, x1, y1], "pivot": [x, y], "angle": degrees}``
        turns the foreground inside the box rigidly about the pivot
        (counter-clockwise as displayed), :func:`otsil.edit.rotate_region`
        with a radius that reaches every corner of the box.
        """
        from otsil.edit import rotate_region, warp_points

        if not isinstance(edit, Mapping):
            raise ValueError("an edit must be a JSON object with a 'kind'")
        kind, current = edit.get("kind"), self.edited
        if kind == "warp":
            _only(edit, {"kind", "src", "dst", "method"})
            method = edit.get("method", WARP_METHODS[0])
            if method not in WARP_METHODS:
                raise ValueError(
                    f"unknown warp method {method!r}; choose {', '.join(WARP_METHODS)}"
                )
            src, dst = _point_list(edit.get("src"), "src"), _point_list(edit.get("dst"), "dst")
            return warp_points(current, src, dst, method=method)
        if kind == "rotate":
            _only(edit, {"kind", "box", "pivot", "angle"})
            box = self._box(edit.get("box"))
            pivot = _point_list([edit.get("pivot")], "pivot")[0]
            angle = _number(edit.get("angle"), "angle", -360.0, 360.0)
            x0, y0, x1, y1 = box
            corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]])
            radius = float(np.max(np.hypot(*(corners - pivot).T))) + 1.0
            region = _box_mask(self.shape, box)
            return rotate_region(current, pivot, angle, radius, 0.0, region=region)
        raise ValueError(f"unknown edit kind {kind!r}; use 'warp' or 'rotate'")

    def apply(self, edit) -> np.ndarray:
        """Apply ``edit`` (see :meth:`compute`) and keep the result; returns it."""
        out = self.compute(edit)
        with self._lock:
            self._masks.append(out)
        return out

    def set_mask(self, mask: np.ndarray) -> None:
        """Replace the edited mask by an uploaded one of the session's size."""
        from otsil.metrics import check_mask

        m = check_mask(mask, "uploaded mask")
        if m.shape != self.shape:
            h, w = self.shape
            raise ValueError(
                f"the uploaded mask is {m.shape[1]}x{m.shape[0]} pixels, the studio works at "
                f"{w}x{h}; render the mesh at that size (otsil render --res {w}) and edit that"
            )
        if not m.any():
            raise ValueError("the uploaded mask is empty (all black); white marks the silhouette")
        with self._lock:
            self._masks.append(m)

    def undo(self) -> None:
        with self._lock:
            if len(self._masks) > 1:
                self._masks.pop()

    def reset(self) -> None:
        with self._lock:
            del self._masks[1:]

    def _box(self, box) -> tuple[float, float, float, float]:
        if not isinstance(box, list) or len(box) != 4:
            raise ValueError("box must be [x0, y0, x1, y1] in pixels")
        x0, y0, x1, y1 = (_number(v, "a box coordinate") for v in box)
        x0, x1, y0, y1 = min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1)
        if not (self.edited & _box_mask(self.shape, (x0, y0, x1, y1))).any():
            raise ValueError("the selected box holds no part of the silhouette; drag over a limb")
        return x0, y0, x1, y1

    def pivot(self, box) -> list[float]:
        """Where to turn a selection by default: the middle of the seam joining it to the rest.

        The seam is the selected foreground pixels with an unselected foreground
        neighbour (4-connected); a selection that touches nothing turns about
        its own centroid.
        """
        x0, y0, x1, y1 = self._box(box)
        m = self.edited
        inside = _box_mask(self.shape, (x0, y0, x1, y1))
        part, rest = m & inside, m & ~inside
        near = np.zeros_like(rest)
        near[1:] |= rest[:-1]
        near[:-1] |= rest[1:]
        near[:, 1:] |= rest[:, :-1]
        near[:, :-1] |= rest[:, 1:]
        seam = part & near
        ii, jj = np.nonzero(seam if seam.any() else part)
        return [float(jj.mean() + 0.5), float(ii.mean() + 0.5)]

    def handles(self, count: int = 16) -> list[list[float]]:
        """``count`` control points spread evenly along the edited mask's outlines, (x, y).

        Each outline (a boundary curve at the 0.5 level) gets a share of the
        points proportional to its length, at least one.
        """
        from skimage.measure import find_contours

        count = _integer(count, "handle count", 1, MAX_CONTROL_POINTS)
        padded = np.pad(self.edited.astype(np.float64), 1)  # closes outlines at the border
        curves = [c - 1.0 for c in find_contours(padded, 0.5) if len(c) > 2]
        lengths = np.array([np.linalg.norm(np.diff(c, axis=0), axis=1).sum() for c in curves])
        order = np.argsort(-lengths)
        shares = np.maximum(1, np.round(count * lengths / lengths.sum()).astype(int))
        points: list[list[float]] = []
        for k in order:
            if len(points) >= count:
                break
            c = curves[k]
            seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(seg)])
            n = min(int(shares[k]), count - len(points))
            at = np.arange(n) * arc[-1] / n
            rows, cols = np.interp(at, arc, c[:, 0]), np.interp(at, arc, c[:, 1])
            # skimage puts pixel centres on integers; otsil on half-integers
            points += [[float(x + 0.5), float(y + 0.5)] for x, y in zip(cols, rows, strict=True)]
        return points

    # ------------------------------------------------------------------ following

    def follow(self, options: FollowOptions) -> Run:
        """Start morphing the mesh to the edited mask in a worker thread; one run at a time."""
        with self._lock:
            if self.run is not None and not self.run.finished:
                raise Busy("a morph is already running on this page; stop it first")
            target = self._masks[-1]
            if not (target ^ self.original).any():
                raise ValueError("the mask is not edited yet; drag a point or rotate a part first")
            self.run = Run(self.mesh, self.camera, self.original, target, options)
        self.run.start()
        return self.run

    def stop(self) -> None:
        run = self.run
        if run is not None:
            run.stop()


def _only(obj: Mapping, keys: set) -> None:
    unknown = sorted(set(obj) - keys)
    if unknown:
        raise ValueError(f"unknown fields {unknown} in the edit; expected {sorted(keys)}")


class Run:
    """A morph of ``mesh`` to ``target`` in a worker thread, its events kept for any listener.

    Events are ``(name, data)`` pairs: ``"frame"`` (iteration, IoU, IoU in the
    edited region, a base64 PNG of the shaded mesh with the target outline) at
    the start, after the first step (so the page shows motion at once), every
    ``save_every`` iterations and at the end; ``"progress"`` (iteration and IoUs)
    at the other iterations; then one ``"done"``
    (why it stopped) or ``"failed"`` (a message). :meth:`stop` ends the run after
    the current iteration, keeping what is done (the morph's ``callback``
    returns True; the worker installs no signal handler).
    """

    def __init__(self, mesh: Mesh, camera: Camera, original, target, options: FollowOptions):
        from otsil.raster import mask_topology

        self.mesh, self.camera, self.target, self.options = mesh, camera, target, options
        self.region = edit_region(original, target)
        self.events: list[tuple[str, dict]] = []
        self.frames: list[np.ndarray] = []
        self.final: Mesh | None = None
        self.finished = False
        self._topology = mask_topology(mesh.faces)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="otsil-studio-morph", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def wait(self, start: int, timeout: float) -> tuple[list[tuple[str, dict]], bool]:
        """Events from index ``start`` on (waiting up to ``timeout`` s for one), and finished."""
        with self._cond:
            if len(self.events) <= start and not self.finished:
                self._cond.wait(timeout)
            return self.events[start:], self.finished

    def _emit(self, name: str, data: dict, finished: bool = False) -> None:
        with self._cond:
            self.events.append((name, data))
            self.finished = self.finished or finished
            self._cond.notify_all()

    def _observe(self, iteration: int, iou: float, mesh: Mesh, frame: bool = False) -> None:
        from otsil.raster import rasterize_mask

        mask = rasterize_mask(mesh, self.camera, topology=self._topology)
        data = {
            "iteration": iteration,
            "iou": float(iou),
            "region_iou": region_iou(mask, self.target, self.region),
        }
        if frame or iteration == 1 or iteration % self.options.save_every == 0:
            from otsil.render import overlay_outline, shade

            img = overlay_outline(shade(mesh, self.camera), self.target)
            self.frames.append((np.clip(img, 0, 1) * 255).astype(np.uint8))
            png = base64.b64encode(png_bytes(self.frames[-1])).decode("ascii")
            self._emit("frame", {**data, "png": png})
        else:
            self._emit("progress", data)

    def _work(self) -> None:
        from otsil.animation import follow
        from otsil.metrics import iou
        from otsil.raster import rasterize_mask

        opts = self.options
        try:
            start = rasterize_mask(self.mesh, self.camera, topology=self._topology)
            self._observe(0, iou(start, self.target), self.mesh)

            def callback(record, mesh) -> bool:
                self._observe(record.iteration, record.iou, mesh)
                return self._stop.is_set()

            result = follow(  # no remeshing: the frames and the OBJ keep the mesh's faces
                self.mesh,
                self.target,
                self.camera,
                opts.strategy,
                lr=opts.lr,
                iterations=opts.iterations,
                save=None,
                callback=callback,
            )
            self.final = result.mesh
            last = result.history[-1]
            if last.iteration % opts.save_every:  # the last mesh is always a frame
                self._observe(last.iteration, last.iou, result.mesh, frame=True)
            stopped = "stopped" if result.stopped == "callback" else result.stopped
            self._emit(
                "done",
                {"stopped": stopped, "iteration": last.iteration, "iou": float(last.iou),
                 "message": result.message, "frames": len(self.frames)},
                finished=True,
            )  # fmt: skip
        except Exception as exc:  # the worker's only way to tell the page; bugs also go to stderr
            if not isinstance(exc, ValueError | TypeError):
                traceback.print_exc()
            self._emit("failed", {"message": " ".join(str(exc).split())}, finished=True)

    # ------------------------------------------------------------------ downloads

    def obj_bytes(self) -> bytes:
        """The final mesh as OBJ file contents (once the run has ended)."""
        from otsil.io import save_mesh

        if self.final is None:
            raise LookupError("the run has not finished yet; wait for it or press Stop")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "final.obj"
            save_mesh(self.final, path)
            return path.read_bytes()

    def gif_bytes(self, fps: int = 12) -> bytes:
        """The frames so far as an animated GIF (``otsil animate``'s frame rate)."""
        import imageio.v3 as iio

        frames = list(self.frames)
        if not frames:
            raise LookupError("no frame yet; press Follow and wait for the first one")
        return iio.imwrite("<bytes>", frames, extension=".gif", duration=1000 / fps, loop=0)
