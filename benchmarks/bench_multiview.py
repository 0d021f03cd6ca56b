"""Several views with the defaults: a sphere into 8 ring views, against the visual hull.

For each model a sphere (``otsil morph sphere``'s source, normalised) is
morphed into 8 calibrated ring views at 256² (elevation 10°) for at most 150
iterations by :func:`otsil.morph` with every default (the phases of
:mod:`otsil.carving`: find the shape, pull the outlines onto the targets and
along the parts they miss with remeshing, carve; every remeshing and the end
projected onto the views' silhouettes: cut by the visual hull, and grown by the
hull's cells on the target pixels left uncovered) and, in the same process
unless ``--no-old``, by the old default (centroids, Large Steps λ 19 and lr
0.3 throughout, which ``strategy_options={"weights": "uniform"}`` keeps). Both are scored on 6
held-out views (25° elevation, azimuths 15°, 75°, …, none a training view) by
the mean IoU against the true model's silhouettes; the anchor is the visual
hull of the same 8 masks (``otsil.visual_hull``, 192³ voxels). Each morph's
mesh gets the structural measures of :mod:`otsil.quality` (self-intersecting
face pairs, faces below a tenth of the median area, the 10th percentile of the
minimum angle), its signed volume over the truth's and whether it is
tangled (:func:`otsil.untangle.tangled`: turned inside out or crossing itself
somewhere). CPU seconds are
``time.process_time`` of this process (all threads); the machine is shared,
so compare the two rows of a model, not the seconds across runs.

Run from the repository root with ``OTSIL_DATA_DIR`` set:
``python benchmarks/bench_multiview.py [--models spot armadillo lucy igea]
[--iters 150] [--no-old] [--no-write]`` (any model of ``otsil.data.MODELS``);
``--figure PATH`` writes the held-out view of truth, hull and the morphs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).resolve().parent)]

from otsil import data  # noqa: E402
from otsil.mesh import normalize  # noqa: E402
from otsil.metrics import iou  # noqa: E402
from otsil.morph import morph  # noqa: E402
from otsil.multiview import ring_cameras  # noqa: E402
from otsil.raster import rasterize  # noqa: E402
from otsil.visual_hull import visual_hull  # noqa: E402

RESOLUTION = 256
TRAIN = dict(k=8, elevation=10.0, start=0.0)
HELD_OUT = dict(k=6, elevation=25.0, start=15.0)


def setup(model: str, resolution: int = RESOLUTION):
    """The truth, the training views (camera, mask) and the held-out cameras."""
    truth = normalize(data.load(model))
    cams = ring_cameras(TRAIN["k"], elevation=TRAIN["elevation"], start=TRAIN["start"],
                        resolution=resolution)  # fmt: skip
    test = ring_cameras(HELD_OUT["k"], elevation=HELD_OUT["elevation"], start=HELD_OUT["start"],
                        resolution=resolution)  # fmt: skip
    return truth, [(c, rasterize(truth, c).mask) for c in cams], test


def held_out_iou(mesh, truth, cameras) -> float:
    return float(np.mean([iou(rasterize(mesh, c).mask, rasterize(truth, c).mask) for c in cameras]))


def _structure(mesh, truth) -> dict:
    """The ``otsil.quality`` measures of one mesh (it shares no faces with the sphere).

    ``volume`` is the signed volume over the truth's: a surface turned inside
    out in places encloses less, or negative, volume.
    """
    from otsil.quality import count_self_intersections, min_angles, signed_volume, small_face_share
    from otsil.untangle import tangled

    return {
        "self_intersections": count_self_intersections(mesh),
        "small_faces": small_face_share(mesh),
        "min_angle_p10": float(np.percentile(min_angles(mesh), 10)),
        "volume": signed_volume(mesh.vertices, mesh.faces)
        / signed_volume(truth.vertices, truth.faces),
        # on a grid of cells about 1.5 px at 256² (half the refined edge length)
        "tangled": tangled(mesh, 0.0135),
    }


def _run(label, truth, views, test, **kw):
    t, c = time.perf_counter(), time.process_time()
    r = morph("sphere", views, save=None, **kw)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    n = r.history[-1].iteration
    return {**_structure(r.mesh, truth),
        "method": label, "held_out_iou": held_out_iou(r.mesh, truth, test),
        "train_iou": float(r.iou[-1]), "iterations": n, "vertices": r.mesh.n_vertices,
        "cpu_s_per_it": cpu / max(n, 1), "wall_s_per_it": wall / max(n, 1),
        "stopped": r.stopped, "remeshed_at": sorted(k for k in r.faces if k > 0),
    }, r.mesh  # fmt: skip


def bench(model: str, iters: int, old: bool = True):
    truth, views, test = setup(model)
    rows, meshes = [], {"truth": truth}
    c = time.process_time()
    hull = visual_hull(views, resolution=192)
    meshes["visual hull"] = hull
    rows.append({"method": "visual hull", "held_out_iou": held_out_iou(hull, truth, test),
                 "cpu_s": time.process_time() - c})  # fmt: skip
    print(model, rows[-1], flush=True)
    row, meshes["default"] = _run("default (find, grow, carve; projected)", truth, views, test,
                                  iterations=iters)  # fmt: skip
    rows.append(row)
    print(model, row, flush=True)
    if old:
        row, meshes["old default"] = _run("old default (centroids throughout)", truth, views,
                                          test, iterations=iters,
                                          strategy_options={"weights": "uniform"})  # fmt: skip
        rows.append(row)
        print(model, row, flush=True)
    return rows, meshes


def table(results, iters) -> str:
    lines = [
        "| model | method | held-out IoU | hull − 0.02 met | train IoU | iterations | vertices "
        "| CPU s / it | wall s / it | self-int. pairs | faces < 10% median | min angle p10 "
        "| volume / truth's | tangled | remeshes | stopped |",
        "|---|---|---:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|---:|---|",
    ]
    for model, rows in results.items():
        hull = rows[0]["held_out_iou"]
        for r in rows:
            if r["method"] == "visual hull":
                lines.append(f"| {model} | visual hull (192³) | {hull:.3f} | | | | | "
                             f"({r['cpu_s']:.1f} CPU s) | | | | | | | | |")  # fmt: skip
                continue
            ok = "✓" if r["held_out_iou"] >= max(0.93, hull - 0.02) else "✗"
            lines.append(
                f"| {model} | {r['method']} | **{r['held_out_iou']:.3f}** | {ok} | "
                f"{r['train_iou']:.3f} | {r['iterations']} | {r['vertices']} | "
                f"{r['cpu_s_per_it']:.2f} | {r['wall_s_per_it']:.2f} | "
                f"{r['self_intersections']} | {100 * r['small_faces']:.1f}% | "
                f"{r['min_angle_p10']:.1f}° | {r['volume']:.3f} | "
                f"{'yes' if r['tangled'] else 'no'} | {len(r['remeshed_at'])} | "
                f"{r['stopped']} |"
            )
    return "\n".join(lines)


def figure(meshes_by_model, path):
    from matplotlib.figure import Figure

    from otsil.io import atomic_path
    from otsil.render import shade

    cam = ring_cameras(HELD_OUT["k"], elevation=HELD_OUT["elevation"], start=HELD_OUT["start"],
                       resolution=256)[1]  # fmt: skip
    names = [n for n in ("truth", "visual hull", "default", "old default")
             if any(n in m for m in meshes_by_model.values())]  # fmt: skip
    fig = Figure(figsize=(2.4 * len(names), 2.5 * len(meshes_by_model)))
    axes = fig.subplots(len(meshes_by_model), len(names), squeeze=False)
    for row, (model, meshes) in enumerate(meshes_by_model.items()):
        for ax, name in zip(axes[row], names, strict=True):
            ax.axis("off")
            if name in meshes:
                ax.imshow(shade(meshes[name], cam))
                ax.set_title(f"{model}: {name}", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=100)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--models",
        nargs="+",
        default=["armadillo", "lucy"],
        choices=list(data.MODELS),
        metavar="MODEL",
        help=f"models to run, of {', '.join(data.MODELS)}",
    )
    ap.add_argument("--iters", type=int, default=150)
    ap.add_argument("--no-old", action="store_true", help="skip the old default's rows")
    ap.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument("--figure", help="write the held-out view of each model's meshes here")
    args = ap.parse_args(argv)
    if not os.environ.get("OTSIL_DATA_DIR"):
        ap.error("set OTSIL_DATA_DIR to the folder with the models (armadillo.obj, lucy.obj, ...)")
    results, meshes = {}, {}
    load0 = os.getloadavg()[0]
    for model in args.models:
        results[model], meshes[model] = bench(model, args.iters, old=not args.no_old)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1))
    body = table(results, args.iters)
    print(body)
    if args.figure:
        figure(meshes, args.figure)
    if not args.no_write:
        from _results import write_section  # noqa: PLC0415

        text = (
            "## Several views with the defaults (`bench_multiview`, issue 17)\n\n"
            f"A sphere into {TRAIN['k']} ring views at {RESOLUTION}² (elevation "
            f"{TRAIN['elevation']:.0f}°), at most {args.iters} iterations, every default of "
            "`otsil.morph`, "
            + ("" if args.no_old else "against the old default (centroids throughout) and ")
            + "the visual "
            f"hull of the same masks; held-out IoU: mean over {HELD_OUT['k']} views at "
            f"{HELD_OUT['elevation']:.0f}° elevation, azimuths {HELD_OUT['start']:.0f}° + "
            f"k·{360 // HELD_OUT['k']}°. ✓: held-out IoU ≥ 0.93 and ≥ the hull's − 0.02 "
            "(issue 17's acceptance). Load average "
            f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on 2 cores "
            "(CPU seconds count all threads).\n\n"
            f"{body}\n"
        )
        write_section("bench_multiview", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
