"""Benchmark otsil's fast OT solver against POT on image-space problems.

Every (problem, solver) pair runs in its own subprocess so that peak memory
(``ru_maxrss``) is that run's alone. Reference per problem: POT's exact
``ot.emd`` on the full sets where it is affordable (≤ ~10k a side), else the
multiscale solver itself at a 4× smaller ε and 10× tighter tolerance (the
"converged finest solution"). Gradients of pixel problems are compared after
splatting both fields on the pixel grid and blurring with a 1.5 px Gaussian
(exact plans are not unique there); cost errors are relative.

Run: ``python benchmarks/bench_transport.py [--quick]``. GeomLoss, which
needs torch, runs from its own virtualenv in ``bench_geomloss.py`` on these
same problems and references.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import _common  # noqa: E402
from _common import smoothed  # noqa: E402

RES_DIR = Path("/tmp/otsil_bench_transport")


def star_mask(res, cx, cy, r, k=5, amp=0.25):
    yy, xx = np.mgrid[:res, :res] + 0.5
    dx, dy = xx - cx * res, yy - cy * res
    th = np.arctan2(dy, dx)
    return np.hypot(dx, dy) < r * res * (1 + amp * np.cos(k * th))


def ellipse_mask(res, cx, cy, rx, ry):
    yy, xx = np.mgrid[:res, :res] + 0.5
    return ((xx - cx * res) / (rx * res)) ** 2 + ((yy - cy * res) / (ry * res)) ** 2 < 1


def pixels(mask):
    i, j = np.nonzero(mask)
    return np.column_stack([j + 0.5, i + 0.5]).astype(float)


def points_in(mask, n, rng):
    p = pixels(mask)
    return p[rng.integers(0, len(p), n)] + rng.uniform(-0.5, 0.5, (n, 2))


def problem(name):
    """(x, y, res, p, description) of a named benchmark problem (deterministic)."""
    rng = np.random.default_rng(0)
    if name == "pts10k_px_overlap":
        res = 256
        y = pixels(star_mask(res, 0.5, 0.5, 0.22))
        x = points_in(ellipse_mask(res, 0.45, 0.55, 0.27, 0.17), 10000, rng)
        return x, y, res, 2, "10k points (ellipse) → star pixels, overlapping"
    if name == "pts5k_px_disjoint":
        res = 512
        y = pixels(star_mask(res, 0.75, 0.7, 0.08))
        x = points_in(ellipse_mask(res, 0.2, 0.25, 0.1, 0.06), 5000, rng)
        return x, y, res, 2, "5k points → pixels, disjoint (≈ 330 px apart)"
    if name.startswith("pts50k_px1024"):
        res = 1024
        y = pixels(star_mask(res, 0.5, 0.5, 0.26, amp=0.2))
        x = points_in(ellipse_mask(res, 0.45, 0.55, 0.3, 0.2), 50000, rng)
        return x, y, res, 2, "50k points → 1024² star mask"
    if name.startswith("px_px_"):
        res = int(name.split("_")[2])
        p = 1 if name.endswith("p1") else 2
        y = pixels(star_mask(res, 0.52, 0.5, 0.3, amp=0.15))
        x = pixels(ellipse_mask(res, 0.45, 0.52, 0.33, 0.25))
        return x, y, res, p, f"pixels → pixels at {res}², p = {p}"
    raise ValueError(name)


PROBLEMS = [
    "pts10k_px_overlap",
    "pts5k_px_disjoint",
    "pts50k_px1024",
    "pts50k_px1024_warm",
    "px_px_256",
    "px_px_512",
    "px_px_1024",
]
# p = 1 at 512² (``"px_px_512_p1"``) is left out by default: it is served by ``otsil.ot.w1``;
# pass it with --problems to time the multiscale Sinkhorn at p = 1.

#: Iterations whose transport time the loop row takes the median of.
LOOP_ITERATIONS = (5, 30)


def moved(x, y):
    """The warm-start problem's source: 1 px towards the target centroid plus 0.2 px noise."""
    d = y.mean(0) - x
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return x + d + np.random.default_rng(1).normal(0, 0.2, x.shape)


def _gradient_exact(x, y, plan, p):
    a = plan.sum(1)
    if p == 2:
        return 2 * (a[:, None] * x - plan @ y)
    from otsil.ot import plan_gradient

    return plan_gradient(x, y, plan, p)[0]


