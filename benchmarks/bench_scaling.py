"""How an iteration's cost grows with the mesh, the resolution and the views (issue 21).

Three sweeps of :func:`otsil.morph`, Armadillo → Suzanne (both normalised),
every case in its own subprocess so that its peak memory (``VmHWM``) is
its own:

- *faces*: Armadillo decimated (libigl edge collapse) to ~12k, 25k and 50k
  faces, the full 100k, and subdivided once (1-to-4 midpoints, ~400k), at
  1024²; vertices, centroids, pixels and the diffrast baseline;
- *resolution*: the full Armadillo at 256², 512², 1024² and 2048², the same
  four strategies;
- *views*: 1, 2, 4, 8 and 16 ring views (elevation 10°) at 512² of Armadillo
  decimated to ~10k vertices, centroids, the ``"rim"`` combination.

Each case runs ``WARMUP`` iterations (loading the compiled loops, the first
solves) and then ``ITERS`` timed ones; per iteration it reports the median CPU
seconds (``time.process_time``, all threads of the child) and wall seconds
between consecutive iterations, and the median wall seconds of each stage the
history records (:data:`otsil.morph.STAGES`; *evaluate* is the IoU's
rasterization of every view). The exponent is the least-squares slope of
log(CPU s/it) against log(size).

The strategies' options and the integrator are pinned in :data:`STRATEGIES`
and :data:`INTEGRATOR` (the library's defaults may move); ``refine=None``.

    OTSIL_DATA_DIR=/work/shared/meshes python benchmarks/bench_scaling.py [--quick]
    [--json PATH] [--from-json PATH] [--no-write] [--only faces,resolution,views]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).resolve().parent)]

from _results import write_section  # noqa: E402

#: Every option of each strategy, pinned (the values are the defaults when this
#: benchmark was written, commit 3813efb).
STRATEGIES = {
    "vertices": ("vertices", {"lift": "pinv", "source_cell": 2.0, "relative_blur": 0.05}),
    "centroids": (
        "centroids",
        {"lift": "pinv", "weights": "uniform", "source_cell": 2.0, "relative_blur": 0.05},
    ),
    "pixels": (
        "pixels",
        {
            "lift": "pinv",
            "resolution": 256,
            "p": 2,
            "plan": "solver",
            "average": "sum",
            "footprint": "centre",
            "blur": 2.0,
        },
    ),  # fmt: skip
    "diffrast": ("diffrast", {"loss": "l2"}),
}
#: The integrator and its options, pinned.
INTEGRATOR = ("largesteps", {"lambda_": 19.0, "lr": 0.3, "laplacian": "uniform"})
WARMUP, ITERS = 2, 5
FACES = [12_000, 25_000, 50_000, None, "subdivided"]  # None: the full mesh
RESOLUTIONS = [256, 512, 1024, 2048]
VIEWS = [1, 2, 4, 8, 16]
VIEW_FACES = 20_000  # ~10k vertices
TIMEOUT = 600.0


def _mesh(faces) -> object:
    """Armadillo (normalised) decimated to ``faces``, the full mesh (None) or subdivided once."""
    from otsil import data
    from otsil.mesh import decimate, normalize, subdivide

    mesh = normalize(data.load("armadillo"))
    if faces == "subdivided":
        return subdivide(mesh)
    return mesh if faces is None else decimate(mesh, faces)


def _peak_mib() -> float:
    """This process's peak resident memory in MiB: ``VmHWM`` (reset by ``exec``, unlike
    ``ru_maxrss``, which a child inherits from the parent it was forked from)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run_case(case: dict, mesh_file: str) -> dict:
    """One case in this process: the morph's per-iteration CPU/wall and stage medians."""
    import otsil
    from otsil.mesh import Mesh
    from otsil.morph import STAGES
    from otsil.multiview import ring_cameras

    z = np.load(mesh_file)
    mesh = Mesh(z["vertices"], z["faces"])
    name, options = STRATEGIES[case["strategy"]]
    res = case["resolution"]
    if case.get("views"):
        cams = ring_cameras(case["views"], elevation=10.0, resolution=res)
        target = [(c, "suzanne") for c in cams]
        camera = None
    else:
        target, camera = "suzanne", otsil.Camera.default(res)
    stamps: list[tuple[float, float]] = []

    def tick(record, m):
        stamps.append((time.process_time(), time.perf_counter()))

    rss0 = _peak_mib()
    r = otsil.morph(
        mesh, target, camera, strategy=name, strategy_options=options,
        integrator=INTEGRATOR[0], integrator_options=INTEGRATOR[1],
        iterations=case["iters"] + case["warmup"], refine=None, save=None, callback=tick,
    )  # fmt: skip
    rss1 = _peak_mib()
    if r.stopped != "iterations":
        raise RuntimeError(f"the morph stopped early: {r.stopped} {r.message}")
    s = np.array(stamps)
    d = np.diff(s, axis=0)[case["warmup"] - 1 :]  # iterations warmup+1 .. warmup+iters
    hist = r.history[case["warmup"] + 1 :]
    return {
        **case,
        "n_faces": int(mesh.n_faces),
        "n_vertices": int(mesh.n_vertices),
        "cpu": float(np.median(d[:, 0])),
        "wall": float(np.median(d[:, 1])),
        "stages": {k: float(np.median([h.seconds.get(k, 0.0) for h in hist])) for k in STAGES},
        "n_samples": int(np.median([h.n_samples for h in hist])),
        "n_targets": int(hist[-1].n_targets),
        "iou": float(r.history[-1].iou),
        "rss_setup_mib": rss0,
        "rss_peak_mib": rss1,
        "memory": "VmHWM",
    }


