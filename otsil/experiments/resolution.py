"""Resolution (paper Fig. 2): how each strategy's convergence depends on its sampling density.

- **pixels-w1** (the paper's pixel strategy, W1 with face means): the
  source silhouette rendered at 128², 256², 512² (``PixelsW1(resolution=r)``,
  the target pooled to the same grid) on the full Armadillo;
- **vertices** and **centroids**: a base mesh and its one- and two-level
  midpoint tessellations (:func:`otsil.mesh.subdivide`: same surface, 4× and
  16× the faces). The base mesh is Armadillo decimated to 2,000 faces
  (1,002 vertices), so the levels have 2k / 8k / 32k faces.

The pair is Armadillo → Suzanne (the paper does not name Fig. 2's pair; this
is its Fig. 4 pair), Large Steps with its defaults, IoU evaluated at 1024²
for every run. The paper reports that the pixel strategy converges faster at
lower resolution and the geometry strategies faster with more vertices;
the table's iterations (and loop seconds) to IoU 0.8 and 0.95 say whether
that holds here.

Outputs in ``out``: ``resolution_iou.png`` (three panels, IoU per
iteration), ``resolution.csv`` / ``.json`` (one row per run).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from otsil.executor import run_all
from otsil.experiments._common import (
    THRESHOLDS,
    Run,
    iou_table,
    load_mesh_pair,
    machine,
    run_morph,
    summary_row,
    write_table,
)
from otsil.mesh import subdivide

__all__ = ["run", "FULL", "QUICK"]

FULL = dict(source="armadillo", target="suzanne", resolution=1024, iterations=100,
            pixel_resolutions=(128, 256, 512), base_faces=2000, levels=(0, 1, 2),
            geometry=("vertices", "centroids"), checkpoints=(10, 25, 50, 100))  # fmt: skip
QUICK = dict(source="armadillo", target="suzanne", resolution=128, iterations=15,
             pixel_resolutions=(32, 64, 128), base_faces=500, levels=(0, 1, 2),
             geometry=("vertices", "centroids"), checkpoints=(5, 10, 15),
             pixel_max_faces=2000)  # fmt: skip

LEVEL_NAMES = {0: "base", 1: "1x tessellated", 2: "2x tessellated"}


def run(out, quick: bool = False, executor=None) -> dict:
    """Run the experiment into ``out``; returns ``{"rows": [...]}``.

    ``executor`` (:mod:`otsil.executor`) runs the nine morphs; None: here, in turn.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    common = dict(iterations=cfg["iterations"], resolution=cfg["resolution"], save=None,
                  normalize=False)  # fmt: skip
    full, target = load_mesh_pair(cfg["source"], cfg["target"], cfg.get("pixel_max_faces"))
    tasks: dict[str, list[partial]] = {"pixels-w1": []}
    for r in cfg["pixel_resolutions"]:
        tasks["pixels-w1"].append(
            partial(
                run_morph,
                full,
                target,
                "pixels-w1",
                label=f"pixels-w1 {r}²",
                strategy_options={"resolution": r},
                **common,
            )  # fmt: skip
        )
    base, _ = load_mesh_pair(cfg["source"], cfg["target"], cfg["base_faces"])
    meshes = {0: base}
    for level in range(1, max(cfg["levels"]) + 1):
        meshes[level] = subdivide(meshes[level - 1])
    for strategy in cfg["geometry"]:
        tasks[strategy] = [
            partial(run_morph, meshes[lv], target, strategy,
                    label=f"{strategy} {LEVEL_NAMES[lv]} ({meshes[lv].n_vertices} v)", **common)
            for lv in cfg["levels"]
        ]  # fmt: skip
    done = iter(run_all(executor, [t for group in tasks.values() for t in group]))
    groups: dict[str, list[Run]] = {g: [next(done) for _ in group] for g, group in tasks.items()}
    rows = []
    for group, runs in groups.items():
        for r in runs:
            setting = r.config["strategy_options"].get("resolution", r.config["n_vertices"])
            rows.append({"group": group, "setting": setting, "n_faces": r.config["n_faces"],
                         **summary_row(r, cfg["checkpoints"], THRESHOLDS)})  # fmt: skip
    all_runs = [r for runs in groups.values() for r in runs]
    write_table(rows, out, "resolution",
                {"config": cfg, "machine": machine(), "iou": iou_table(all_runs)})  # fmt: skip
    _plot(groups, cfg, out / "resolution_iou.png")
    return {"rows": rows}


def _plot(groups: dict[str, list[Run]], cfg: dict, path: Path) -> Path:
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    from otsil.io import atomic_path

    fig = Figure(figsize=(3.3 * len(groups), 3.2), dpi=110)
    axes = fig.subplots(1, len(groups), squeeze=False)[0]
    for ax, (group, runs) in zip(axes, groups.items(), strict=True):
        for r in runs:
            ax.plot([h.iteration for h in r.result.history], r.result.iou, label=r.label)
        for t in THRESHOLDS:
            ax.axhline(t, color="grey", lw=0.6, ls="--")
        ax.set_title(group, fontsize=9)
        ax.set_xlabel("iteration", fontsize=8)
        ax.set_ylim(0, 1)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    axes[0].set_ylabel(f"IoU at {cfg['resolution']}²", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path
