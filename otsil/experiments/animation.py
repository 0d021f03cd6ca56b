"""Silhouette-driven animation (paper §4.2, Fig. 3): raise the Armadillo's left arm by an edit.

Render the Armadillo's silhouette with the front camera, cut the arm on the
image's left (as seen by that camera) out with a box and turn it about the
armpit (:func:`otsil.edit.rotate_region` with ``region``), then morph the
mesh to the edited silhouette with every registered strategy and the
diffrast baseline (``METHODS``; the paper names the pixel strategy,
``pixels-w1``, "most appropriate for this task") under Large Steps, no
remeshing.

*Step size by a rule, not by hand.* Each method first runs
``select_iterations`` iterations at every step of ``lr_grid``; its step is
the largest whose IoU curve is monotone over those iterations (never more
than ``MONOTONE_TOL`` below its running best) and ends above its start
(:func:`choose_step`); when no step qualifies, the smallest. An edit moves
one part by tens of pixels: a step that overshoots it shows as an IoU that
falls within the first iterations, so the rule takes the fastest step that
does not.

Reported: IoU to the edited mask per iteration, and how far the vertices
*outside the edited region* moved, as the median and 95th percentile of
|x_final − x_start| over the bounding-box diagonal. The edited region is the
set of pixels the edit can change — displaced by more than half a pixel and
either inside the cut box or receiving content from it — dilated by a margin
(``margin`` of the image width); a vertex is outside it when its start
projection is. Vertices inside are reported too, to show that the arm did move.
An animation ends when its silhouette stops improving: the run stops once the
best IoU has not risen by 1e-3 for ``patience`` iterations (left alone, the
pixel strategy's IoU slowly falls again after its peak).

The pixel strategies render at the camera's resolution here
(``resolution=None``), not at their default 256² inside the 512² camera:
with the target pooled to the coarser grid, boundary cells never balance
exactly, the W1 velocities (unit speed wherever mass differs) never vanish,
and the IoU to the edit falls from the first iteration (measurements:
``docs/results.md``).

Outputs in ``out``: ``animation.csv`` / ``.json`` (one row per method at its
chosen step), ``animation_select.csv`` / ``.json`` (the selection runs),
``iou.png``; for the paper's pixel strategy the frames, ``animation.gif``,
``filmstrip.png`` and ``filmstrip_arm.png``; for every method
``filmstrip_arm_<method>.png``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from otsil.camera import Camera
from otsil.edit import apply_inverse_map, displacement, rotate_region, rotation_map
from otsil.experiments._common import machine, write_table
from otsil.io import atomic_path, write_mask
from otsil.mesh import Mesh

#: The edit in 512² pixel units (scaled with the resolution): pivot at the left armpit, the
#: arm cut by the box x < 200, y < 215, turned 25° clockwise on screen (up), full turn within
#: 95 px of the pivot, no turn beyond 115 px.
EDIT = dict(
    pivot=(200.0, 205.0), angle=-25.0, radius=95.0, falloff=20.0, box=(0.0, 0.0, 200.0, 215.0)
)
#: Every registered strategy and the baseline, by name.
METHODS = ("pixels-w1", "pixels", "vertices", "centroids", "hybrid", "diffrast")
#: The Large Steps steps the rule chooses from (λ at the integrator's default).
LR_GRID = (0.01, 0.03, 0.1, 0.3)
#: How far below its running best an IoU curve may dip and still count as monotone.
MONOTONE_TOL = 1e-3
FULL = dict(resolution=512, iterations=80, patience=10, max_faces=None, methods=METHODS,
            lr_grid=LR_GRID, select_iterations=10, save_every=2, frame_resolution=512,
            margin=0.02)  # fmt: skip
QUICK = dict(resolution=128, iterations=8, patience=None, max_faces=20_000,
             methods=("pixels-w1", "vertices", "diffrast"), lr_grid=(0.01, 0.3),
             select_iterations=3, save_every=2, frame_resolution=128, margin=0.02)  # fmt: skip


def choose_step(curves: dict[float, np.ndarray], tol: float = MONOTONE_TOL) -> float:
    """The step the animation runs a method at, from its selection curves (see the module).

    Parameters
    ----------
    curves : dict
        Step size → IoU per iteration (index 0 = start) of a short run.
    tol : float
        A curve is monotone when no value is more than ``tol`` below the
        maximum before it.

    Returns
    -------
    float
        The largest step whose curve is monotone and ends above its start;
        the smallest step when none is.

    Examples
    --------
    >>> choose_step({0.01: [0.9, 0.91, 0.92], 0.1: [0.9, 0.95, 0.96], 0.3: [0.9, 0.97, 0.8]})
    0.1
    """
    ok = []
    for lr, iou in curves.items():
        iou = np.asarray(iou, dtype=float)
        running = np.maximum.accumulate(iou)
        if np.all(iou >= running - tol) and iou[-1] > iou[0]:
            ok.append(lr)
    return max(ok) if ok else min(curves)


def armadillo_edit(mesh: Mesh, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rendered silhouette, its edit (the raised arm), and the edited region (before margin).

    Returns ``(mask, edited, touched)``, three (H, W) bool arrays.
    """
    from otsil.raster import rasterize

    mask = rasterize(mesh, camera).mask
    s = camera.width / 512
    x0, y0, x1, y1 = (s * v for v in EDIT["box"])
    x, y = np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5
    box = ((y0 <= y) & (y <= y1))[:, None] & ((x0 <= x) & (x <= x1))[None, :]
    pivot = tuple(s * v for v in EDIT["pivot"])
    radius, falloff = s * EDIT["radius"], s * EDIT["falloff"]
    edited = rotate_region(mask, pivot, EDIT["angle"], radius, falloff, region=box)
    inverse = rotation_map(pivot, EDIT["angle"], radius, falloff)
    moved = displacement(mask.shape, inverse) > 0.5
    touched = moved & (box | apply_inverse_map(box, inverse))
    return mask, edited, touched


