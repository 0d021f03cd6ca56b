"""Write a morph's outputs: meshes, history tables, IoU plot, filmstrip, GIF and run record.

Every file is written atomically (a temporary file, then a rename), so an
interrupted run leaves complete files or none. ``run.json`` (:class:`RunRecord`)
records what was run (inputs with their SHA-256, settings, command line,
versions, machine) and lists every file the run wrote; it is rewritten as the
run goes, so even a killed run leaves the list, and ``--force`` removes exactly
those files before the next run into the folder (:func:`prepare_out_folder`).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import platform
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from otsil.io import atomic_path, is_partial, save_mesh, sha256
from otsil.mesh import Mesh
from otsil.morph import MorphResult
from otsil.render import overlay_outline, shade

__all__ = [
    "MANIFEST",
    "MORPH_OUTPUTS",
    "RunRecord",
    "BestMesh",
    "prepare_out_folder",
    "previous_outputs",
    "describe_input",
    "stop_reason",
    "write_outputs",
    "write_history",
    "plot_iou",
    "filmstrip",
    "write_gif",
    "snapshot_name",
    "render_frame",
    "SnapshotWriter",
]

#: The run record's file name.
MANIFEST = "run.json"
#: The files ``otsil morph`` writes besides the ``mesh_NNNN.obj`` snapshots.
MORPH_OUTPUTS = (
    "final.obj",
    "best.obj",
    "history.csv",
    "history.json",
    "iou.png",
    "filmstrip.png",
    "morph.gif",
    MANIFEST,
)
_SNAPSHOT = re.compile(r"mesh_\d{4,}\.obj")
#: Outline colour of the target in the pictures (as :func:`otsil.render.overlay_outline`).
TARGET_COLOUR = (0.85, 0.1, 0.1)
#: Packages whose versions a run record lists.
_PACKAGES = (
    "numpy", "scipy", "POT", "numba", "llvmlite", "trimesh", "libigl", "scikit-image",
    "matplotlib", "imageio", "pillow", "tqdm", "pooch",
)  # fmt: skip


def morph_writes(name: str) -> bool:
    """Whether ``otsil morph`` writes a file of this name (relative to its folder)."""
    return name in MORPH_OUTPUTS or _SNAPSHOT.fullmatch(name) is not None


# --------------------------------------------------------------------------- run records


def describe_input(role: str, spec) -> dict:
    """A run record's entry for one input: a registry name, or a file with its SHA-256."""
    from otsil.data import BUILTINS, MODELS
    from otsil.data import path as model_path

    if isinstance(spec, str) and spec in BUILTINS:
        return {"role": role, "name": spec, "kind": "built-in shape"}
    if isinstance(spec, str) and spec in MODELS:
        file = model_path(spec)
        return {"role": role, "name": spec, "path": str(file), "sha256": sha256(file)}
    if isinstance(spec, str | os.PathLike) and Path(spec).is_file():
        file = Path(spec).resolve()
        return {"role": role, "path": str(file), "sha256": sha256(file)}
    return {"role": role, "kind": type(spec).__name__}