def cases(quick: bool, only: set[str]) -> list[dict]:
    warm, iters = (1, 2) if quick else (WARMUP, ITERS)
    faces = [12_000, 25_000] if quick else FACES
    resolutions = [256, 512] if quick else RESOLUTIONS
    views = [1, 2] if quick else VIEWS
    out = []
    base = {"warmup": warm, "iters": iters}
    if "faces" in only:
        for f in faces:
            for s in STRATEGIES:
                out.append({**base, "sweep": "faces", "faces": f, "resolution": 1024,
                            "strategy": s})  # fmt: skip
    if "resolution" in only:
        for res in resolutions:
            for s in STRATEGIES:
                out.append({**base, "sweep": "resolution", "faces": None, "resolution": res,
                            "strategy": s})  # fmt: skip
    if "views" in only:
        for k in views:
            out.append({**base, "sweep": "views", "faces": VIEW_FACES, "resolution": 512,
                        "strategy": "centroids", "views": k})  # fmt: skip
    return out


def run_all(todo: list[dict], workdir: Path, timeout: float) -> list[dict]:
    meshes: dict = {}
    results = []
    for case in todo:
        key = case["faces"]
        if key not in meshes:
            m = _mesh(key)
            path = workdir / f"mesh_{key}.npz"
            np.savez(path, vertices=m.vertices, faces=m.faces)
            meshes[key] = str(path)
        out = workdir / "case.json"
        cmd = [sys.executable, __file__, "--one", json.dumps(case), meshes[key], str(out)]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, timeout=timeout, capture_output=True, text=True)
            if proc.returncode == 0:
                row = json.loads(out.read_text())
            else:
                last = (proc.stderr.strip().splitlines() or ["?"])[-1]
                row = {**case, "skipped": last[:120]}
        except subprocess.TimeoutExpired:
            row = {**case, "skipped": f"timeout {timeout:.0f} s"}
        row["case_seconds"] = time.perf_counter() - t0
        print(json.dumps(row), flush=True)
        results.append(row)
    return results


def slope(x, y) -> float:
    """Least-squares slope of log y against log x (NaN with fewer than two points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


STAGE_COLS = ("sample", "transport", "lift", "combine", "integrate", "evaluate")


def _dominant(row) -> str:
    st = row["stages"]
    k = max(STAGE_COLS, key=lambda s: st.get(s, 0.0))
    total = sum(st.get(s, 0.0) for s in STAGE_COLS)
    return f"{k} ({100 * st[k] / total:.0f}%)" if total > 0 else "–"


def table(rows: list[dict], size_col: str, size_of) -> list[str]:
    head = (
        f"| strategy | {size_col} | samples | CPU s/it | wall s/it | "
        + " | ".join(STAGE_COLS)
        + " | dominant | peak MiB (setup) | IoU |"
    )
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['strategy']} | {size_of(r)} | | {r['skipped']} |" + " |" * 11)
            continue
        st = " | ".join(f"{r['stages'][s]:.3f}" for s in STAGE_COLS)
        lines.append(
            f"| {r['strategy']} | {size_of(r)} | {r['n_samples']} | {r['cpu']:.3f} | "
            f"{r['wall']:.3f} | {st} | {_dominant(r)} | {r['rss_peak_mib']:.0f} "
            f"({r['rss_setup_mib']:.0f}) | {r['iou']:.3f} |"
        )
    return lines


def exponents(rows, size, strategies, lo=None) -> str:
    parts = []
    for s in strategies:
        sel = [r for r in rows if r["strategy"] == s and "skipped" not in r]
        sel = [r for r in sel if lo is None or size(r) >= lo]
        parts.append(f"{s} {slope([size(r) for r in sel], [r['cpu'] for r in sel]):.2f}")
    return ", ".join(parts)


def _memory_note(results: list[dict]) -> str:
    """How the rows' peak memory was read (rows without ``memory`` predate ``VmHWM``)."""
    old = sorted({r["sweep"] for r in results if "memory" not in r})
    if not old:
        return "`VmHWM` of `/proc/self/status`."
    return (
        f"`ru_maxrss` in the {' and '.join(old)} sweeps (a forked child inherits the parent's "
        "high-water mark, so a peak equal to the bracket may hide a smaller one; the parent "
        "held at most the 400k-face mesh) and `VmHWM` elsewhere."
    )