def vertex_motion(start: Mesh, final: Mesh, camera: Camera, region: np.ndarray) -> dict:
    """Motion of the vertices whose start projection is outside / inside ``region``.

    Distances are |x_final − x_start| divided by the start's bounding-box diagonal.
    """
    uv, _ = camera.project(start.vertices)
    j = np.clip(np.floor(uv[:, 0]).astype(int), 0, camera.width - 1)
    i = np.clip(np.floor(uv[:, 1]).astype(int), 0, camera.height - 1)
    inside = region[i, j]
    lo, hi = start.vertices.min(axis=0), start.vertices.max(axis=0)
    d = np.linalg.norm(final.vertices - start.vertices, axis=1) / np.linalg.norm(hi - lo)
    row = {"n_outside": int((~inside).sum()), "n_inside": int(inside.sum())}
    for name, sel in (("outside", ~inside), ("inside", inside)):
        vals = d[sel] if sel.any() else np.array([np.nan])
        row[f"{name}_median"] = float(np.median(vals))
        row[f"{name}_p95"] = float(np.percentile(vals, 95))
        row[f"{name}_max"] = float(np.max(vals))
    return row


def _frame(mesh: Mesh, camera: Camera, target: np.ndarray, resolution: int, crop=None):
    """Shaded mesh, the edited outline in red, cropped to ``crop`` (fractions y0, y1, x0, x1)."""
    from skimage.transform import resize

    from otsil.render import overlay_outline, shade

    img = shade(mesh, camera.with_resolution(resolution))
    outline = resize(target.astype(float), img.shape[:2], order=1, anti_aliasing=True) > 0.5
    img = overlay_outline(img, outline, width=max(1, resolution // 256))
    if crop is not None:
        h, w = img.shape[:2]
        img = img[round(crop[0] * h) : round(crop[1] * h), round(crop[2] * w) : round(crop[3] * w)]
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def _crop(*masks: np.ndarray, pad: float = 0.04) -> tuple[float, float, float, float]:
    """The bounding box of the masks' union, padded, as fractions of the image size."""
    ii, jj = np.nonzero(np.logical_or.reduce(masks))
    h, w = masks[0].shape
    return (max(0.0, ii.min() / h - pad), min(1.0, (ii.max() + 1) / h + pad),
            max(0.0, jj.min() / w - pad), min(1.0, (jj.max() + 1) / w + pad))  # fmt: skip


def run(out, quick: bool = False) -> dict:
    """Edit, morph, measure; write frames, a GIF, a filmstrip, the IoU plot and the table."""
    import imageio.v3 as iio
    from scipy.ndimage import binary_dilation

    from otsil import data
    from otsil.experiments._common import plot_runs, run_morph
    from otsil.mesh import decimate, normalize

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    mesh = data.load("armadillo")
    if cfg["max_faces"] is not None:
        mesh = decimate(mesh, cfg["max_faces"])
    mesh = normalize(mesh)
    camera = Camera.default(cfg["resolution"])
    mask, edited, touched = armadillo_edit(mesh, camera)
    margin = max(1, round(cfg["margin"] * camera.width))
    region = binary_dilation(touched, iterations=margin)
    write_mask(out / "rendered.png", mask, overwrite=True)
    write_mask(out / "edited.png", edited, overwrite=True)
    common = dict(resolution=cfg["resolution"], camera=camera, normalize=False, refine=None)
    select_rows, chosen = [], {}
    for m in cfg["methods"]:
        curves = {}
        for lr in cfg["lr_grid"]:
            r = run_morph(mesh, edited, m, label=f"{m}, largesteps lr {lr:g}",
                          iterations=cfg["select_iterations"], save=None, quality=False,
                          integrator_options={"lr": lr}, strategy_options=_options(m),
                          **common)  # fmt: skip
            curves[lr] = r.result.iou
            running = np.maximum.accumulate(r.result.iou)
            select_rows.append({"method": m, "lr": lr, "start_iou": float(r.result.iou[0]),
                                "final_iou": float(r.result.iou[-1]),
                                "largest_dip": float(np.max(running - r.result.iou)),
                                "cpu_s": r.cpu_seconds})  # fmt: skip
        chosen[m] = choose_step(curves)
        for row in select_rows[-len(cfg["lr_grid"]) :]:
            row["chosen"] = row["lr"] == chosen[m]
    rows, runs = [], []
    for m in cfg["methods"]:
        lr = chosen[m]
        label = f"{m}, largesteps lr {lr:g}"
        t = time.process_time()
        r = run_morph(mesh, edited, m, label=label, iterations=cfg["iterations"],
                      save=cfg["save_every"], integrator_options={"lr": lr},
                      strategy_options=_options(m), patience=cfg["patience"], min_delta=1e-3,
                      **common)  # fmt: skip
        runs.append(r)
        res = r.result
        row = {"method": label, "strategy": m, "lr": lr, "stopped": res.stopped,
               "start_iou": float(res.iou[0]), "final_iou": float(res.iou[-1]),
               "best_iou": float(res.iou.max()), "best_iteration": int(np.argmax(res.iou)),
               "iterations": r.iterations, "wall_s": r.wall_seconds,
               "cpu_s": r.cpu_seconds}  # fmt: skip
        row.update(vertex_motion(mesh, res.mesh, camera, region))
        if r.quality is not None:
            row.update(r.quality.row())
        rows.append(row)
        print(f"{label}: IoU {row['start_iou']:.3f} -> {row['final_iou']:.3f}; outside the edit "
              f"median {row['outside_median']:.4f}, p95 {row['outside_p95']:.4f} of the diagonal "
              f"({time.process_time() - t:.0f} s CPU)", flush=True)  # fmt: skip
    # frames and GIF: the paper's pixel strategy (the first method when it is not run)
    main = (
        runs[list(cfg["methods"]).index("pixels-w1")].result
        if "pixels-w1" in cfg["methods"]
        else runs[0].result
    )
    frames_dir = out / "frames"
    frames_dir.mkdir(exist_ok=True)
    frames, crop = [], _crop(mask, edited)
    for it in sorted(main.snapshots):
        frames.append(_frame(main.mesh_at(it), camera, edited, cfg["frame_resolution"], crop))
        with atomic_path(frames_dir / f"frame_{it:04d}.png", overwrite=True) as tmp:
            iio.imwrite(tmp, frames[-1])
    with atomic_path(out / "animation.gif", overwrite=True) as tmp:
        iio.imwrite(tmp, frames, extension=".gif", duration=1000 / 12, loop=0)
    _edit_figure(mask, edited, region, out / "edit.png")
    _filmstrip(main, camera, edited, cfg, out / "filmstrip.png", crop)
    upper = (crop[0], (crop[0] + crop[1]) / 2, crop[2], crop[3])  # the arm: the upper half
    _filmstrip(main, camera, edited, cfg, out / "filmstrip_arm.png", upper)
    for m, r in zip(cfg["methods"], runs, strict=True):
        _filmstrip(r.result, camera, edited, cfg, out / f"filmstrip_arm_{m}.png", upper)
    plot_runs(runs, out / "iou.png", title="Armadillo, raised left arm: IoU to the edited mask")
    extra = {"config": {**cfg, "edit": EDIT, "margin_px": margin, "rule": _RULE},
             "machine": machine(), "chosen_lr": chosen,
             "iou": {r.label: [float(v) for v in r.result.iou] for r in runs}}  # fmt: skip
    write_table(rows, out, "animation", extra=extra)
    write_table(select_rows, out, "animation_select", extra={"rule": _RULE})
    return {"rows": rows, "select": select_rows}


_RULE = (
    "the largest lr of lr_grid whose IoU over select_iterations never falls more than "
    f"{MONOTONE_TOL:g} below its running best and ends above its start; else the smallest"
)


def _options(method: str) -> dict:
    """Pixel strategies render at the camera's resolution (see the module); others: defaults."""
    from otsil.animation import uses_pixels

    return {"resolution": None} if uses_pixels(method) else {}


def _edit_figure(mask, edited, region, path):
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    img = np.ones((*mask.shape, 3))
    img[mask] = (0.72, 0.76, 0.9)
    img[edited & ~mask] = (0.95, 0.6, 0.3)
    img[mask & ~edited] = (0.75, 0.85, 0.75)
    img[mask & edited] = (0.45, 0.5, 0.7)
    fig = Figure(figsize=(6.4, 3.4), dpi=100)
    ax = fig.subplots(1, 2)
    ax[0].imshow(img)
    ax[0].contour(region, levels=[0.5], colors="k", linewidths=0.6)
    ax[0].set_title(
        "edit: orange added, green removed;\nblack: edited region (+margin)", fontsize=8
    )
    ax[1].imshow(edited, cmap="gray")
    ax[1].set_title("edited silhouette (the target)", fontsize=8)
    for a in ax:
        a.axis("off")
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")


def _filmstrip(result, camera, target, cfg, path, crop, n: int = 6):
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    saved = sorted(result.snapshots)
    its = [saved[round(k)] for k in np.linspace(0, len(saved) - 1, min(n, len(saved)))]
    iou = {r.iteration: r.iou for r in result.history}
    fig = Figure(figsize=(2.0 * len(its), 2.3), dpi=100)
    axes = fig.subplots(1, len(its), squeeze=False)[0]
    for ax, it in zip(axes, its, strict=True):
        ax.imshow(_frame(result.mesh_at(it), camera, target, cfg["frame_resolution"], crop))
        ax.set_title(f"it {it}  IoU {iou[it]:.3f}", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