def _versions() -> dict[str, str | None]:
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("otsil", *_PACKAGES):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _machine() -> dict:
    from otsil.limits import available_memory

    return {
        "system": platform.system(),
        "release": platform.release(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpus": os.cpu_count(),
        "memory_available": available_memory(),
    }


class RunRecord:
    """``run.json`` of one run: what was run, and every file the run wrote so far.

    Written when created and rewritten (atomically) by :meth:`wrote` and
    :meth:`finish`, so a run killed at any point leaves a record listing its
    files. File names are stored relative to the output folder.

    Parameters
    ----------
    out : Path
        The output folder (it must exist).
    command : sequence of str
        The command line.
    inputs : list of dict
        :func:`describe_input` entries.
    settings : dict
        Strategy, integrator and their options, resolution, view, ...
    """

    def __init__(self, out: Path, command: Sequence[str], inputs: list[dict], settings: dict):
        self.out = Path(out)
        versions = _versions()
        self.doc = {
            "otsil": versions["otsil"],
            "command": list(command),
            "inputs": inputs,
            "settings": settings,
            "versions": versions,
            "machine": _machine(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "status": "running",
            "files": [],
        }
        self._save()

    def wrote(self, path: Path) -> Path:
        """Add ``path`` (inside the folder) to the record's files; returns it."""
        name = Path(path).resolve().relative_to(self.out.resolve()).as_posix()
        if name not in self.doc["files"]:
            self.doc["files"].append(name)
            self._save()
        return Path(path)

    def finish(self, **fields) -> None:
        """Record how the run ended (``status``, results) and save."""
        self.doc.update(fields)
        self.doc["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self._save()

    def _save(self) -> None:
        with atomic_path(self.out / MANIFEST, overwrite=True) as tmp:
            tmp.write_text(json.dumps(self.doc, indent=1, default=_json_default))


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return repr(value)


def previous_outputs(out: Path) -> list[Path]:
    """The files the last run into ``out`` wrote, read from its ``run.json`` (and that file).

    Names that would leave the folder (absolute, ``..``) are ignored; an
    unreadable record gives an empty list (nothing is removed on a guess).
    """
    out = Path(out)
    try:
        doc = json.loads((out / MANIFEST).read_text())
        names = [n for n in doc.get("files", []) if isinstance(n, str)]
    except (OSError, ValueError, AttributeError):
        return []
    root = out.resolve()
    files = [out / MANIFEST]
    for name in names:
        p = out / name
        if not Path(name).is_absolute() and ".." not in Path(name).parts:
            with contextlib.suppress(OSError):
                if p.resolve().is_relative_to(root):
                    files.append(p)
    return files


def prepare_out_folder(
    out: Path,
    force: bool,
    inputs: Iterable[tuple[str, Path]] = (),
    writes: Callable[[str], bool] = morph_writes,
    clear: bool = True,
) -> None:
    """Check an output folder before a run and, with ``force``, remove the previous run's files.

    Refuses (``ValueError``, with the command line's option names): an
    ``out`` that is a file; a folder holding anything but leftover temporary
    files of killed writes, unless ``force``; and, even with ``force``, an
    input (``(role, path)`` pairs) inside the folder that this run would
    overwrite (``writes(name)``) or that the previous run wrote. With
    ``force`` it then deletes the files the previous run's ``run.json``
    lists, and in any case the leftover temporary files; nothing else.
    ``clear=False`` only checks (call it before validating the inputs, so a
    refused run removes nothing).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: file exists and is not a folder; give a folder name")
    if not out.is_dir():
        return
    entries = [p for p in out.iterdir() if not is_partial(p)]  # leftovers of killed writes
    if entries and not force:
        raise ValueError(
            f"output folder {out} exists and is not empty; pass --force to replace its "
            "previous run, or pick another --out"
        )
    previous = previous_outputs(out)
    doomed = {p.resolve() for p in previous}
    root = out.resolve()
    for role, path in inputs:
        p = Path(path).resolve()
        if not p.is_relative_to(root):
            continue
        if p in doomed or writes(p.relative_to(root).as_posix()):
            raise ValueError(
                f"{role} {path} lies in the output folder {out} and would be overwritten, even "
                "with --force; copy it out of the folder or pick another --out"
            )
    if not clear:
        return
    for p in [*(previous if force else []), *(q for q in out.rglob(".*") if is_partial(q))]:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    for d in sorted({p.parent for p in previous}, key=lambda q: -len(q.parts)):
        if d.resolve() != root:
            with contextlib.suppress(OSError):
                d.rmdir()  # only if empty


class BestMesh:
    """Callback that keeps the best iteration's mesh (``morph(callback=...)``, chained).

    It also keeps the last mesh it saw (``last``), so a run that raised can
    still save its finished work.
    """

    def __init__(self, then: Callable | None = None):
        self.then, self.iteration, self.iou, self.mesh = then, None, -np.inf, None
        self.last: tuple[int, Mesh] | None = None

    def __call__(self, record, mesh: Mesh):
        if record.iou > self.iou:
            self.iteration, self.iou, self.mesh = record.iteration, record.iou, mesh
        self.last = (record.iteration, mesh)
        return None if self.then is None else self.then(record, mesh)

    def of(self, result: MorphResult) -> tuple[int, Mesh]:
        """The best iteration of ``result`` (the start included) and its mesh.

        Without the mesh of the best iteration (not saved, not seen by this
        callback), the best of the saved iterations.
        """
        best = max(result.history, key=lambda r: r.iou)  # first of equals: the earliest
        if best.iteration in result.snapshots:
            return best.iteration, result.mesh_at(best.iteration)
        if self.mesh is not None and self.iteration == best.iteration:
            return self.iteration, self.mesh
        saved = [r for r in result.history if r.iteration in result.snapshots]
        it = max(saved, key=lambda r: r.iou).iteration
        return it, result.mesh_at(it)


def stop_reason(result: MorphResult, terminated: bool = False) -> str:
    """Why a run ended, in words (the command line's last line)."""
    n = result.history[-1].iteration
    its = f"{n} iteration" + ("" if n == 1 else "s")
    reasons = {
        "iterations": f"reached {its}",
        "target_iou": f"reached the target IoU after {its}",
        "stalled": f"the IoU stopped improving, after {its}",
        "callback": f"the callback asked to stop after {its}",
        "interrupted": (
            f"terminated (SIGTERM) after {its}"
            if terminated
            else f"interrupted (Ctrl-C) after {its}"
        ),
    }
    reasons["diverged"] = f"diverged after {its} ({result.message})"
    reasons["error"] = f"failed after {its} ({result.message})"
    return reasons.get(result.stopped, result.message or result.stopped)


def snapshot_name(iteration: int) -> str:
    """File name of the mesh saved at ``iteration`` (``mesh_0010.obj``)."""
    return f"mesh_{iteration:04d}.obj"


def write_history(result: MorphResult, out: Path) -> list[Path]:
    """``history.csv`` and ``history.json`` (one row per iteration, seconds per stage)."""
    rows = result.rows()
    csv_path, json_path = out / "history.csv", out / "history.json"
    with atomic_path(csv_path, overwrite=True) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    doc = {
        "stopped": result.stopped,
        "message": result.message,
        "final_iou": result.history[-1].iou,
        "iterations": result.history[-1].iteration,
        "startup_seconds": result.startup,
        "history": [{k: _json_value(v) for k, v in r.items()} for r in rows],
    }
    with atomic_path(json_path, overwrite=True) as tmp:
        tmp.write_text(json.dumps(doc, indent=1))
    return [csv_path, json_path]


def _json_value(v):
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def plot_iou(
    results: Mapping[str, MorphResult], path: Path, title: str = "", subtitle: str = ""
) -> Path:
    """IoU per iteration for one or several runs; each run's best IoU is marked.

    ``title`` (e.g. ``"puppet -> blob"``) and ``subtitle`` (strategy,
    integrator, resolution) say what was run.
    """
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(5.6, 3.6), dpi=120)
    ax = fig.subplots()
    for name, res in results.items():
        its = [r.iteration for r in res.history]
        (line,) = ax.plot(its, res.iou, label=name)
        k = int(np.argmax(res.iou))
        ax.plot(
            [its[k]], [res.iou[k]], "o", color=line.get_color(),
            label=f"best {res.iou[k]:.3f} at iteration {its[k]}",
        )  # fmt: skip
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("IoU with the target silhouette")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    if title or subtitle:
        ax.set_title("\n".join(filter(None, [title, subtitle])), fontsize=9)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path


def _frame(result: MorphResult, iteration: int, resolution: int) -> np.ndarray:
    return render_frame(result.mesh_at(iteration), result.camera, result.target, resolution)


def render_frame(mesh: Mesh, camera, target: np.ndarray, resolution: int) -> np.ndarray:
    """The picture of ``mesh`` in the filmstrip and the GIF: shaded under ``camera`` at
    ``resolution`` pixels wide, the outline of ``target`` (the mask at the camera's
    resolution) in red. RGB (H, W, 3) in [0, 1]."""
    cam = camera.with_resolution(resolution)
    img = shade(mesh, cam)
    h, w = img.shape[:2]
    mask = np.asarray(target, dtype=bool)
    if mask.shape != (h, w):
        from skimage.transform import resize

        mask = resize(mask.astype(float), (h, w), order=1, anti_aliasing=True) > 0.5
    return overlay_outline(img, mask, color=TARGET_COLOUR, width=max(1, resolution // 256))


class SnapshotWriter:
    """Callback (``morph(callback=...)``, chained) that writes the saved iterations' meshes
    and renders their frames on a thread of its own while the run goes on.

    Every ``every`` iterations (None: never) it queues the mesh:
    ``mesh_NNNN.obj`` is written into ``out`` (and added to ``record``) and the
    frame of the filmstrip and the GIF rendered (:func:`render_frame` with
    ``camera`` and ``target``, the run's first view). Before the first, the
    thread imports what :func:`write_outputs` draws with. The run's compiled
    loops and array operations release the GIL, so this work mostly fills the
    second core. :meth:`close` waits for the queue; until then ``record`` is
    written only by the thread. The files and pictures are those
    ``write_outputs`` makes alone.
    """

    def __init__(
        self, out: Path, every: int | None, camera, target: np.ndarray,
        record: RunRecord | None = None, resolution: int = 256, then: Callable | None = None,
    ):  # fmt: skip
        self.out, self.every, self.record, self.then = Path(out), every, record, then
        self._view = (camera, np.asarray(target, dtype=bool), int(resolution))
        self._pool = ThreadPoolExecutor(1, "otsil-outputs")
        self._ready = self._pool.submit(_import_drawing)
        self._jobs: dict[int, object] = {}

    def __call__(self, record, mesh: Mesh):
        if self.every and record.iteration % self.every == 0 and self._pool is not None:
            self._jobs[record.iteration] = self._pool.submit(self._save, record.iteration, mesh)
        return None if self.then is None else self.then(record, mesh)

    def _save(self, iteration: int, mesh: Mesh) -> tuple[Mesh, np.ndarray]:
        path = self.out / snapshot_name(iteration)
        save_mesh(mesh, path, overwrite=True)
        if self.record is not None:
            self.record.wrote(path)
        return mesh, render_frame(mesh, *self._view)

    def close(self) -> None:
        """Wait for the queue and end the thread (an error of the thread is raised here)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._ready.result()
        for job in self._jobs.values():
            job.result()

    def frames(self, result: MorphResult) -> dict[int, np.ndarray]:
        """:meth:`close`, then the frames of the saved iterations whose mesh is the
        result's (``write_outputs(frames=...)``)."""
        self.close()
        out = {}
        for it, job in self._jobs.items():
            mesh, frame = job.result()
            if it in result.snapshots and _same_mesh(result.mesh_at(it), mesh):
                out[it] = frame
        return out


def _same_mesh(a: Mesh, b: Mesh) -> bool:
    return np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def _import_drawing() -> None:
    """Import the drawing libraries of :func:`write_outputs` (the first import is slow)."""
    import imageio.v3  # noqa: F401
    import matplotlib.figure  # noqa: F401
    import matplotlib.lines  # noqa: F401
    import matplotlib.ticker  # noqa: F401
    import PIL.ImageDraw  # noqa: F401


def evenly_spaced(saved: Sequence[int], most: int = 7) -> list[int]:
    """Up to ``most`` of the ``saved`` iterations, first and last included, as evenly spaced
    in iteration number as the saved ones allow (a frame's distance from the ideal even
    spacing is at most a tenth of the spacing when some count achieves it)."""
    saved = sorted(saved)
    if len(saved) <= 2:
        return saved
    for n in range(min(most, len(saved)), 1, -1):
        ideal = np.linspace(saved[0], saved[-1], n)
        picks = [min(saved, key=lambda s, t=t: abs(s - t)) for t in ideal]
        spacing = (saved[-1] - saved[0]) / (n - 1)
        if len(set(picks)) == n and max(abs(np.array(picks) - ideal)) <= 0.1 * spacing:
            return picks
    idx = np.linspace(0, len(saved) - 1, min(most, len(saved)))
    return sorted({saved[round(k)] for k in idx})


def filmstrip(
    result: MorphResult,
    path: Path,
    iterations: Sequence[int] | None = None,
    resolution: int = 256,
    label: str = "",
    frames: Mapping[int, np.ndarray] | None = None,
) -> Path:
    """Shaded renders of the mesh at saved iterations, the target's outline in red (Fig. 4).

    Without ``iterations``, up to seven saved iterations evenly spaced from the
    start to the end (:func:`evenly_spaced`). A legend names the red outline.
    ``frames``: pictures already rendered at ``resolution`` by iteration
    (:func:`render_frame`), the others are rendered here.
    """
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone
    from matplotlib.lines import Line2D

    saved = sorted(result.snapshots)
    if iterations is None:
        iterations = evenly_spaced(saved)
    its = [i for i in iterations if i in result.snapshots] or saved
    iou = {r.iteration: r.iou for r in result.history}
    fig = Figure(figsize=(2.2 * max(len(its), 2), 2.9), dpi=110)
    axes = fig.subplots(1, len(its), squeeze=False)
    for ax, it in zip(axes[0], its, strict=True):
        ax.imshow(_frame_of(result, it, resolution, frames))
        ax.set_title(f"iteration {it}\nIoU {iou.get(it, float('nan')):.3f}", fontsize=8)
        ax.axis("off")
    if label:
        fig.suptitle(label, fontsize=9)
    proxy = Line2D([], [], color=TARGET_COLOUR, lw=2, label="target silhouette (outline)")
    fig.legend(handles=[proxy], loc="lower center", fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path


def _frame_of(result: MorphResult, iteration: int, resolution: int, frames) -> np.ndarray:
    if frames is not None and iteration in frames:
        return frames[iteration]
    return _frame(result, iteration, resolution)


def _label_frame(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with a white band on top holding ``text``."""
    from PIL import Image, ImageDraw, ImageFont

    h, w = image.shape[:2]
    band = max(12, h // 12)
    canvas = Image.new("RGB", (w, h + band), "white")
    canvas.paste(Image.fromarray(image), (0, band))
    font = ImageFont.load_default(size=max(8, int(band * 0.7)))
    ImageDraw.Draw(canvas).text((4, band // 2), text, fill=(0, 0, 0), font=font, anchor="lm")
    return np.asarray(canvas)


def write_gif(
    result: MorphResult, path: Path, resolution: int = 256, fps: float = 3, hold: float = 1.5,
    frames: Mapping[int, np.ndarray] | None = None,
) -> Path:  # fmt: skip
    """An animated GIF with one labelled frame (iteration, IoU) per saved iteration.

    Frames last ``1 / fps`` seconds and the last one ``hold`` seconds, so the
    result stays on screen before the loop restarts. ``frames``: as for
    :func:`filmstrip`.
    """
    import imageio.v3 as iio

    iou = {r.iteration: r.iou for r in result.history}
    its = sorted(result.snapshots)
    frames = [
        _label_frame(
            (np.clip(_frame_of(result, it, resolution, frames), 0, 1) * 255).astype(np.uint8),
            f"iteration {it}   IoU {iou.get(it, float('nan')):.3f}",
        )
        for it in its
    ]
    durations = [1000 / fps] * (len(frames) - 1) + [1000 * hold]
    with atomic_path(path, overwrite=True) as tmp:
        # one frame: a still GIF, whose writer takes one duration
        duration = durations if len(frames) > 1 else durations[0]
        iio.imwrite(tmp, frames, extension=".gif", duration=duration, loop=0)
    return path


def write_outputs(
    result: MorphResult,
    out: Path,
    label: str = "",
    *,
    subtitle: str = "",
    best: BestMesh | None = None,
    record: RunRecord | None = None,
    frames: Mapping[int, np.ndarray] | None = None,
) -> dict[str, Path]:
    """Everything ``otsil morph`` writes into its output folder; returns the paths by role.

    ``final.obj`` is the last mesh, ``best.obj`` the mesh of the best IoU
    (the start included; it needs the mesh, so pass the :class:`BestMesh` the
    run used as callback unless the best iteration was saved). Every file
    written is added to ``record``. ``frames``: pictures of saved iterations
    already rendered (:meth:`SnapshotWriter.frames`); the filmstrip and the GIF
    share the others, each rendered once.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wrote = (lambda p: p) if record is None else record.wrote
    paths: dict[str, Path] = {}
    for it in sorted(result.snapshots):
        p = out / snapshot_name(it)
        if not p.exists():
            save_mesh(result.mesh_at(it), p)
        wrote(p)
    final = out / "final.obj"
    save_mesh(result.mesh, final, overwrite=True)
    paths["final"] = wrote(final)
    best_it, best_mesh = (best or BestMesh()).of(result)
    save_mesh(best_mesh, out / "best.obj", overwrite=True)
    paths["best"] = wrote(out / "best.obj")
    paths["history_csv"], paths["history_json"] = map(wrote, write_history(result, out))
    frames = {it: _frame_of(result, it, 256, frames) for it in sorted(result.snapshots)}
    # the GIF's encoding releases the GIL: it runs beside the two figures' drawing
    with ThreadPoolExecutor(1, "otsil-outputs") as pool:
        gif = pool.submit(write_gif, result, out / "morph.gif", frames=frames)
        paths["iou"] = wrote(
            plot_iou({label or "otsil": result}, out / "iou.png", title=label, subtitle=subtitle)
        )
        paths["filmstrip"] = wrote(
            filmstrip(result, out / "filmstrip.png", label=label, frames=frames)
        )
        paths["gif"] = wrote(gif.result())
    if record is not None:
        record.finish(
            status=result.stopped,
            message=result.message,
            iterations=result.history[-1].iteration,
            first_iou=result.history[0].iou,
            final_iou=result.history[-1].iou,
            best_iou=float(max(result.iou)),
            best_iteration=best_it,
            startup_seconds=result.startup,
        )
    return paths
