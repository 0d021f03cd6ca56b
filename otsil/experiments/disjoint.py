"""Disjoint silhouettes (paper §1 and §4.1): every strategy and the baseline from no overlap.

The paper's core argument for transport is that it gives a useful velocity
when the source and target silhouettes do not overlap, where the gradient of
a differentiable rasterizer's image loss vanishes. Each pair of meshes is
scaled to fit side by side, the target moved left and the source right, until
their silhouettes (default front camera) are ``gap`` pixels apart at their
closest (checked on the rendered masks: no pixel of one touches the other,
8-neighbourhood). Every registered strategy then runs the same loop: Large
Steps with its λ and step pinned here (``LAMBDA``, ``LR``), no remeshing, each
strategy at its own defaults except the paper's pixel strategy ``pixels-w1``
(named). The pairs are Armadillo → Suzanne, Suzanne → Armadillo and puppet →
blob.

Outputs in ``out``:

- ``disjoint_iou_<pair>.png``: IoU per iteration of every method on one pair;
- ``disjoint_filmstrip_<pair>_<method>.png``: shaded meshes at the saved
  iterations, target outline in red;
- ``disjoint.csv`` / ``.json``: one row per (pair, method): IoU at the
  checkpoints, iterations to 0.5 and 0.8, times, the structural measures of
  the final mesh (:class:`otsil.quality.MeshQuality`), and ``moved``: whether
  the silhouette's centroid moved at least half way to the target's.

The claim predicts that every transport strategy reaches a large IoU while
the baseline stays near 0 (its loss has no gradient where nothing overlaps).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from otsil.executor import run_all
from otsil.experiments._common import (
    iou_table,
    load_mesh_pair,
    machine,
    plot_runs,
    run_morph,
    summary_row,
    write_filmstrips,
    write_table,
)
from otsil.mesh import Mesh

__all__ = ["run", "FULL", "QUICK", "METHODS", "LR", "LAMBDA", "place_apart"]

#: Every registered strategy and the baseline, by name (pinned: not the library default).
METHODS = ("pixels-w1", "pixels", "vertices", "centroids", "hybrid", "diffrast")
#: Large Steps' step and λ for every method (the integrator's defaults when written).
LR, LAMBDA = 0.3, 19.0

FULL = dict(pairs=(("armadillo", "suzanne"), ("suzanne", "armadillo"), ("puppet", "blob")),
            max_faces=20_000, resolution=512, iterations=100, gap=0.05,
            save=(0, 10, 25, 50, 100), checkpoints=(10, 25, 50, 100))  # fmt: skip
QUICK = dict(pairs=(("armadillo", "suzanne"),), max_faces=1000, resolution=96,
             iterations=12, gap=0.05, save=(0, 6, 12), checkpoints=(6, 12))  # fmt: skip
THRESHOLDS = (0.5, 0.8)


def place_apart(source: Mesh, target: Mesh, camera, gap: float) -> tuple[Mesh, Mesh]:
    """Scale both meshes to fit side by side and move them apart along the image's x axis.

    Both are scaled by 0.5 about the origin; then the target moves left and the
    source right, in steps, until their masks are at least ``gap`` × image width
    apart (columns between the right edge of the target's mask and the left
    edge of the source's). Raises ``ValueError`` when they cannot be separated
    inside the frame.
    """
    from otsil.raster import rasterize_mask

    right = camera.rotation.T @ np.array([1.0, 0.0, 0.0])  # the image's +x in world space
    src, tgt = (Mesh(m.vertices * 0.5, m.faces) for m in (source, target))
    w = camera.width
    for shift in np.linspace(0.05, 0.6, 23):
        s = Mesh(src.vertices + shift * right, src.faces)
        t = Mesh(tgt.vertices - shift * right, tgt.faces)
        ms, mt = rasterize_mask(s, camera), rasterize_mask(t, camera)
        cs, ct = np.flatnonzero(ms.any(axis=0)), np.flatnonzero(mt.any(axis=0))
        inside = cs.size and ct.size and cs[-1] < w - 1 and ct[0] > 0
        if inside and cs[0] - ct[-1] - 1 >= gap * w:
            return s, t
    raise ValueError(f"cannot place the two meshes {gap:g} of the image width apart in view")


def run(out, quick: bool = False, executor=None) -> dict:
    """Run the experiment into ``out``; returns ``{"rows": [...]}``.

    ``executor`` (:mod:`otsil.executor`) runs the morphs; None: here, in turn.
    """
    from otsil.camera import Camera

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    camera = Camera.default(cfg["resolution"])
    placed = {}
    for a, b in cfg["pairs"]:
        source, target = load_mesh_pair(a, b, cfg["max_faces"])
        placed[f"{a}-{b}"] = place_apart(source, target, camera, cfg["gap"])
    jobs = [
        partial(
            run_morph,
            s,
            t,
            m,
            label=m,
            iterations=cfg["iterations"],
            resolution=cfg["resolution"],
            save=cfg["save"],
            normalize=False,
            refine=None,
            camera=camera,
            integrator="largesteps",
            integrator_options={"lr": LR, "lambda_": LAMBDA},
        )  # fmt: skip
        for s, t in placed.values()
        for m in METHODS
    ]
    runs = run_all(executor, jobs)
    rows, curves = [], {}
    for k, pair in enumerate(placed):
        pair_runs = runs[k * len(METHODS) : (k + 1) * len(METHODS)]
        for r in pair_runs:
            row = {"pair": pair, **summary_row(r, cfg["checkpoints"], THRESHOLDS)}
            row["moved"] = _moved_half_way(r)
            rows.append(row)
        curves[pair] = iou_table(pair_runs)
        title = f"{pair.replace('-', ' → ')}, disjoint start, {cfg['resolution']}²"
        plot_runs(pair_runs, out / f"disjoint_iou_{pair}.png", title, thresholds=THRESHOLDS)
        write_filmstrips(pair_runs, out, f"disjoint_filmstrip_{pair}", iterations=cfg["save"])
    meta = {"config": {**cfg, "methods": METHODS, "lr": LR, "lambda": LAMBDA},
            "machine": machine(), "iou": curves}  # fmt: skip
    write_table(rows, out, "disjoint", meta)
    return {"rows": rows}


def _moved_half_way(run) -> bool:
    """Whether the final silhouette's centroid covered half the start's distance to the target's."""
    from otsil.raster import rasterize_mask

    res = run.result

    def centroid(mask):
        i, j = np.nonzero(mask)
        return np.array([j.mean(), i.mean()]) if i.size else None

    start = centroid(rasterize_mask(res.mesh_at(0), res.camera))
    final = centroid(rasterize_mask(res.mesh, res.camera))
    goal = centroid(res.target)
    if start is None or final is None or goal is None:
        return False
    return bool(np.linalg.norm(final - goal) <= 0.5 * np.linalg.norm(start - goal))
