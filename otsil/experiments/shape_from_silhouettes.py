"""Shape from silhouettes: recover a mesh from K calibrated silhouettes, against the visual hull.

Start from a sphere, morph it with K views on a Fibonacci sphere of cameras
(``otsil.multiview.sphere_cameras``), and score the result on held-out views
(a ring of cameras at 30° elevation, none of them a training view) by IoU,
and against the true mesh by the symmetric Chamfer distance. The classical
anchor is the visual hull of the same K views carved on a voxel grid and
meshed by marching cubes. The ``rim`` rule runs at every K, the plain ``mean`` at
the K its configuration lists. The morph runs centroid stages that find the shape
coarse to fine, then (for the rules in ``carve_rules``) a stage of otsil's W2
pixel strategy that carves the silhouette notches the centroid flow leaves webbed
(between legs, under the neck); the rows before carving are scored as well. Each
row also gives the point-to-surface distance (``surface_distance``) on the same
samples as the Chamfer distance.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np

from otsil import data, shapes
from otsil.executor import run_all
from otsil.io import atomic_path
from otsil.mesh import normalize, subdivide
from otsil.metrics import iou
from otsil.morph import morph
from otsil.multiview import GROOVE_FILL, ring_cameras, sphere_cameras
from otsil.raster import rasterize
from otsil.visual_hull import chamfer_distance, surface_distance, visual_hull


@dataclass(frozen=True)
class Stage:
    """One stage of :func:`recover`'s coarse-to-fine schedule.

    The stage starts from the previous stage's mesh subdivided to
    ``subdivisions`` (an icosphere at that level for the first stage), builds a
    new Large Steps integrator (``lambda_``, ``lr``) on it and runs
    ``iterations`` steps of ``strategy`` against the views' masks downsampled by
    ``factor`` (evaluation is always at full resolution). ``fill`` is the rim
    rule's groove-filling gain (``combine_options``).
    """

    subdivisions: int
    iterations: int
    lr: float
    factor: int = 1
    strategy: str = "centroids"
    lambda_: float = 19.0
    fill: float = GROOVE_FILL


#: Options of each strategy a stage may name. Centroids: area-weighted masses, so
#: a shape with the right silhouette is a fixed point. Pixels (otsil's W2): render
#: at the masks' own resolution; the notches it carves are a few pixels wide.
_STRATEGY_OPTIONS = {"centroids": {"weights": "area"}, "pixels": {"resolution": None}}
#: The centroid stages find the shape: 642 → 2,562 → 10,242 vertices.
_SHAPE = (Stage(3, 30, 0.3, 2), Stage(4, 40, 0.1), Stage(5, 10, 0.03))
#: The pixel stage carves the silhouette notches the centroid flow leaves webbed. Its λ
#: and groove-filling gain were chosen on Spot from 8 views (Chamfer 0.01683, 0.01671,
#: 0.01671, 0.01668 at λ = 4, 5, 7, 5.5 with gain 1; 0.01640 and 0.01638 at gains 0.25
#: and 0.5 with λ 5.5): filling at full gain also refills the notches being carved.
_CARVE = (Stage(5, 30, 0.03, strategy="pixels", lambda_=5.5, fill=0.5),)
#: ``stages`` per model, coarse to fine, then ``carve`` for the rules in ``carve_rules``
#: (the rows before carving are scored too); ``stages_by_k`` and ``carve_by_k`` override
#: them for some K; ``rules`` lists the K each combination rule runs at: the plain mean
#: only where the report compares it, to stay inside the 15-minute budget.
FULL = dict(models=("spot", "puppet"), ks=(1, 2, 4, 8, 16), resolution=512,
            stages={"spot": _SHAPE, "puppet": _SHAPE}, carve={"spot": _CARVE, "puppet": _CARVE},
            stages_by_k={}, carve_by_k={}, carve_rules=("rim",),
            rules={"rim": (1, 2, 4, 8, 16), "mean": (2, 8)}, hull_resolution=192,
            strategy_options=_STRATEGY_OPTIONS)  # fmt: skip
QUICK = dict(models=("puppet",), ks=(1, 4), resolution=128,
             stages={"puppet": (Stage(2, 15, 0.3), Stage(3, 10, 0.1))},
             carve={"puppet": (Stage(3, 5, 0.03, strategy="pixels", lambda_=4.0),)},
             stages_by_k={}, carve_by_k={}, carve_rules=("rim",),
             rules={"rim": (1, 4)}, hull_resolution=64,
             strategy_options=_STRATEGY_OPTIONS)  # fmt: skip


def held_out_cameras(resolution: int):
    return ring_cameras(8, elevation=30.0, start=22.5, resolution=resolution)


def evaluate(mesh, truth, cameras) -> float:
    return float(np.mean([iou(rasterize(mesh, c).mask, rasterize(truth, c).mask) for c in cameras]))


def downsample(camera, mask, factor: int):
    """The view at 1/factor of its resolution: a pixel is set when most of its block is."""
    if factor == 1:
        return camera, mask
    h, w = mask.shape
    if h % factor or w % factor:
        raise ValueError(f"a {w}x{h} mask does not split into {factor}x{factor} blocks")
    blocks = mask.reshape(h // factor, factor, w // factor, factor).mean(axis=(1, 3))
    return camera.with_resolution((w // factor, h // factor)), blocks >= 0.5


def recover(views, stages, rule: str, strategy_options=None, mesh=None):
    """Morph ``mesh`` (default: a sphere) through the :class:`Stage` list; the last stage's result.

    ``strategy_options`` maps a strategy name to its options.

    Large Steps with λ = 19 smooths the high frequencies of a fine mesh so much
    that a fine sphere stays a blob; a coarse sphere finds the overall shape
    fast and each subdivided stage (with a smaller step) adds the detail.
    """
    for st in stages:
        if mesh is None:
            mesh = shapes.sphere(st.subdivisions)
        while mesh.n_faces < 20 * 4**st.subdivisions:
            mesh = subdivide(mesh)
        r = morph(mesh, [downsample(c, m, st.factor) for c, m in views], normalize=False,
                  iterations=st.iterations, combine=rule, save=None, strategy=st.strategy,
                  strategy_options=(strategy_options or {}).get(st.strategy),
                  integrator_options={"lr": st.lr, "lambda_": st.lambda_},
                  combine_options={"fill": st.fill})  # fmt: skip
        mesh = r.mesh
    return r


def run(out, quick: bool = False, executor=None) -> dict:
    """Run the experiment into ``out``; returns ``{"rows": [...], "seconds", "cpu_seconds"}``.

    ``executor`` (:mod:`otsil.executor`) runs the cells (a model, a K, the hull or
    one rule); None: here, in turn. The totals are this process's.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    rows, meshes, tasks = [], {}, []
    start, start_cpu = time.perf_counter(), time.process_time()
    for model in cfg["models"]:
        truth = normalize(data.load(model))
        test_cams = held_out_cameras(cfg["resolution"])
        for k in cfg["ks"]:
            cams = sphere_cameras(k, resolution=cfg["resolution"])
            views = [(c, rasterize(truth, c).mask) for c in cams]
            tasks.append(partial(_hull_cell, model, k, views, truth, test_cams, cfg))
            stages = cfg["stages_by_k"].get(model, {}).get(k, cfg["stages"][model])
            carve = cfg["carve_by_k"].get(model, {}).get(k, cfg["carve"][model])
            for rule in [r for r, ks in cfg["rules"].items() if k in ks]:
                tasks.append(partial(_otsil_cell, model, k, rule, views, truth, test_cams,
                                     stages, carve, cfg))  # fmt: skip
    for cell in run_all(executor, tasks):
        for row, mesh in cell:
            rows.append(row)
            meshes[(row["model"], row["views"], row["method"])] = mesh
    totals = {
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - start_cpu,
    }
    with atomic_path(out / "shape_from_silhouettes.json", overwrite=True) as tmp:
        tmp.write_text(
            json.dumps({"config": cfg, "rows": rows, **totals}, indent=1, default=asdict)
        )
    _write_csv(rows, out / "shape_from_silhouettes.csv")
    _plot(rows, out / "held_out_iou.png")
    _figure(meshes, cfg, out / "recovered.png")
    return {"rows": rows, **totals}


