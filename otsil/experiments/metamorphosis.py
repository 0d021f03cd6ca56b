"""Metamorphosis (paper §4.1, Fig. 4): Armadillo → Suzanne, transport strategies vs the baseline.

Five velocity estimators share one loop and one integrator (Large Steps,
its defaults), each labelled by its registry name: ``pixels-w1`` (the
paper's pixel strategy: W1, face means), ``pixels`` (otsil's default pixel
strategy, not in the paper: W2, face sums), ``vertices`` (W2), ``centroids``
(W2), and the differentiable-rasterization baseline (``diffrast``). The
target is Suzanne's silhouette at 1024² from the default front camera; each
method runs 200 iterations.

Outputs in ``out``:

- ``metamorphosis_iou.png``: IoU per iteration of the methods;
- ``metamorphosis_filmstrip_<method>.png``: shaded meshes at iterations
  0, 10, 25, 50, 100, 200 with the target's outline;
- ``metamorphosis_quality.png``: collapsed-face share and self-intersections
  over the saved iterations;
- ``metamorphosis.csv`` / ``.json``: one row per method with IoU at
  10/25/50/100/200, iterations to 0.8 and 0.95, seconds per iteration (wall
  and CPU), and the structural measures of the final mesh
  (:class:`otsil.quality.MeshQuality`), plus the collapsed share among the
  faces that start *outside* the target silhouette (the "non-overlapping
  regions" of the paper's claim) and among those inside;
  ``metamorphosis_quality.csv``: the measures at every saved iteration.

The paper says the baseline "collapses non-overlapping regions ... into thin,
self-intersecting geometry" while transport "better preserves topology":
that predicts a larger collapsed share (especially outside the target), a
lower 5th-percentile edge ratio and more self-intersections for diffrast.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from otsil.executor import run_all
from otsil.experiments._common import (
    CHECKPOINTS,
    THRESHOLDS,
    Run,
    iou_table,
    load_mesh_pair,
    machine,
    plot_runs,
    quality_at,
    run_morph,
    summary_row,
    write_filmstrips,
    write_table,
)
from otsil.mesh import face_areas

__all__ = ["run", "FULL", "QUICK", "region_collapse"]

FULL = dict(source="armadillo", target="suzanne", max_faces=None, resolution=1024,
            iterations=200, methods=("pixels-w1", "pixels", "vertices", "centroids", "diffrast"),
            save=(0, 10, 25, 50, 100, 200))  # fmt: skip
QUICK = dict(source="armadillo", target="suzanne", max_faces=2000, resolution=128,
             iterations=25, methods=("pixels-w1", "pixels", "vertices", "centroids", "diffrast"),
             save=(0, 5, 10, 25))  # fmt: skip


def region_collapse(run: Run, threshold: float = 0.1) -> dict[str, float]:
    """Collapsed-face share among faces starting outside / inside the target silhouette.

    A face is *outside* when its start centroid projects to a pixel not in
    the target mask (the regions that "initially do not overlap the target",
    paper §4.1). Returns ``outside_share`` (share of faces that are outside),
    ``outside_collapsed``, ``inside_collapsed`` (share of each group whose
    area fell below ``threshold`` of its start), and the median final/start
    area ratio of each group.
    """
    res = run.result
    start, final = res.mesh_at(0), res.mesh
    uv, _ = res.camera.project(start.vertices[start.faces].mean(axis=1))
    h, w = res.target.shape
    col = np.clip(np.floor(uv[:, 0]).astype(int), 0, w - 1)
    row = np.clip(np.floor(uv[:, 1]).astype(int), 0, h - 1)
    inside_img = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    outside = ~(inside_img & res.target[row, col])
    a0 = face_areas(start.vertices, start.faces)
    ratio = np.divide(face_areas(final.vertices, final.faces), a0, out=np.zeros_like(a0),
                      where=a0 > 0)  # fmt: skip
    collapsed = ratio < threshold

    def share(sel):
        return float(collapsed[sel].mean()) if sel.any() else float("nan")

    def median(sel):
        return float(np.median(ratio[sel])) if sel.any() else float("nan")

    return {
        "outside_share": float(outside.mean()),
        "outside_collapsed": share(outside),
        "inside_collapsed": share(~outside),
        "outside_area_ratio_p50": median(outside),
        "inside_area_ratio_p50": median(~outside),
    }


def run(out, quick: bool = False, executor=None) -> dict:
    """Run the experiment into ``out``; returns ``{"rows": [...], "quality": [...]}``.

    ``executor`` (:mod:`otsil.executor`) runs the methods' morphs; None: here, in turn.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    source, target = load_mesh_pair(cfg["source"], cfg["target"], cfg["max_faces"])
    checkpoints = tuple(k for k in CHECKPOINTS if k <= cfg["iterations"])
    runs = run_all(executor, [
        partial(
            run_morph,
            source,
            target,
            m,
            iterations=cfg["iterations"],
            resolution=cfg["resolution"],
            save=cfg["save"],
            normalize=False,
        )  # fmt: skip
        for m in cfg["methods"]
    ])  # fmt: skip
    rows = [{**summary_row(r, checkpoints, THRESHOLDS), **region_collapse(r)} for r in runs]
    over_time = [q for r in runs for q in quality_at(r)]
    write_table(rows, out, "metamorphosis",
                {"config": cfg, "machine": machine(), "iou": iou_table(runs)})  # fmt: skip
    write_table(over_time, out, "metamorphosis_quality", {"config": cfg})
    title = f"{cfg['source']} → {cfg['target']}, {cfg['resolution']}², Large Steps"
    plot_runs(runs, out / "metamorphosis_iou.png", title, thresholds=THRESHOLDS)
    write_filmstrips(runs, out, "metamorphosis_filmstrip", iterations=cfg["save"])
    _plot_quality(over_time, out / "metamorphosis_quality.png")
    return {"rows": rows, "quality": over_time}


def _plot_quality(rows, path: Path) -> Path:
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    from otsil.io import atomic_path

    fig = Figure(figsize=(8, 3), dpi=110)
    axes = fig.subplots(1, 3)
    cols = [("collapsed_share", "faces below 10% of start area"),
            ("edge_ratio_p5", "edge-length ratio, 5th pct"),
            ("self_intersections", "self-intersecting face pairs")]  # fmt: skip
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        for ax, (key, _) in zip(axes, cols, strict=True):
            ax.plot([r["iteration"] for r in sel], [r[key] for r in sel], "o-", ms=3, label=method)
    for ax, (_, name) in zip(axes, cols, strict=True):
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("iteration", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[2].set_yscale("symlog", linthresh=1)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path
