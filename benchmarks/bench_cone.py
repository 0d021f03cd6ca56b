"""The pixel strategy's cone lift against its centre lift: cost and vertex coverage.

``Pixels(footprint="cone")`` reaches every face overlapping a pixel's square,
``footprint="centre"`` the faces under its centre. On the normalised Armadillo
(front view, ``Camera.default(1024)``) rendered at 128², 256² and 512², each
variant's ``sample`` (render, fragments, backprojection blocks) plus one
``lift_velocity`` with a fixed random gradient is timed in CPU seconds, the two
variants interleaved ``--repeats`` times in one process (the machine is shared);
the ratio cone / centre of the medians is the figure of merit (acceptance: ≤ 2).
The coverage share is the fraction of vertices whose lifted velocity is nonzero.

    OTSIL_DATA_DIR=/work/shared/meshes python benchmarks/bench_cone.py
"""

from __future__ import annotations

import argparse
import os
import time
from types import SimpleNamespace

import numpy as np

os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")

from _results import write_section  # noqa: E402

from otsil import Camera, data  # noqa: E402
from otsil.estimator import Target  # noqa: E402
from otsil.mesh import normalize  # noqa: E402
from otsil.strategies import Pixels  # noqa: E402

FOOTPRINTS = ("centre", "cone")


def one(strategy: Pixels, mesh, camera, seed: int = 0):
    """CPU seconds of sample + lift, and the share of vertices with a nonzero velocity."""
    c0 = time.process_time()
    samples = strategy.sample(mesh, camera)
    g = np.random.default_rng(seed).normal(size=(samples.n, 2))
    result = SimpleNamespace(gradient=g, plan=None)  # all lift_velocity reads
    vel, _ = strategy.lift_velocity(mesh, samples, Target(np.zeros((1, 2)), np.ones(1)), result)
    cpu = time.process_time() - c0
    return cpu, float(np.mean(np.linalg.norm(vel, axis=1) > 0)), samples.n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="armadillo")
    ap.add_argument("--res", default="128,256,512")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    mesh = normalize(data.load(args.mesh))
    camera = Camera.default(1024)
    rows = []
    for res in (int(r) for r in args.res.split(",")):
        strategies = {
            f: Pixels(p=1, average="all", resolution=res, footprint=f) for f in FOOTPRINTS
        }
        times = {f: [] for f in FOOTPRINTS}
        share = {}
        for _ in range(args.repeats):  # interleaved: both see the same load
            for f in FOOTPRINTS:
                cpu, share[f], n = one(strategies[f], mesh, camera)
                times[f].append(cpu)
        med = {f: float(np.median(times[f])) for f in FOOTPRINTS}
        rows.append((res, n, med, share))
        print(res, n, med, share, flush=True)
    out = [
        "## Pixel lift: cone against centre (`bench_cone`)",
        "",
        f"{args.mesh}, normalised, front view of `Camera.default(1024)`, rendered at each "
        "resolution; `Pixels(p=1, average='all', footprint=...)`. CPU seconds of `sample` + "
        f"one `lift_velocity` (median of {args.repeats}, the two footprints interleaved in one "
        "process on a shared machine); coverage: share of vertices with a nonzero velocity "
        "for a random per-pixel gradient. Acceptance: cone ≤ 2× centre. The cone touches "
        "every face and backprojects at every vertex (work ∝ F + V); the centre touches only "
        "the fragments under pixel centres, few at a coarse render of a dense mesh (about "
        "2.2 per pixel), so the ratio grows as the render coarsens. The cone's overlaps, "
        "pooling and backprojection are compiled loops (`otsil/_raster_loops.py`: no sparse "
        "matrix is built); with the pooling as a sparse matrix and a numpy einsum per "
        "vertex, the ratio was 2.95 at 128², 1.99 at 256², 1.21 at 512² (this script, "
        "2026-12-17, before the change). "
        f"Load average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end.",
        "",
        "| render | pixels | centre CPU s | cone CPU s | cone / centre | coverage centre "
        "| coverage cone |",
        "|---|---|---|---|---|---|---|",
    ]
    for res, n, med, share in rows:
        out.append(
            f"| {res}² | {n} | {med['centre']:.3f} | {med['cone']:.3f} | "
            f"{med['cone'] / med['centre']:.2f} | {share['centre']:.1%} | {share['cone']:.1%} |"
        )
    write_section("bench_cone", "\n".join(out))


if __name__ == "__main__":
    main()
