"""Several views per iteration: serial against threaded views, in one process (issue 21).

The case of issue 21's acceptance and of ``bench_scaling``'s views sweep:
Armadillo (normalised) decimated to 20k faces (~10k vertices), 8 ring views
(elevation 10°) of Suzanne at 512², the centroids strategy and Large Steps
with the options pinned in ``bench_scaling`` (:data:`STRATEGIES`,
:data:`INTEGRATOR`), ``refine=None``, the ``"rim"`` combination.

Each arm is one :func:`otsil.morph` run of ``WARMUP`` + ``ITERS``
iterations with ``threads=k``; the arms alternate (1, 2, 1, 2, …) so that
the machine's load weighs on them alike. Per arm: the median CPU seconds
(``time.process_time``, every thread) and wall seconds between consecutive
iterations after the warm-up, and the median wall seconds of each stage of
the history (summed over views: with threads they overlap). *wall / serial*
is each threaded arm's wall s/it over the serial arm just before it. Every
arm must end on the same vertices as the first (checked, bit for bit).

``--baseline PATH`` adds an arm run in a subprocess with ``PYTHONPATH=PATH``
(another checkout, e.g. the main branch), serial, for the CPU ratio against
the code before this change.

    OTSIL_DATA_DIR=/work/shared/meshes python benchmarks/bench_views.py
    [--repeats 3] [--threads 1,2] [--iters 5] [--baseline /path/to/checkout] [--no-write]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
ROOT = str(Path(__file__).resolve().parents[1])
sys.path[:0] = [ROOT, str(Path(__file__).resolve().parent)]

from _results import write_section  # noqa: E402
from bench_scaling import INTEGRATOR, STRATEGIES, VIEW_FACES  # noqa: E402

VIEWS, RESOLUTION = 8, 512
WARMUP, ITERS = 2, 5
STAGES = ("sample", "transport", "lift", "combine", "integrate", "evaluate")


def case_mesh(path: Path) -> None:
    """Write the decimated Armadillo to ``path`` (``.npz``), so every arm starts alike."""
    from otsil import data
    from otsil.mesh import decimate, normalize

    mesh = decimate(normalize(data.load("armadillo")), VIEW_FACES)
    np.savez(path, vertices=mesh.vertices, faces=mesh.faces)


def run_arm(mesh_file: str, threads: int | None, iters: int, warmup: int) -> dict:
    """One morph of the case in this process; ``threads=None``: the call without the
    argument (a checkout that predates it)."""
    import otsil
    from otsil.mesh import Mesh
    from otsil.multiview import ring_cameras

    z = np.load(mesh_file)
    mesh = Mesh(z["vertices"], z["faces"])
    cams = ring_cameras(VIEWS, elevation=10.0, resolution=RESOLUTION)
    name, options = STRATEGIES["centroids"]
    stamps: list[tuple[float, float]] = []

    def tick(record, m):
        stamps.append((time.process_time(), time.perf_counter()))

    extra = {} if threads is None else {"threads": threads}
    r = otsil.morph(
        mesh, [(c, "suzanne") for c in cams], strategy=name, strategy_options=options,
        integrator=INTEGRATOR[0], integrator_options=INTEGRATOR[1], iterations=warmup + iters,
        refine=None, save=None, callback=tick, **extra,
    )  # fmt: skip
    d = np.diff(np.array(stamps), axis=0)[warmup - 1 :]
    hist = r.history[warmup + 1 :]
    return {
        "threads": threads,
        "cpu": float(np.median(d[:, 0])),
        "wall": float(np.median(d[:, 1])),
        "stages": {k: float(np.median([h.seconds.get(k, 0.0) for h in hist])) for k in STAGES},
        "iou": float(r.history[-1].iou),
        "vertices": hashlib.sha256(np.ascontiguousarray(r.mesh.vertices).tobytes()).hexdigest(),
        "otsil": str(Path(otsil.__file__).parent),
    }


def run_baseline(checkout: str, mesh_file: str, iters: int, warmup: int) -> dict:
    """The serial arm in a subprocess that imports otsil from ``checkout``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "arm.json"
        env = {**os.environ, "PYTHONPATH": checkout}
        cmd = [sys.executable, __file__, "--one", mesh_file, str(out), str(iters), str(warmup)]
        subprocess.run(cmd, env=env, check=True, cwd=checkout)
        row = json.loads(out.read_text())
    return {**row, "threads": f"1 ({Path(checkout).name})"}


