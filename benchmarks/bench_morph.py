"""Whole-iteration speed of the morph loop, per stage (issue 6).

Armadillo → Suzanne at 1024² for each strategy (median seconds per stage over
iterations 2..N), and the demo-sized problem (puppet → blob at 512², 100
iterations) end to end. The ratio column compares an iteration with one
1024² rasterization of Armadillo measured in the same run; the floor under
the evaluation stage is one `rasterize_mask` (the morph's IoU), also timed.

    OTSIL_DATA_DIR=../shared/meshes python benchmarks/bench_morph.py [--iters 10] [--rounds 2]

``--rounds 2`` runs every strategy twice, the second round in the reverse order,
and takes the medians over both (the load of a shared machine drifts over a run).

``--ab '{"inner_stall": 0.2}' --strategies centroids`` runs the loop with and
without those transport options in one process, interleaved, and prints
CPU seconds per iteration and IoUs (nothing is written).

``--replay '{"prepare_final": true, "omega": 1.6}'`` runs the loop once with the
current options, keeps the mesh at a few iterations, and solves each of those
iterations' transport problems with and without the given options (the
target's pyramid warm, as in the loop), interleaved: CPU seconds, and the
cost difference against each solve's ``cost_error_bound`` (written to
RESULTS.md, section ``bench_morph_replay``).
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


def replay_rows(iters: int, options: dict, strategies: list[str], rounds: int = 3) -> None:
    """The loop's own transport problems solved with and without ``options`` (same process).

    Armadillo → Suzanne at 1024², no remeshing: the mesh after iterations
    1, 5, 10, 25, 50, … up to ``iters``, its samples against the target, solved
    ``rounds`` times each way (A: the current defaults, B: with ``options``),
    interleaved; the median CPU seconds of each, and each solve's cost and
    ``cost_error_bound``.
    """
    from otsil.estimator import Target
    from otsil.ot import transport

    marks = [k for k in (1, 5, 10, 25, 50, 100, 200) if k <= iters]
    body = [
        "## The loop's transport problems, replayed (issue 21)",
        "",
        f"Armadillo → Suzanne at 1024², no remeshing: the mesh after iterations {marks} of "
        f"one run, each iteration's samples against the target solved {rounds} times with "
        f"the current defaults (A) and with `{json.dumps(options)}` (B), interleaved in one "
        "process, the target's pyramid warm as in the loop; median CPU seconds "
        "(`time.process_time`). *bound*: A's `cost_error_bound` (an upper bound on "
        "cost − W2²; B's in brackets; 0 where the cost lies below the dual value, which the "
        "target marginal's error allows). *within*: |A − B| at most the larger bound or the "
        "marginal tolerance's share of the cost (`tol` · cost, tol = 1e-2: a heuristic "
        "allowance, not a bound).",
        "",
        "| strategy | iteration | samples | CPU s A | CPU s B | A / B | cost A | cost B "
        "| cost A − B | bound A (B) | within |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for strategy in strategies:
        meshes = {}

        def keep(rec, mesh, meshes=meshes):
            if rec.iteration in marks:
                meshes[rec.iteration] = mesh

        r = otsil.morph("armadillo", "suzanne", strategy=strategy, iterations=iters, save=None,
                        refine=None, callback=keep)  # fmt: skip
        est = otsil.make_strategy(strategy)
        target = Target.from_mask(r.target)
        tot = {"A": [], "B": []}
        for k in sorted(meshes):
            smp = est.sample(meshes[k], r.camera)
            solver, opts = est.transport_setup("auto", smp, target)
            args = (smp.positions, smp.masses, target.points, target.masses)
            warm = transport(*args, p=smp.p, solver=solver, return_plan=False, **opts).state
            runs = {"A": [], "B": []}
            for rnd in range(rounds):
                for name in ("A", "B") if rnd % 2 == 0 else ("B", "A"):
                    kw = {**opts, "error_bound": True, **(options if name == "B" else {})}
                    c0 = time.process_time()
                    res = transport(*args, p=smp.p, solver=solver, warm_start=warm,
                                    return_plan=False, **kw)  # fmt: skip
                    runs[name].append((time.process_time() - c0, res))
            (ca, ra), (cb, rb) = ((float(np.median([t for t, _ in runs[n]])), runs[n][0][1])
                                  for n in ("A", "B"))  # fmt: skip
            tot["A"].append(ca)
            tot["B"].append(cb)
            diff = ra.cost - rb.cost
            ok = abs(diff) <= max(ra.cost_error_bound, rb.cost_error_bound, 1e-2 * ra.cost)
            body.append(
                f"| {strategy} | {k} | {smp.n} | {ca:.3f} | {cb:.3f} | {ca / cb:.2f} | "
                f"{ra.cost:.2f} | {rb.cost:.2f} | {diff:+.3f} | {ra.cost_error_bound:.2f} "
                f"({rb.cost_error_bound:.2f}) | {'yes' if ok else 'no'} |"
            )
            print(body[-1], flush=True)
        body.append(
            f"| {strategy} | all | | {sum(tot['A']):.3f} | {sum(tot['B']):.3f} | "
            f"{sum(tot['A']) / sum(tot['B']):.2f} | | | | | |"
        )
    body += ["", f"Load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores."]
    write_section("bench_morph_replay", "\n".join(body))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--default", action="store_true", help="only the default's rows at 512²")
    ap.add_argument("--ab", type=json.loads, help="JSON transport options to A/B against none")
    ap.add_argument("--replay", type=json.loads, help="JSON transport options to replay against")
    ap.add_argument("--strategies", default="vertices,centroids,pixels,diffrast")
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    if args.default:
        default_rows(args.iters)
        return
    if args.replay is not None:
        replay_rows(args.iters, args.replay, args.strategies.split(","), max(args.rounds, 3))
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
    load0 = os.getloadavg()[0]
    runs: dict[str, list] = {s: [] for s in TARGETS}
    for rnd in range(args.rounds):  # alternate the order: the machine's load drifts
        for strategy in list(TARGETS) if rnd % 2 == 0 else list(TARGETS)[::-1]:
            ticks: list[float] = []

            def tick(rec, mesh, ticks=ticks):
                ticks.append(time.process_time())

            r = otsil.morph("armadillo", "suzanne", strategy=strategy, iterations=args.iters,
                            save=None, callback=tick)  # fmt: skip
            runs[strategy].append((r, np.diff(ticks)[1:]))  # iterations 2..N, as the stages
            print(strategy, rnd, round(float(np.median(runs[strategy][-1][1])), 3), flush=True)
    rows = []
    for strategy, target in TARGETS.items():
        hist = [h for r, _ in runs[strategy] for h in r.history[2:]]
        per = {k: float(np.median([h.seconds.get(k, 0.0) for h in hist])) for k in STAGES}
        cpu = float(np.median(np.concatenate([d for _, d in runs[strategy]])))
        score = runs[strategy][0][0].history[-1].iou
        rows.append((strategy, per, sum(per.values()), target, score, cpu))
        print(strategy, {k: round(v, 3) for k, v in per.items()}, round(cpu, 3))
    base_cpu = {row[0]: row[5] for row in rows}["diffrast"]
    t = time.perf_counter()
    demo = otsil.morph("puppet", "blob", iterations=100, resolution=512, save=None)
    demo_s = time.perf_counter() - t
    body = [
        "## Morph loop, seconds per iteration (issue 6)",
        "",
        f"Armadillo (99,976 faces) → Suzanne, 1024², default integrator, median over "
        f"iterations 2–{args.iters} of {args.rounds} run(s) per strategy (rounds in alternating "
        f"order); *CPU s/it*: the median CPU seconds (`time.process_time`) "
        f"between iterations 2–{args.iters}, and its ratio to diffrast's in this run (issue 21's "
        f"acceptance: vertices and centroids ≤ 1.0, pixels ≤ 1.2). "
        f"One 1024² rasterization of Armadillo in this run: "
        f"{raster * 1e3:.0f} ms; its mask alone (`rasterize_mask`, what *evaluate* runs): "
        f"{mask_s * 1e3:.0f} ms.",
        "",
        "| strategy | " + " | ".join(STAGES) + " | total | target | total / raster | IoU "
        "| CPU s/it | CPU / diffrast |",
        "|---|" + "---|" * (len(STAGES) + 6),
    ]
    for strategy, per, total, target, score, cpu in rows:
        cells = " | ".join(f"{per[k]:.3f}" for k in STAGES)
        tgt = f"≤ {target}" if target else "–"
        body.append(
            f"| {strategy} | {cells} | {total:.3f} | {tgt} | {total / raster:.1f} | {score:.3f} "
            f"| {cpu:.3f} | {cpu / base_cpu:.2f} |"
        )
    body += [
        "",
        f"Demo-sized problem (puppet → blob, 512², the default, 100 iterations): {demo_s:.1f} s "
        f"end to end (target ≤ 60 s), final IoU {demo.history[-1].iou:.3f}.",
        "",
        f"Stage times are wall clock (the morph's own record): with other processes on the "
        f"machine they run long. Load average {load0:.2f} at the start of the run and "
        f"{os.getloadavg()[0]:.2f} at the end, on {os.cpu_count()} cores.",
    ]
    write_section("bench_morph", "\n".join(body))


if __name__ == "__main__":
    main()
