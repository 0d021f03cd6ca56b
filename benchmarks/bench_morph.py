"""Whole-iteration speed of the morph loop, per stage (issue 6).

Armadillo → Suzanne at 1024² for each strategy (median seconds per stage over
iterations 2..N), and the demo-sized problem (puppet → blob at 512², 100
iterations) end to end. The ratio column compares an iteration with one
1024² rasterization of Armadillo measured in the same run; the floor under
the evaluation stage is one `rasterize_mask` (the morph's IoU), also timed.

    OTSIL_DATA_DIR=../shared/meshes python benchmarks/bench_morph.py [--iters 10]

``--ab '{"inner_stall": 0.2}' --strategies centroids`` runs the loop with and
without those transport options in one process, interleaved, and prints
CPU seconds per iteration and IoUs (nothing is written).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).resolve().parent)]

from _results import write_section  # noqa: E402

import otsil  # noqa: E402
from otsil.morph import STAGES  # noqa: E402
from otsil.raster import mask_topology, rasterize_mask  # noqa: E402

#: "pixels" is otsil's W2 pixel strategy; "pixels-w1", the paper's W1, has no target of its own
TARGETS = {"vertices": 0.5, "centroids": 0.5, "pixels": 1.0, "pixels-w1": None, "diffrast": None}


def default_rows(iters: int) -> None:
    """The default (hybrid strategy with remeshing) at 512², CPU seconds per iteration.

    Averaged over the whole run, the remeshing steps included, against the old
    default (centroids, no remeshing) on the same problems in the same run.
    """
    problems = [("sphere", "star"), ("sphere", "quadruped"), ("puppet", "blob")]
    body = [
        "## The default at 512², CPU seconds per iteration (issue 17)",
        "",
        f"{iters} iterations, mean CPU seconds (`time.process_time`) per iteration over the "
        "whole run, remeshing included; the old default (centroids, no remeshing) on the same "
        "problems in the same run. Target: ≤ 0.5 s.",
        "",
        "| source → target | default CPU s/it | vertices at the end | IoU | centroids CPU s/it "
        "| IoU | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for source, target in problems:
        out = []
        for strategy in ("hybrid", "centroids"):
            c0 = time.process_time()
            r = otsil.morph(source, target, strategy=strategy, iterations=iters, resolution=512,
                            save=None)  # fmt: skip
            out.append(((time.process_time() - c0) / iters, r.mesh.n_vertices, r.iou[-1]))
            print(source, target, strategy, out[-1], flush=True)
        (a, n, ia), (b, _, ib) = out
        body.append(
            f"| {source} → {target} | {a:.3f} | {n} | {ia:.3f} | {b:.3f} | {ib:.3f} | {a / b:.2f} |"
        )
    body += ["", f"Load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores."]
    write_section("bench_morph_default", "\n".join(body))


def ab_rows(iters: int, options: dict, strategies: list[str], rounds: int = 1) -> None:
    """The loop with and without extra transport ``options``, interleaved in this process.

    Armadillo → Suzanne at 1024², every strategy's options at their defaults
    otherwise, no remeshing; CPU seconds (``time.process_time``) per iteration
    over the whole run and the median wall transport stage, and the IoU at
    iterations 10, 25, 50 (and ``iters``). Printed, not written to RESULTS.md.
    """
    marks = [k for k in (10, 25, 50, 100, 200) if k <= iters]
    for rnd in range(rounds):
        for strategy in strategies:
            out = {}
            for name in ("A", "B") if rnd % 2 == 0 else ("B", "A"):
                extra = options if name == "B" else {}
                c0 = time.process_time()
                r = otsil.morph("armadillo", "suzanne", strategy=strategy, iterations=iters,
                                save=None, refine=None, transport_options=extra)  # fmt: skip
                cpu = (time.process_time() - c0) / iters
                tr = float(np.median([h.seconds["transport"] for h in r.history[2:]]))
                out[name] = (cpu, tr, [round(float(r.iou[k]), 4) for k in marks])
            (ca, ta, ia), (cb, tb, ib) = out["A"], out["B"]
            print(json.dumps({"strategy": strategy, "options": options, "marks": marks,
                              "cpu_A": ca, "cpu_B": cb, "ratio": cb / ca, "transport_A": ta,
                              "transport_B": tb, "iou_A": ia, "iou_B": ib,
                              "load": os.getloadavg()[0]}), flush=True)  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--default", action="store_true", help="only the default's rows at 512²")
    ap.add_argument("--ab", type=json.loads, help="JSON transport options to A/B against none")
    ap.add_argument("--strategies", default="vertices,centroids,pixels,diffrast")
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    if args.default:
        default_rows(args.iters)
        return
    if args.ab is not None:
        ab_rows(args.iters, args.ab, args.strategies.split(","), args.rounds)
        return
    mesh = otsil.normalize(otsil.data.load("armadillo"))
    cam = otsil.Camera.default(1024)
    t = time.perf_counter()
    for _ in range(3):
        otsil.rasterize(mesh, cam)
    raster = (time.perf_counter() - t) / 3
    topology = mask_topology(mesh.faces)
    t = time.perf_counter()
    for _ in range(3):
        rasterize_mask(mesh, cam, topology=topology)
    mask_s = (time.perf_counter() - t) / 3
    rows = []
    for strategy, target in TARGETS.items():
        r = otsil.morph("armadillo", "suzanne", strategy=strategy, iterations=args.iters, save=None)
        per = {k: float(np.median([h.seconds.get(k, 0.0) for h in r.history[2:]])) for k in STAGES}
        total = sum(per.values())
        rows.append((strategy, per, total, target, r.history[-1].iou))
        print(strategy, {k: round(v, 3) for k, v in per.items()}, round(total, 3))
    t = time.perf_counter()
    demo = otsil.morph("puppet", "blob", iterations=100, resolution=512, save=None)
    demo_s = time.perf_counter() - t
    body = [
        "## Morph loop, seconds per iteration (issue 6)",
        "",
        f"Armadillo (99,976 faces) → Suzanne, 1024², default integrator, median over "
        f"iterations 2–{args.iters}. One 1024² rasterization of Armadillo in this run: "
        f"{raster * 1e3:.0f} ms; its mask alone (`rasterize_mask`, what *evaluate* runs): "
        f"{mask_s * 1e3:.0f} ms.",
        "",
        "| strategy | " + " | ".join(STAGES) + " | total | target | total / raster | IoU |",
        "|---|" + "---|" * (len(STAGES) + 4),
    ]
    for strategy, per, total, target, score in rows:
        cells = " | ".join(f"{per[k]:.3f}" for k in STAGES)
        tgt = f"≤ {target}" if target else "–"
        body.append(
            f"| {strategy} | {cells} | {total:.3f} | {tgt} | {total / raster:.1f} | {score:.3f} |"
        )
    body += [
        "",
        f"Demo-sized problem (puppet → blob, 512², the default, 100 iterations): {demo_s:.1f} s "
        f"end to end (target ≤ 60 s), final IoU {demo.history[-1].iou:.3f}.",
        "",
        f"Stage times are wall clock (the morph's own record): with other processes on the "
        f"machine they run long. Load average at the end of the run: {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} cores.",
    ]
    write_section("bench_morph", "\n".join(body))


if __name__ == "__main__":
    main()
