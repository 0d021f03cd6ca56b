"""Rasterizer speed on one core: Armadillo, front view, several resolutions and face counts.

Run: ``python benchmarks/bench_raster.py [--quick]`` (needs OTSIL_DATA_DIR or
../shared/meshes for armadillo.obj). Pins itself to one CPU and one BLAS/OpenMP
thread. Times are the best CPU time of several runs (best wall time in brackets),
including the projection of the vertices.

Targets (issue 2): mask + face ids at 1024² ≤ 0.25 s and at 256² ≤ 0.05 s;
fragments and their incidence matrix at 1024² ≤ 0.5 s. The comparison is the
obvious alternative: every pixel of every face's bounding box tested by
floating-point edge functions, z-buffered the same way.

The mask-only path (`rasterize_mask`, issue 6: the morph's evaluation) is
timed against the full rasterizer in the same run, with its face topology
built once (as the morph does); its mask is checked equal to the full one.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

import otsil  # noqa: E402
from otsil.raster import mask_topology, rasterize, rasterize_mask  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

TARGETS = {("ids", 256): 0.05, ("ids", 1024): 0.25, ("incidence", 1024): 0.5}


def load_armadillo() -> otsil.Mesh:
    root = Path(os.environ.get("OTSIL_DATA_DIR", Path(__file__).parents[2] / "shared" / "meshes"))
    path = root / "armadillo.obj"
    if not path.exists():
        sys.exit(f"armadillo.obj not found in {root}; set OTSIL_DATA_DIR to the meshes folder")
    t = trimesh.load(path, process=False)
    return otsil.normalize(otsil.Mesh(np.asarray(t.vertices), np.asarray(t.faces)))


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """Best CPU time and best wall time of at least ``repeats`` runs (more while short).

    The process is single-threaded and pinned to one core, so its CPU time is
    the one-core cost even when other processes share the machine; wall time
    is what a user waits on an idle machine only.
    """
    out = fn()  # warm-up
    cpu, wall = [], []
    while len(cpu) < repeats or (sum(wall) < 1.0 and len(cpu) < 5 * repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return min(cpu), min(wall), out


def bbox_baseline(mesh: otsil.Mesh, camera: otsil.Camera) -> np.ndarray:
    """Front-most face ids by testing every bounding-box pixel of every face (floats)."""
    uv, z = camera.project(mesh.vertices)
    h, w = camera.height, camera.width
    x, y = uv[mesh.faces, 0], uv[mesh.faces, 1]
    c0 = np.clip(np.ceil(x.min(1) - 0.5), 0, w).astype(np.int64)
    c1 = np.clip(np.floor(x.max(1) - 0.5), -1, w - 1).astype(np.int64)
    r0 = np.clip(np.ceil(y.min(1) - 0.5), 0, h).astype(np.int64)
    r1 = np.clip(np.floor(y.max(1) - 0.5), -1, h - 1).astype(np.int64)
    nw, nh = np.maximum(c1 - c0 + 1, 0), np.maximum(r1 - r0 + 1, 0)
    n = nw * nh
    face = np.repeat(np.arange(len(n)), n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    px = c0[face] + k % nw[face] + 0.5
    py = r0[face] + k // nw[face] + 0.5
    xa, ya = x[face], y[face]
    e = [
        (xa[:, (i + 1) % 3] - xa[:, i]) * (py - ya[:, i])
        - (ya[:, (i + 1) % 3] - ya[:, i]) * (px - xa[:, i])
        for i in range(3)
    ]
    inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
    face, px, py = face[inside], px[inside], py[inside]
    zf = z[mesh.faces[face]].mean(1)  # flat depth: the baseline is about coverage cost
    pix = (py - 0.5).astype(np.int64) * w + (px - 0.5).astype(np.int64)
    zbuf = np.full(h * w, np.inf)
    np.minimum.at(zbuf, pix, zf)
    win = zf == zbuf[pix]
    ids = np.full(h * w, -1)
    ids[pix[win]] = face[win]
    return ids.reshape(h, w)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no 400k-face mesh")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    repeats = 3 if args.quick else 7

    base = load_armadillo()
    meshes = {"armadillo": base}
    for budget in (25_000, 50_000):
        meshes[f"decimated {budget // 1000}k"] = otsil.decimate(base, budget)
    if not args.quick:
        meshes["subdivided"] = otsil.subdivide(base)

    rows = []
    resolutions = (256, 512, 1024, 2048)
    topo_s = {}
    for name, mesh in meshes.items():
        topo_s[name], _, topo = timed(lambda m=mesh: mask_topology(m.faces), 3)
        for res in resolutions if name == "armadillo" else (256, 1024):
            cam = otsil.Camera.default(res)
            t_ids, m_ids, r = timed(lambda m=mesh, c=cam: rasterize(m, c), repeats)
            t_mask, m_mask, mask = timed(
                lambda m=mesh, c=cam, t=topo: rasterize_mask(m, c, topology=t), repeats
            )
            if not np.array_equal(mask, r.mask):
                sys.exit(f"rasterize_mask differs from rasterize on {name} at {res}²")

            def with_incidence(m=mesh, c=cam):
                r = rasterize(m, c, fragments=True)
                return r, r.fragments.incidence()

            t_inc, m_inc, (rf, _) = timed(with_incidence, repeats)
            row = {
                "mesh": name,
                "faces": mesh.n_faces,
                "res": res,
                "ids": (t_ids, m_ids),
                "mask": (t_mask, m_mask),
                "topology": topo.kind,
                "incidence": (t_inc, m_inc),
                "pixels": int(r.mask.sum()),
                "fragments": int(rf.fragments.pixel.size),
            }
            if name == "armadillo" and res <= 1024:
                t_bb, m_bb, ids_bb = timed(lambda m=mesh, c=cam: bbox_baseline(m, c), repeats)
                row["bbox"] = (t_bb, m_bb)
                row["bbox_differ"] = int(np.count_nonzero((ids_bb >= 0) != r.mask))
            rows.append(row)
            print(
                f"{name:>14} F={mesh.n_faces:>7} {res:>5}²  ids {t_ids * 1e3:7.1f} ms  "
                f"mask {t_mask * 1e3:6.1f} ms  "
                f"fragments+incidence {t_inc * 1e3:7.1f} ms  "
                f"({row['fragments']} fragments)"
                + (f"  bbox baseline {row['bbox'][0] * 1e3:7.1f} ms" if "bbox" in row else ""),
                flush=True,
            )

    def cell(kind, row):
        best, wall = row[kind]
        target = TARGETS.get((kind, row["res"])) if row["mesh"] == "armadillo" else None
        mark = "" if target is None else (" ✓" if best <= target else " ✗")
        return f"{best * 1e3:.1f} ({wall * 1e3:.1f}){mark}"

    lines = [
        "## Rasterizer (`otsil.rasterize`), one core",
        "",
        "Normalised mesh, `Camera.default(res)` front view, projection included. "
        "Best CPU time of the pinned single-threaded process in ms (best wall time in "
        "brackets; they differ when other processes share the core); ✓/✗ against the "
        "issue-2 targets "
        "(ids: 256² ≤ 50 ms, 1024² ≤ 250 ms; incidence: 1024² ≤ 500 ms). *bbox* is the "
        "obvious alternative: every bounding-box pixel of every face tested by float "
        "edge functions (no fill rule), z-buffered the same way. *mask only* is "
        "`rasterize_mask` (issue 6: the morph's IoU), the same mask with no depth or face "
        "ids, from the contour edges on these closed manifolds, its `mask_topology` built "
        "once outside the timing; *ratio* is mask + face ids over mask only, same run.",
        "",
        "| mesh | faces | res | mask + face ids | mask only | ratio | + fragments + incidence "
        "| bbox baseline | covered pixels | fragments |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        bb = f"{row['bbox'][0] * 1e3:.1f} ({row['bbox'][1] * 1e3:.1f})" if "bbox" in row else "–"
        mask = f"{row['mask'][0] * 1e3:.1f} ({row['mask'][1] * 1e3:.1f})"
        lines.append(
            f"| {row['mesh']} | {row['faces']:,} | {row['res']}² | {cell('ids', row)} | "
            f"{mask} | {row['ids'][0] / row['mask'][0]:.1f} | "
            f"{cell('incidence', row)} | {bb} | {row['pixels']:,} | {row['fragments']:,} |"
        )
    differ = {r["res"]: r["bbox_differ"] for r in rows if "bbox_differ" in r}
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines += [
        "",
        "Pixels where the baseline's mask differs from `rasterize`'s: "
        + ", ".join(f"{n} at {res}²" for res, n in differ.items())
        + ". Times scale with faces (per-face set-up) plus covered (face, row) "
        "pairs and fragments (per-pixel work). `rasterize_mask` equals `rasterize`'s mask "
        "on every row (checked in the run); topology kinds: "
        + ", ".join(sorted({f"{r['mesh']} {r['topology']}" for r in rows}))
        + "; building it (once per morph): "
        + ", ".join(f"{n} {t * 1e3:.0f} ms" for n, t in topo_s.items())
        + ".",
        "",
        f"Load average at the end of the run: {load[0]:.2f} on {os.cpu_count()} cores.",
    ]
    body = "\n".join(lines)
    print(body)
    write_section("bench_raster", body)


if __name__ == "__main__":
    main()
