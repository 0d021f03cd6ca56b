"""Step sizes in the paper comparisons (Fig. 4 baseline, Fig. 5 integrators), made explicit.

Two comparisons of the other reproductions depend on a step size chosen once:

- **baseline** (Fig. 4, Armadillo → Suzanne): the transport strategies and
  the diffrast baseline under Large Steps (λ = 19) at both ``lr`` 0.03 (the
  Large Steps paper's reference step) and 0.3 (otsil's default), every method
  at both;
- **integrators** (Fig. 5, Igea → Lucy): each (strategy, integrator) pair at
  its own best step from a small grid (Large Steps 0.03 / 0.1 / 0.3, Adam
  0.003 / 0.01 / 0.03), *best* = the highest mean IoU over the checkpoints of
  a short run of ``select_iterations``; the chosen step is then run for the
  full ``iterations`` and its row reports the step it was chosen at.

Every strategy is named (``pixels-w1`` is the paper's W1 pixel strategy,
rendering at the camera's resolution as in the integrators experiment), no
remeshing, integrator options pinned.

Outputs in ``out``: ``step_sizes_baseline.csv`` / ``.json``,
``step_sizes_integrators.csv`` / ``.json`` (one row per run, the selection runs
marked ``stage = "select"``), ``step_sizes_baseline.png`` (IoU per iteration).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from otsil.executor import run_all
from otsil.experiments._common import (
    THRESHOLDS,
    iou_table,
    load_mesh_pair,
    machine,
    plot_runs,
    run_morph,
    summary_row,
    write_table,
)

__all__ = ["run", "FULL", "QUICK", "best_step", "BASELINE_METHODS", "GRIDS"]

BASELINE_METHODS = ("pixels-w1", "vertices", "centroids", "diffrast")
INTEGRATOR_STRATEGIES = ("pixels-w1", "vertices", "centroids")
#: The step grids of the integrator selection (Large Steps λ pinned at 19).
GRIDS = {"largesteps": (0.03, 0.1, 0.3), "adam": (0.003, 0.01, 0.03)}
LAMBDA = 19.0

FULL = dict(baseline_resolution=1024, baseline_faces=None, baseline_lrs=(0.03, 0.3),
            baseline_iterations=100, baseline_checkpoints=(10, 25, 50, 100),
            resolution=512, max_faces=20_000, select_iterations=25, select_checkpoints=(10, 25),
            iterations=100, checkpoints=(10, 25, 50, 100))  # fmt: skip
QUICK = dict(baseline_resolution=96, baseline_faces=1000, baseline_lrs=(0.03, 0.3),
             baseline_iterations=5, baseline_checkpoints=(2, 5),
             resolution=96, max_faces=1000, select_iterations=3, select_checkpoints=(1, 3),
             iterations=5, checkpoints=(2, 5))  # fmt: skip


def best_step(rows: list[dict], checkpoints) -> float:
    """The ``lr`` of the row with the highest mean IoU over ``checkpoints`` (ties: smaller lr)."""
    score = {r["lr"]: float(np.mean([r[f"iou@{k}"] for k in checkpoints])) for r in rows}
    return max(sorted(score), key=lambda lr: score[lr])


def _options(integrator: str, lr: float) -> dict:
    return {"lr": lr, "lambda_": LAMBDA} if integrator == "largesteps" else {"lr": lr}


def _strategy_options(strategy: str) -> dict:
    return {"resolution": None} if strategy == "pixels-w1" else {}


def run(out, quick: bool = False, executor=None) -> dict:
    """Run both comparisons into ``out``; returns ``{"baseline": [...], "integrators": [...]}``.

    ``executor`` (:mod:`otsil.executor`) runs the morphs; None: here, in turn.
    """
    from otsil.camera import Camera
    from otsil.raster import rasterize

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    common = dict(normalize=False, refine=None, save=None)

    # -- baseline comparison at both steps
    source, target = load_mesh_pair("armadillo", "suzanne", cfg["baseline_faces"])
    cases = [(m, lr) for lr in cfg["baseline_lrs"] for m in BASELINE_METHODS]
    runs = run_all(executor, [
        partial(run_morph, source, target, m, label=f"{m}, lr {lr:g}",
                iterations=cfg["baseline_iterations"], resolution=cfg["baseline_resolution"],
                integrator="largesteps", integrator_options=_options("largesteps", lr), **common)
        for m, lr in cases
    ])  # fmt: skip
    baseline = [
        {"lr": lr, **summary_row(r, cfg["baseline_checkpoints"], THRESHOLDS)}
        for (_, lr), r in zip(cases, runs, strict=True)
    ]
    write_table(baseline, out, "step_sizes_baseline",
                {"config": cfg, "machine": machine(), "iou": iou_table(runs)})  # fmt: skip
    plot_runs(runs, out / "step_sizes_baseline.png", "Armadillo → Suzanne, Large Steps λ 19")

    # -- integrators, each at its best step
    source, target = load_mesh_pair("igea", "lucy", cfg["max_faces"])
    camera = Camera.default(cfg["resolution"])
    mask = rasterize(target, camera).mask
    grid = [(s, i, lr) for i, lrs in GRIDS.items() for s in INTEGRATOR_STRATEGIES for lr in lrs]

    def job(strategy, integrator, lr, iterations):
        label = f"{strategy}, {integrator} lr {lr:g}"
        return partial(run_morph, source, mask, strategy, label=label,
                       iterations=iterations, resolution=cfg["resolution"], camera=camera,
                       integrator=integrator, integrator_options=_options(integrator, lr),
                       strategy_options=_strategy_options(strategy), **common)  # fmt: skip

    select = run_all(executor, [job(s, i, lr, cfg["select_iterations"]) for s, i, lr in grid])
    rows = [
        {"stage": "select", "strategy": s, "integrator": i, "lr": lr,
         **summary_row(r, cfg["select_checkpoints"], THRESHOLDS)}
        for (s, i, lr), r in zip(grid, select, strict=True)
    ]  # fmt: skip
    chosen = []
    for i in GRIDS:
        for s in INTEGRATOR_STRATEGIES:
            sel = [r for r in rows if r["strategy"] == s and r["integrator"] == i]
            chosen.append((s, i, best_step(sel, cfg["select_checkpoints"])))
    final = run_all(executor, [job(s, i, lr, cfg["iterations"]) for s, i, lr in chosen])
    rows += [
        {"stage": "best", "strategy": s, "integrator": i, "lr": lr,
         **summary_row(r, cfg["checkpoints"], THRESHOLDS)}
        for (s, i, lr), r in zip(chosen, final, strict=True)
    ]  # fmt: skip
    write_table(rows, out, "step_sizes_integrators",
                {"config": {**cfg, "grids": GRIDS, "lambda": LAMBDA}, "machine": machine(),
                 "iou": iou_table(final)})  # fmt: skip
    return {"baseline": baseline, "integrators": rows}