def report(rows: list[dict], load: tuple[float, float], repeats: int) -> str:
    serial = [r for r in rows if r["threads"] == 1]
    lines = [
        "## Several views per iteration, serial against threaded (`bench_views`, issue 21)",
        "",
        f"Armadillo decimated to {VIEW_FACES // 1000}k faces (~10k vertices) → Suzanne, "
        f"{VIEWS} ring views at {RESOLUTION}², centroids and Large Steps pinned as in "
        "`bench_scaling`, `refine=None`; each arm one morph of "
        f"{WARMUP} + {ITERS} iterations, arms alternating, {repeats} rounds; medians over "
        "the iterations after the warm-up. *CPU s/it*: `time.process_time` (every thread); "
        "*wall / serial*: the arm's wall s/it over the serial arm of its round. Stage seconds "
        "are summed over views (they overlap with threads). Every arm ended on the first "
        "arm's vertices, bit for bit.",
        "",
        "| round | threads | CPU s/it | wall s/it | wall / serial | "
        + " | ".join(STAGES)
        + " | IoU |",
        "|---" * (6 + len(STAGES)) + "|",
    ]
    for r in rows:
        ref = next((s for s in serial if s["round"] == r["round"]), None)
        ratio = f"{r['wall'] / ref['wall']:.2f}" if ref and r is not ref else "–"
        st = " | ".join(f"{r['stages'][k]:.3f}" for k in STAGES)
        lines.append(
            f"| {r['round']} | {r['threads']} | {r['cpu']:.3f} | {r['wall']:.3f} | {ratio} | "
            f"{st} | {r['iou']:.4f} |"
        )
    by: dict = {}
    for r in rows:
        by.setdefault(str(r["threads"]), []).append(r)
    lines += ["", "Medians over the rounds:", ""]
    for k, rs in by.items():
        lines.append(
            f"- threads {k}: CPU {np.median([r['cpu'] for r in rs]):.3f} s/it, wall "
            f"{np.median([r['wall'] for r in rs]):.3f} s/it"
        )
    lines += [
        "",
        f"Load average {load[0]:.1f} at the start and {load[1]:.1f} at the end, on "
        f"{os.cpu_count()} cores (wall seconds stretch under load, CPU seconds less).",
    ]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--one", nargs=4, help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1,2", help="the arms' thread counts, 1 first")
    ap.add_argument("--iters", type=int, default=ITERS)
    ap.add_argument("--baseline", help="a checkout whose serial loop is one more arm")
    ap.add_argument("--no-write", action="store_true", help="do not touch RESULTS.md")
    args = ap.parse_args()
    if args.one:  # the baseline's arm: otsil from its PYTHONPATH, not from this checkout
        sys.path[:] = [p for p in sys.path if p != ROOT]
        mesh_file, out, iters, warmup = args.one
        Path(out).write_text(json.dumps(run_arm(mesh_file, None, int(iters), int(warmup))))
        return
    arms = [int(k) for k in args.threads.split(",")]
    start = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mesh_file = str(Path(tmp) / "mesh.npz")
        case_mesh(Path(mesh_file))
        for rnd in range(args.repeats):
            for k in arms:
                row = {**run_arm(mesh_file, k, args.iters, WARMUP), "round": rnd + 1}
                print(json.dumps(row), flush=True)
                rows.append(row)
            if args.baseline:
                row = {**run_baseline(args.baseline, mesh_file, args.iters, WARMUP),
                       "round": rnd + 1}  # fmt: skip
                print(json.dumps(row), flush=True)
                rows.append(row)
    ours = {r["vertices"] for r in rows if isinstance(r["threads"], int)}
    if len(ours) != 1:
        raise SystemExit(f"the arms ended on different vertices: {sorted(ours)}")
    load = (start, os.getloadavg()[0])
    text = report(rows, load, args.repeats)
    print(text)
    if not args.no_write:
        write_section("bench_views", text)


if __name__ == "__main__":
    main()
