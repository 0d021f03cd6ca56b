"""Write a morph's outputs: meshes, history tables, IoU plot, filmstrip and GIF.

Every file is written atomically (a temporary file, then a rename), so an
interrupted run leaves complete files or none.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from otsil.io import atomic_path, save_mesh
from otsil.morph import MorphResult
from otsil.render import overlay_outline, shade

__all__ = [
    "write_outputs",
    "write_history",
    "plot_iou",
    "filmstrip",
    "write_gif",
    "snapshot_name",
]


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
        "history": [{k: _json_value(v) for k, v in r.items()} for r in rows],
    }
    with atomic_path(json_path, overwrite=True) as tmp:
        tmp.write_text(json.dumps(doc, indent=1))
    return [csv_path, json_path]


def _json_value(v):
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def plot_iou(results: Mapping[str, MorphResult], path: Path, title: str = "") -> Path:
    """IoU per iteration for one or several runs."""
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    fig = Figure(figsize=(5, 3.2), dpi=120)
    ax = fig.subplots()
    for name, res in results.items():
        its = [r.iteration for r in res.history]
        ax.plot(its, res.iou, label=name)
    ax.set_xlabel("iteration")
    ax.set_ylabel("IoU")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    if len(results) > 1:
        ax.legend()
    if title:
        ax.set_title(title)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path


def _frame(result: MorphResult, iteration: int, resolution: int) -> np.ndarray:
    from skimage.transform import resize

    cam = result.camera.with_resolution(resolution)
    img = shade(result.mesh_at(iteration), cam)
    h, w = img.shape[:2]
    target = resize(result.target.astype(float), (h, w), order=1, anti_aliasing=True) > 0.5
    return overlay_outline(img, target, width=max(1, resolution // 256))


def filmstrip(
    result: MorphResult,
    path: Path,
    iterations: Sequence[int] | None = None,
    resolution: int = 256,
    label: str = "",
) -> Path:
    """Shaded renders of the mesh at saved iterations, the target's outline in red (Fig. 4)."""
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    saved = sorted(result.snapshots)
    if iterations is None:
        iterations = [saved[round(k)] for k in np.linspace(0, len(saved) - 1, min(7, len(saved)))]
    its = [i for i in iterations if i in result.snapshots] or saved
    iou = {r.iteration: r.iou for r in result.history}
    fig = Figure(figsize=(2.2 * len(its), 2.5), dpi=110)
    axes = fig.subplots(1, len(its), squeeze=False)
    for ax, it in zip(axes[0], its, strict=True):
        ax.imshow(_frame(result, it, resolution))
        ax.set_title(f"it {it}  IoU {iou.get(it, float('nan')):.3f}", fontsize=8)
        ax.axis("off")
    if label:
        fig.suptitle(label, fontsize=9)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path


def write_gif(result: MorphResult, path: Path, resolution: int = 256, fps: int = 8) -> Path:
    """An animated GIF through every saved iteration."""
    import imageio.v3 as iio

    frames = [
        (np.clip(_frame(result, it, resolution), 0, 1) * 255).astype(np.uint8)
        for it in sorted(result.snapshots)
    ]
    with atomic_path(path, overwrite=True) as tmp:
        iio.imwrite(tmp, frames, extension=".gif", duration=1000 / fps, loop=0)
    return path


def write_outputs(result: MorphResult, out: Path, label: str = "") -> dict[str, Path]:
    """Everything ``otsil morph`` writes into its output folder; returns the paths by role."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for it in sorted(result.snapshots):
        p = out / snapshot_name(it)
        if not p.exists():
            save_mesh(result.mesh_at(it), p)
    final = out / "final.obj"
    save_mesh(result.mesh, final, overwrite=True)
    paths["final"] = final
    paths["history_csv"], paths["history_json"] = write_history(result, out)
    paths["iou"] = plot_iou({label or "otsil": result}, out / "iou.png", title=label)
    paths["filmstrip"] = filmstrip(result, out / "filmstrip.png", label=label)
    paths["gif"] = write_gif(result, out / "morph.gif")
    return paths