def _hull_cell(model, k, views, truth, test_cams, cfg) -> list[tuple[dict, object]]:
    """The visual hull's row and mesh for one model and K."""
    t, c = time.perf_counter(), time.process_time()
    hull = visual_hull(views, resolution=cfg["hull_resolution"])
    row = _row(model, k, "visual hull", hull, truth, test_cams, time.perf_counter() - t,
               cpu=time.process_time() - c)  # fmt: skip
    _report(row)
    return [(row, hull)]


def _otsil_cell(model, k, rule, views, truth, test_cams, stages, carve, cfg):
    """otsil's rows and meshes for one model, K and rule: before carving (if it carves), after."""
    cells = []
    carved = rule in cfg["carve_rules"] and len(carve) > 0
    t, c = time.perf_counter(), time.process_time()
    r = recover(views, stages, rule, cfg["strategy_options"])
    seconds, cpu = time.perf_counter() - t, time.process_time() - c
    label = f"otsil ({rule}, before carving)" if carved else f"otsil ({rule})"
    cells.append((_row(model, k, label, r.mesh, truth, test_cams, seconds,
                       train_iou=r.iou[-1], cpu=cpu), r.mesh))  # fmt: skip
    _report(cells[-1][0])
    if not carved:
        return cells
    t, c = time.perf_counter(), time.process_time()
    r = recover(views, carve, rule, cfg["strategy_options"], mesh=r.mesh)
    seconds += time.perf_counter() - t
    cpu += time.process_time() - c
    cells.append((_row(model, k, f"otsil ({rule})", r.mesh, truth, test_cams, seconds,
                       train_iou=r.iou[-1], cpu=cpu), r.mesh))  # fmt: skip
    _report(cells[-1][0])
    return cells