def run_loop():
    """Armadillo → Suzanne, centroids, 1024²: per-iteration transport seconds (subprocess)."""
    import resource

    import otsil

    lo, hi = LOOP_ITERATIONS
    r = otsil.morph("armadillo", "suzanne", strategy="centroids", iterations=hi, resolution=1024)
    secs = [h.seconds.get("transport", 0.0) for h in r.history if lo <= h.iteration <= hi]
    return dict(
        seconds=float(np.median(secs)),
        iou=[round(float(h.iou), 4) for h in r.history],
        n=int(r.history[-1].n_samples),
        m=int(r.history[-1].n_targets),
        peak_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    )


def run_one(name, solver):
    """Solve one problem with one solver; returns a dict (run inside a subprocess)."""
    import resource

    if name == "loop":
        return run_loop()

    x, y, res, p, _ = problem(name)
    a = np.full(len(x), 1 / len(x))
    b = np.full(len(y), 1 / len(y))
    out = {}
    if solver.startswith("auto") or solver == "reference_finest":
        from otsil.ot import solve_multiscale

        kw = {
            "auto": {},
            "auto_source_cell": dict(source_cell=2.0),
            "auto_relative_blur": dict(relative_blur=0.05),
            "auto_loop": dict(source_cell=2.0, relative_blur=0.05),
            "reference_finest": dict(blur=0.5, tol=1e-3, max_iter=3000, relative_blur=0.0),
        }[solver]
        if p == 1:
            kw.setdefault("blur", 0.25)
        # load the compiled loops first (a one-time cost per process, timed separately)
        c0 = time.process_time()
        solve_multiscale(x[:200], None, y[:200], None, p)
        out["load_cpu"] = time.process_time() - c0
        if name.endswith("_warm"):
            r0 = solve_multiscale(x, a, y, b, p, return_plan=False, **kw)
            x = moved(x, y)
            c0 = time.process_time()
            r = solve_multiscale(x, a, y, b, p, warm_start=r0.state, return_plan=False, **kw)
        else:
            c0 = time.process_time()
            r = solve_multiscale(x, a, y, b, p, return_plan=False, **kw)
        out.update(
            cpu=time.process_time() - c0,
            seconds=r.seconds,
            cost=r.cost,
            grad=r.gradient.tolist(),
            error=r.error,
            iterations=r.iterations,
        )
    elif solver == "emd":
        import ot

        t = time.perf_counter()
        m = ot.dist(x, y, metric="sqeuclidean" if p == 2 else "euclidean")
        plan = ot.emd(a, b, m, numItermax=10**9)
        out = dict(seconds=time.perf_counter() - t, cost=float((plan * m).sum()))
        out["grad"] = _gradient_exact(x, y, plan, p).tolist()
    elif solver == "pot_sinkhorn":
        import warnings

        import ot

        t = time.perf_counter()
        m = ot.dist(x, y, metric="sqeuclidean" if p == 2 else "euclidean")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plan = ot.sinkhorn(a, b, m, reg=1.0, method="sinkhorn_log", numItermax=2000)
        out = dict(seconds=time.perf_counter() - t, cost=float((plan * m).sum()))
        out["grad"] = _gradient_exact(x, y, plan, p).tolist()
    out["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def subprocess_run(name, solver, timeout):
    return _common.subprocess_run(__file__, RES_DIR, name, solver, timeout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--one", nargs=3)
    ap.add_argument("--quick", action="store_true", help="skip the exact reference beyond 3k")
    ap.add_argument("--problems", nargs="*", default=PROBLEMS)
    ap.add_argument("--no-loop", action="store_true", help="skip the deformation-loop row")
    args = ap.parse_args()
    if args.one:
        name, solver, path = args.one
        Path(path).write_text(json.dumps(run_one(name, solver)))
        return
    rows = []
    for name in args.problems:
        x, y, res, p, desc = problem(name)
        exact_ok = len(x) * len(y) <= (10500**2 if not args.quick else 3000**2)
        ref_solver = "emd" if exact_ok else "reference_finest"
        ref = subprocess_run(name, ref_solver, 900)
        solvers = ["auto", "auto_relative_blur", "auto_source_cell", "auto_loop"]
        if len(x) * len(y) <= 10500**2:
            solvers.append("pot_sinkhorn")
        for solver in solvers:
            r = subprocess_run(name, solver, 300 if solver.startswith("auto") else 120)
            row = dict(
                problem=desc + (" (warm)" if name.endswith("_warm") else ""),
                n=len(x),
                m=len(y),
                solver=solver,
                ref=ref_solver,
            )
            if "skipped" in r or "skipped" in ref:
                row["note"] = r.get("skipped") or "reference: " + ref.get("skipped")
            else:
                g, gr = np.asarray(r["grad"]), np.asarray(ref["grad"])
                xx = x if not name.endswith("_warm") else None
                if xx is None:  # warm problem moved the source: compare raw gradients
                    cos = float((g * gr).sum() / np.linalg.norm(g) / np.linalg.norm(gr))
                else:
                    u, v = smoothed(xx, g, res), smoothed(xx, gr, res)
                    cos = float(u @ v / np.linalg.norm(u) / np.linalg.norm(v))
                row.update(
                    cpu=r.get("cpu", float("nan")),
                    seconds=r["seconds"],
                    peak_mib=r["peak_mib"],
                    cost_rel=r["cost"] / ref["cost"] - 1,
                    cos=cos,
                    ref_seconds=ref["seconds"],
                    load_cpu=r.get("load_cpu", float("nan")),
                )
            rows.append(row)
            print(row, flush=True)
    lines = [
        "Multiscale OT (`otsil.ot.multiscale.solve_multiscale`, the `auto` solver) vs POT, p as "
        "stated, positions in pixels. Reference: `emd` = POT exact on the full "
        "sets; `reference_finest` = the multiscale solver at blur 0.5 px, tol 1e-3. `cos` is "
        "the gradient cosine after a 1.5 px Gaussian on the pixel grid (raw for the warm row, "
        "whose reference is computed at the moved source). Peak memory is the subprocess's "
        "ru_maxrss (includes the interpreter and, for POT, the dense cost matrix). *CPU s* is the "
        "solver process's CPU time (otsil rows only): the machine is shared, so wall time "
        "includes waiting for a core. otsil rows return cost and gradient, not the plan "
        "(`return_plan=False`, as the deformation loop does; an entropic plan at a few pixels' "
        "blur on 3·10⁵ points has 10⁷–10⁸ entries). otsil rows are timed after one small solve "
        "in the same process that loads the numba-compiled loops from their cache (a one-time "
        "cost per process, given below the table). GeomLoss is compared in its own section "
        "(`bench_geomloss`). `auto_relative_blur` = `auto` with "
        "`relative_blur=0.05` (the blur stops at 5% of the current W2). `auto_source_cell` = "
        "`auto` with `source_cell=2` (the "
        "source kept on 2 px cells at the final blur, each point moving with its "
        "cell). `auto_loop` = both (`source_cell=2, relative_blur=0.05`): the settings the "
        "Vertices and Centroids strategies pass to the auto solver in the loop.",
        "",
        "| problem | N | M | solver | seconds (wall) | CPU s | peak MiB | cost rel. err | grad cos "
        "| ref | ref seconds |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "note" in r:
            lines.append(
                f"| {r['problem']} | {r['n']} | {r['m']} | {r['solver']} | "
                f"skipped: {r['note']} | | | | | {r['ref']} | |"
            )
        else:
            lines.append(
                f"| {r['problem']} | {r['n']} | {r['m']} | {r['solver']} | {r['seconds']:.3f} | "
                f"{r['cpu']:.3f} | {r['peak_mib']:.0f} | {r['cost_rel']:+.2%} | {r['cos']:.4f} | "
                f"{r['ref']} | {r['ref_seconds']:.2f} |"
            )
    loads = [r["load_cpu"] for r in rows if np.isfinite(r.get("load_cpu", np.nan))]
    if loads:
        lines += [
            "",
            f"Loading the compiled loops (first solve in a process, from numba's cache): median "
            f"{np.median(loads):.2f} CPU s over the otsil rows.",
        ]
    loop_line = _loop_row(args)
    if loop_line:
        lines += ["", loop_line]
    from _results import write_section

    write_section("bench_transport", "\n".join(lines))


def _loop_row(args):
    """The deformation-loop row (needs the benchmark meshes in OTSIL_DATA_DIR)."""
    import os

    if args.no_loop:
        return ""
    lo, hi = LOOP_ITERATIONS
    head = (
        f"**Loop** (Armadillo → Suzanne, `strategy='centroids'`, 1024², default options, "
        f"warm starts from the previous iteration): median transport seconds over "
        f"iterations {lo}–{hi}"
    )
    if not os.environ.get("OTSIL_DATA_DIR"):
        return head + ": skipped (OTSIL_DATA_DIR not set)."
    r = subprocess_run("loop", "loop", 1800)
    if "skipped" in r:
        return head + f": skipped ({r['skipped']})."
    print(r, flush=True)
    iou = r["iou"]
    marks = ", ".join(f"{k}: {iou[k]:.3f}" for k in (5, 10, 20, 30) if k < len(iou))
    return (
        head + f": **{r['seconds']:.2f} s** ({r['n']} samples vs {r['m']} target pixels, "
        f"target ≤ 0.25 s); IoU by iteration {marks}; peak {r['peak_mib']:.0f} MiB."
    )


if __name__ == "__main__":
    main()
