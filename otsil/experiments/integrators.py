"""Impact of the regularised integrator (paper §4.1, Fig. 5): Igea → Lucy, filtered or not.

Three strategies (``pixels-w1``, the paper's W1 pixel strategy; vertices;
centroids) × two integrators: Large Steps (the library defaults, λ = 19,
lr 0.3) and Adam without filtering (lr 1e-2, the library default). Each run
is measured by IoU per iteration, the structural measures of its final mesh
(:func:`otsil.quality.mesh_quality`:
collapsed faces, edge-length ratios, self-intersecting face pairs, volume
ratio) and the jaggedness of its final silhouette
(:func:`otsil.quality.silhouette_jaggedness`, σ = 2 px at the evaluation
resolution; the target's own value is in the table as a reference). The
paper: without filtering the pixel strategy gives jagged silhouette edges
and the vertex strategy self-intersections; with filtering both go away.

Igea has 268k faces; the source is decimated to ``max_faces`` (20k in the full
run) so that six runs fit in 15 minutes. Lucy, the target, is rendered whole.
The pixel strategy renders the source at the camera's resolution (512²), not
at its 256² default.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from otsil.executor import run_all
from otsil.experiments._common import (
    load_mesh_pair,
    machine,
    plot_runs,
    run_morph,
    summary_row,
    write_filmstrips,
    write_table,
)
from otsil.io import atomic_path
from otsil.quality import silhouette_jaggedness

STRATEGIES = ("pixels-w1", "vertices", "centroids")
INTEGRATORS = {"largesteps": "Large Steps", "adam": "Adam"}
FULL = dict(resolution=512, iterations=100, max_faces=20_000, save=(0, 10, 25, 50, 100),
            checkpoints=(10, 25, 50, 100), jaggedness_sigma=2.0)  # fmt: skip
QUICK = dict(resolution=96, iterations=4, max_faces=3_000, save=(0, 2, 4), checkpoints=(2, 4),
             jaggedness_sigma=2.0)  # fmt: skip


def run(out, quick: bool = False, executor=None) -> dict:
    """Run the six morphs; write the table, IoU plot, filmstrips and a final-mesh grid.

    ``executor`` (:mod:`otsil.executor`) runs the six morphs; None: here, in turn.
    """
    from otsil.camera import Camera
    from otsil.raster import rasterize

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    source, target = load_mesh_pair("igea", "lucy", max_faces=cfg["max_faces"])
    camera = Camera.default(cfg["resolution"])
    target_mask = rasterize(target, camera).mask
    sigma = cfg["jaggedness_sigma"]
    rows, runs = [], []
    grid = [(integrator, name, strategy) for integrator, name in INTEGRATORS.items()
            for strategy in STRATEGIES]  # fmt: skip
    done = run_all(executor, [
        partial(run_morph, source, target_mask, strategy, label=f"{strategy}, {name}",
                integrator=integrator, iterations=cfg["iterations"],
                resolution=cfg["resolution"], camera=camera, normalize=False,
                save=cfg["save"], strategy_options=_options(strategy))
        for integrator, name, strategy in grid
    ])  # fmt: skip
    for (integrator, _, strategy), r in zip(grid, done, strict=True):
        runs.append(r)
        row = {"strategy": strategy, "integrator": integrator}
        row.update(summary_row(r, checkpoints=cfg["checkpoints"], thresholds=(0.8, 0.9)))
        final = rasterize(r.result.mesh, camera).mask
        row["jaggedness"] = silhouette_jaggedness(final, sigma)
        row["target_jaggedness"] = silhouette_jaggedness(target_mask, sigma)
        rows.append(row)
    extra = {"config": {**cfg, "source": "igea", "target": "lucy",
                        "n_source_faces": source.n_faces},
             "machine": machine(),
             "iou": {r.label: [float(v) for v in r.result.iou] for r in runs}}  # fmt: skip
    write_table(rows, out, "integrators", extra=extra)
    plot_runs(runs, out / "iou.png", title="Igea → Lucy: Large Steps vs Adam", thresholds=(0.8,))
    write_filmstrips(runs, out, "filmstrip", resolution=160 if not quick else 96)
    _final_grid(runs, target, camera, out / "final_meshes.png", 320 if not quick else 96)
    return {"rows": rows}


def _options(strategy: str) -> dict | None:
    # the pixel strategy renders at the camera's resolution: a coarser render pools the
    # target onto its grid, and the W1 velocities then never settle (docs/results.md, animation)
    return {"resolution": None} if strategy.startswith("pixels") else None


def _final_grid(runs, target, camera, path, resolution: int):
    """Fig. 5's layout: rows are integrators, columns strategies; the target's outline in red."""
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    from otsil.raster import rasterize
    from otsil.render import overlay_outline, shade

    cam = camera.with_resolution(resolution)
    outline = rasterize(target, cam).mask
    fig = Figure(figsize=(2.3 * len(STRATEGIES), 2.5 * len(INTEGRATORS)), dpi=110)
    axes = fig.subplots(len(INTEGRATORS), len(STRATEGIES), squeeze=False)
    by_label = {r.label: r for r in runs}
    for i, name in enumerate(INTEGRATORS.values()):
        for j, strategy in enumerate(STRATEGIES):
            r = by_label[f"{strategy}, {name}"]
            img = overlay_outline(shade(r.result.mesh, cam), outline)
            axes[i, j].imshow(np.clip(img, 0, 1))
            axes[i, j].set_title(
                f"{strategy}, {name}\nIoU {r.result.iou[-1]:.3f}, "
                f"{r.quality.self_intersections if r.quality else '?'} self-int.",
                fontsize=7,
            )
            axes[i, j].axis("off")
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