def _report(row) -> None:
    print(f"{row['model']} K={row['views']:2d} {row['method']:27s} held-out IoU "
          f"{row['held_out_iou']:.3f} Chamfer {row['chamfer']:.4f} "
          f"({row['seconds']:.0f} s, {row['cpu_seconds']:.0f} s CPU)", flush=True)  # fmt: skip


def _row(model, k, method, mesh, truth, cams, seconds, train_iou=float("nan"), cpu=float("nan")):
    return {
        "model": model, "views": k, "method": method,
        "held_out_iou": evaluate(mesh, truth, cams),
        "chamfer": chamfer_distance(mesh, truth),
        "surface_distance": surface_distance(mesh, truth),
        "train_iou": float(train_iou), "seconds": seconds, "cpu_seconds": cpu,
    }  # fmt: skip


def _write_csv(rows, path):
    import csv

    with atomic_path(path, overwrite=True) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _plot(rows, path):
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    models = sorted({r["model"] for r in rows})
    fig = Figure(figsize=(4.5 * len(models), 6))
    axes = fig.subplots(2, len(models), squeeze=False)
    for col, model in enumerate(models):
        for method in sorted({r["method"] for r in rows}):
            sel = [r for r in rows if r["model"] == model and r["method"] == method]
            ks = [r["views"] for r in sel]
            axes[0, col].plot(ks, [r["held_out_iou"] for r in sel], "o-", label=method)
            axes[1, col].plot(ks, [r["chamfer"] for r in sel], "o-", label=method)
        axes[0, col].set_title(model)
        axes[0, col].set_ylabel("held-out IoU")
        axes[1, col].set_ylabel("Chamfer distance")
        for ax in axes[:, col]:
            ax.set_xscale("log", base=2)
            ax.set_xlabel("views K")
            ax.grid(alpha=0.3)
        axes[0, col].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def _figure(meshes, cfg, path):
    """Truth, visual hull and otsil's recoveries at K = 8 (else the largest K), held-out view."""
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    from otsil.render import shade

    k = 8 if 8 in cfg["ks"] else max(cfg["ks"])
    cam = held_out_cameras(256)[1]
    models = cfg["models"]
    methods = ["visual hull"] + sorted(
        {m for (_, kk, m) in meshes if kk == k and m != "visual hull"}
    )
    fig = Figure(figsize=(2.6 * (1 + len(methods)), 2.8 * len(models)))
    axes = fig.subplots(len(models), 1 + len(methods), squeeze=False)
    for row, model in enumerate(models):
        panels = [("truth", normalize(data.load(model)))]
        panels += [(m, meshes[(model, k, m)]) for m in methods]
        for ax, (title, mesh) in zip(axes[row], panels, strict=True):
            ax.imshow(shade(mesh, cam))
            ax.set_title(f"{model}: {title}" if title == "truth" else f"{title}, K={k}", fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