def report(results: list[dict], quick: bool, load: tuple[float, float]) -> str:
    body = [
        "## Scaling: seconds per iteration against faces, resolution and views (`bench_scaling`, "
        "issue 21)",
        "",
        "Armadillo → Suzanne (normalised), each case its own subprocess; "
        f"{results[0]['warmup']} warm-up iterations, then the median of {results[0]['iters']}: "
        "CPU s (`time.process_time`, all threads) and wall s between iterations, and the wall "
        "seconds of each stage the history records (*evaluate*: the IoU's rasterization). "
        "*peak MiB*: the child's peak resident memory after the run (in brackets: before the "
        "morph, with the mesh loaded and the libraries imported), read as "
        + _memory_note(results)
        + " Options pinned in the script: "
        "vertices and centroids `lift='pinv', source_cell=2, relative_blur=0.05` (centroids "
        "`weights='uniform'`), pixels `p=2, average='sum', resolution=256, footprint='centre'`, "
        "diffrast `loss='l2'`; Large Steps λ 19, lr 0.3; `refine=None`, solver `auto`. "
        "*exponent*: least-squares slope of log CPU s/it against log size.",
        "",
    ]
    if quick:
        body += ["**Smoke run (`--quick`): too few iterations and sizes to read.**", ""]
    faces = [r for r in results if r["sweep"] == "faces"]
    if faces:
        faces.sort(key=lambda r: (list(STRATEGIES).index(r["strategy"]), r.get("n_faces", 0)))
        body += ["### Faces (1024²)", ""]
        body += table(faces, "faces", lambda r: r.get("n_faces", r["faces"]))
        body += [
            "",
            "Exponent against faces, 25k–400k: "
            + exponents(faces, lambda r: r["n_faces"], STRATEGIES, lo=20_000)
            + "; over all sizes: "
            + exponents(faces, lambda r: r["n_faces"], STRATEGIES)
            + ".",
            "",
        ]
    res = [r for r in results if r["sweep"] == "resolution"]
    if res:
        res.sort(key=lambda r: (list(STRATEGIES).index(r["strategy"]), r["resolution"]))
        body += ["### Resolution (full Armadillo, 99,976 faces)", ""]
        body += table(res, "resolution", lambda r: f"{r['resolution']}²")
        body += [
            "",
            "Exponent against target pixels (resolution²), 256²–2048²: "
            + exponents(res, lambda r: r["resolution"] ** 2, STRATEGIES)
            + ".",
            "",
        ]
    views = [r for r in results if r["sweep"] == "views"]
    if views:
        views.sort(key=lambda r: r["views"])
        body += ["### Views (512², centroids, Armadillo decimated to ~10k vertices)", ""]
        body += table(views, "views", lambda r: r["views"])
        body += [
            "",
            "Exponent against views: "
            + exponents(views, lambda r: r["views"], ["centroids"])
            + ".",
            "",
        ]
    runs = [r for r in results if "load" in r] or [{"load": load, "sweep": "all"}]
    loads = "; ".join(
        f"{r['load'][0]:.1f} at the start and {r['load'][1]:.1f} at the end of the run that "
        f"ended with the {r['sweep']} sweep"
        for r in runs
    )
    body.append(
        f"Load average {loads}, on {os.cpu_count()} cores (wall times stretch under load; "
        "CPU seconds less so)."
    )
    return "\n".join(body)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--one", nargs=3, metavar=("CASE", "MESH", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="a smoke run: few sizes, 2 iterations")
    ap.add_argument("--only", default="faces,resolution,views")
    ap.add_argument("--json", type=Path, help="write the results here (one JSON per line)")
    ap.add_argument("--from-json", type=Path, help="only rebuild the tables from this file")
    ap.add_argument("--no-write", action="store_true", help="do not touch RESULTS.md")
    ap.add_argument("--timeout", type=float, default=TIMEOUT)
    args = ap.parse_args()
    if args.one:
        case, mesh_file, out = args.one
        Path(out).write_text(json.dumps(run_case(json.loads(case), mesh_file)))
        return
    if args.from_json:
        lines = args.from_json.read_text().splitlines()
        results = [json.loads(x) for x in lines if x.startswith("{")]
        load = tuple(results[-1].get("load", (float("nan"),) * 2))
    else:
        start = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as tmp:
            todo = cases(args.quick, set(args.only.split(",")))
            results = run_all(todo, Path(tmp), args.timeout)
        load = (start, os.getloadavg()[0])
        results[-1]["load"] = load
        if args.json:
            args.json.write_text("".join(json.dumps(r) + "\n" for r in results))
    text = report(results, args.quick, load)
    print(text)
    if not args.no_write:
        write_section("bench_scaling", text)


if __name__ == "__main__":
    main()
