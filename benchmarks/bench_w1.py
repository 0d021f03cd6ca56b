"""Benchmark otsil's W1 (p = 1) path against POT's exact ``ot.emd`` (issue 3, p = 1 acceptance).

Problems (deterministic):

- ``px512_overlap`` / ``px512_disjoint``: pixels → pixels at 512² (≈ 7·10⁴ a side), an
  ellipse against a star, overlapping or far apart;
- ``px512_touching``: two ellipses at 512² whose masks meet along one pixel column
  (no shared pixel);
- ``strategy256_iouXX``: the pixel strategy's case — source = a silhouette's pixel
  centres at 256², mapped to the target's 1024² pixel units, target =
  ``coarsen_mask(mask_1024, 4)``, at several IoU;
- ``px128_overlap``: small enough for ``ot.emd`` on the full sets;
- ``px512_wide_iouXX``: a disc against a wide ellipse (400 × 140 px, cut by
  the frame) at 512², at IoU 0.47 / 0.24 / 0.06: a round source meeting a
  non-square target, barely overlapping at the last;
- ``frame640x400``: a non-square frame (640 × 400), disc against a wide
  ellipse at IoU 0.43;
- ``sphere_<target>_<res>``: the pixel strategy's own problem (``PixelsW1``'s
  samples and prepared target): a sphere rendered at ``res`` against a hard
  target of :mod:`otsil.targets` at 512 px (``hand`` is 512 × 538, ``comb``
  512 × 384), the mask pooled to the rendering's grid (non-uniform masses on
  its boundary cells) when the rendering is coarser. These are the cases that
  took seconds to minutes per call before the one-pass-per-cell-size schedule.

Each (problem, solver) runs in its own subprocess so that peak memory (``ru_maxrss``)
is that run's alone. Solvers: ``w1`` = ``otsil.transport(p=1, solver="auto")``;
``emd`` = POT ``ot.emd`` on the full dense problem (only where it fits);
``reference`` = ``otsil.ot.w1.transport_w1`` with no coarse nodes (``kappa=inf``) and
full pricing of every pair at every level: the sparse network simplex's solution is
then certified optimal (all N·M reduced costs ≥ −1e-9·diameter), i.e. exact W1.
Cost errors are relative to the reference; gradients are compared after splatting
both fields on the source pixel grid and blurring with a 1.5 px Gaussian (W1
plans are massively non-unique where shapes overlap).

Run: ``python benchmarks/bench_w1.py [--quick] [--reuse-reference] [--before DIR]``
(``--quick`` skips the references at 512² and of the larger sphere problems, which
take minutes; ``--reuse-reference`` takes them from an earlier run's files;
``--before`` also times otsil imported from an older tree, e.g. a ``git archive``).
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

RES_DIR = Path("/tmp/otsil_bench_w1")


def star_mask(res, cx, cy, r, k=5, amp=0.25):
    yy, xx = np.mgrid[:res, :res] + 0.5
    dx, dy = xx - cx * res, yy - cy * res
    return np.hypot(dx, dy) < r * res * (1 + amp * np.cos(k * np.arctan2(dy, dx)))


def ellipse_mask(res, cx, cy, rx, ry):
    yy, xx = np.mgrid[:res, :res] + 0.5
    return ((xx - cx * res) / (rx * res)) ** 2 + ((yy - cy * res) / (ry * res)) ** 2 < 1


def ellipse_px(h, w, cx, cy, rx, ry):
    """An ellipse in an h × w frame, centre and radii in pixels."""
    yy, xx = np.mgrid[:h, :w] + 0.5
    return ((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2 < 1


def pixels(mask, scale=1.0):
    i, j = np.nonzero(mask)
    return np.column_stack([j + 0.5, i + 0.5]).astype(float) * scale


# strategy problems: source silhouette at 256² = a star shifted by `shift` (unit square)
STRATEGY = {"strategy256_iou90": 0.01, "strategy256_iou60": 0.08, "strategy256_iou30": 0.16}


def strategy_problem(name):
    """The pixel strategy's transport problem: sphere samples against a hard target."""
    from otsil import Camera, shapes
    from otsil.metrics import iou
    from otsil.raster import rasterize_mask
    from otsil.strategies import PixelsW1
    from otsil.targets import target_mask

    _, target, res = name.split("_")
    mask = target_mask(target, 512)
    camera = Camera.default((mask.shape[1], mask.shape[0]))
    strategy = PixelsW1(resolution=int(res))
    mesh = shapes.sphere(4)
    t = strategy.prepare_target(mask, camera)
    s = strategy.sample(mesh, camera)
    render = strategy._render_camera(camera)
    overlap = iou(rasterize_mask(mesh, camera), mask)
    scale = camera.width / render.width
    desc = (
        f"pixel strategy, sphere at {render.width}×{render.height} vs {target} "
        f"{camera.width}×{camera.height}, IoU {overlap:.2f}"
    )
    return s.positions, s.masses, t.points, t.masses, max(render.resolution), scale, desc


def problem(name):
    """(x, a, y, b, grid_res, grid_scale, description)."""
    from otsil.distribution import coarsen_mask

    if name.startswith("sphere_"):
        return strategy_problem(name)

    if name.startswith("px512_wide") or name == "frame640x400":
        h, w = (400, 640) if name == "frame640x400" else (512, 512)
        dx = {"iou47": 60, "iou24": 150, "iou06": 250, "frame640x400": 80}[name.split("_")[-1]]
        x = pixels(ellipse_px(h, w, 200, h / 2, 110, 110))
        y = pixels(ellipse_px(h, w, 200 + dx, h / 2, 200, 70))
        return x, None, y, None, max(h, w), 1.0, f"pixels → pixels {w}×{h}, {name}"
    if name == "px512_touching":  # two ellipses whose masks meet along one column
        x = pixels(ellipse_mask(512, 0.3, 0.5, 0.2, 0.25))
        y = pixels(ellipse_mask(512, 0.7, 0.5, 0.2, 0.15))
        return x, None, y, None, 512, 1.0, "pixels → pixels 512², touching"
    if name.startswith("px"):
        res = int(name[2:5])
        disjoint = name.endswith("disjoint")
        if disjoint:
            y = pixels(star_mask(res, 0.75, 0.7, 0.16, amp=0.15))
            x = pixels(ellipse_mask(res, 0.25, 0.3, 0.18, 0.13))
        else:
            y = pixels(star_mask(res, 0.52, 0.5, 0.3, amp=0.15))
            x = pixels(ellipse_mask(res, 0.45, 0.52, 0.33, 0.25))
        desc = f"pixels → pixels {res}², {'disjoint' if disjoint else 'overlapping'}"
        return x, None, y, None, res, 1.0, desc
    s = STRATEGY[name]
    target = star_mask(1024, 0.5, 0.5, 0.24, k=5, amp=0.2)
    y, b = coarsen_mask(target, 4)
    src = star_mask(256, 0.5 + s, 0.5 + s / 2, 0.24 * (1 - s), k=5, amp=0.2 - s)
    coarse_t = target.reshape(256, 4, 256, 4).any(axis=(1, 3))
    iou = (src & coarse_t).sum() / (src | coarse_t).sum()
    return pixels(src, 4.0), None, y, b, 256, 4.0, f"pixel strategy 256², IoU {iou:.2f}"


PROBLEMS = [
    "px128_overlap",
    "px512_overlap",
    "px512_disjoint",
    "px512_touching",
    "strategy256_iou90",
    "strategy256_iou60",
    "strategy256_iou30",
    "px512_wide_iou47",
    "px512_wide_iou24",
    "px512_wide_iou06",
    "frame640x400",
    "sphere_hand_512",
    "sphere_hand_256",
    "sphere_letter-k_512",
    "sphere_letter-k_256",
    "sphere_comb_512",
    "sphere_dumbbell_512",
]


def run_one(name, solver):
    import os
    import resource

    if solver == "before":  # the same solve with otsil imported from an older tree
        sys.path.insert(0, os.environ["OTSIL_BEFORE"])
    x, a, y, b, _, _, _ = problem(name)
    if solver in ("w1", "before"):  # a warm process, as in the morph loop: first-call costs apart
        from otsil.ot import transport

        transport(x[::50], None, y[::50], None, p=1, solver="auto")
    ru = resource.getrusage(resource.RUSAGE_SELF)
    cpu0 = ru.ru_utime + ru.ru_stime
    t = time.perf_counter()
    if solver in ("w1", "before"):
        from otsil.ot import transport

        r = transport(x, a, y, b, p=1, solver="auto")
        out = dict(cost=r.cost, grad=r.gradient.tolist(), solver=r.solver, error=r.error)
    elif solver == "reference":
        from otsil.ot import transport_w1

        r = transport_w1(x, a, y, b, kappa=np.inf, full_pricing_entries=10**15)
        out = dict(cost=r.cost, grad=r.gradient.tolist(), solver=r.solver, error=r.error)
    elif solver == "emd":
        import ot
        from scipy.spatial.distance import cdist

        from otsil.ot import plan_gradient

        a_ = np.full(len(x), 1 / len(x)) if a is None else a
        b_ = np.full(len(y), 1 / len(y)) if b is None else b
        C = cdist(x, y)
        plan = ot.emd(a_, b_, C, numItermax=10**9)
        g, _, cost = plan_gradient(x, y, plan, 1)
        out = dict(cost=cost, grad=g.tolist(), solver="ot.emd", error=0.0)
    out["seconds"] = time.perf_counter() - t
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out["cpu"] = ru.ru_utime + ru.ru_stime - cpu0
    out["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def subprocess_run(name, solver, timeout):
    return _common.subprocess_run(__file__, RES_DIR, name, solver, timeout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--one", nargs=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--before",
        metavar="DIR",
        help="also time otsil imported from DIR (an older checkout), one run per problem",
    )
    ap.add_argument("--only", help="comma-separated problems (default: all)")
    ap.add_argument("--repeat", type=int, default=3, help="w1 runs per problem (median time)")
    ap.add_argument(
        "--reuse-reference",
        action="store_true",
        help=f"reuse reference solutions saved in {RES_DIR} by an earlier run (they take minutes)",
    )
    args = ap.parse_args()
    if args.one:
        name, solver, path = args.one
        Path(path).write_text(json.dumps(run_one(name, solver)))
        return
    import os

    from _results import write_section

    load0 = os.getloadavg()[0]
    rows = []
    if args.before:
        os.environ["OTSIL_BEFORE"] = str(Path(args.before).resolve())
    for name in args.only.split(",") if args.only else PROBLEMS:
        x, _, y, _, res, scale, desc = problem(name)
        n, m = len(x), len(y)
        ref = {"skipped": "quick"}
        cached = RES_DIR / f"{name}__reference.json"
        if args.reuse_reference and cached.exists():
            ref = json.loads(cached.read_text())
        elif not (args.quick and n * m > (10**8 if name.startswith("sphere_") else 10**9)):
            ref = subprocess_run(name, "reference", 1800)
        runs = {"w1": [subprocess_run(name, "w1", 600) for _ in range(args.repeat)]}
        if args.before:
            runs["before"] = [subprocess_run(name, "before", 900)]
        if n * m <= 6 * 10**7:
            runs["emd"] = [subprocess_run(name, "emd", 1800)]
        runs["reference"] = [ref]
        for solver, outs in runs.items():
            ok = [o for o in outs if "skipped" not in o]
            if not ok:
                rows.append(f"| {desc} | {n} × {m} | {solver} | {outs[0]['skipped']} | | | | | |")
                continue
            o = sorted(ok, key=lambda o: o["seconds"])[len(ok) // 2]
            before = runs.get("before", [{}])[0]
            if "skipped" in ref and "cost" in before and solver == "w1":
                err, cos = f"{o['cost'] / before['cost'] - 1:+.1e} vs before", "n/a"
            elif "skipped" in ref:
                err = cos = "n/a"
            else:
                err = f"{o['cost'] / ref['cost'] - 1:+.1e}"
                s1 = smoothed(x, np.array(o["grad"]), res, scale)
                s2 = smoothed(x, np.array(ref["grad"]), res, scale)
                cos = f"{s1 @ s2 / np.linalg.norm(s1) / np.linalg.norm(s2):.5f}"
            label = {"reference": "reference (certified exact)", "before": "before: " + o["solver"]}
            label = label.get(solver, o["solver"])
            rows.append(
                f"| {desc} | {n} × {m} | {label} | {o['seconds']:.3f} | {o['cpu']:.3f} | "
                f"{o['peak_mib']:.0f} | {err} | {cos} | {o['error']:.1e} |"
            )
            print(rows[-1], flush=True)
    body = "\n".join(
        [
            "W1 (p = 1, the paper's pixel strategy): `otsil.transport(p=1, solver='auto')` "
            "(common-mass reduction + adaptive multiscale exact solves, `otsil.ot.w1`: one "
            "refinement pass per cell size, `level_rounds` pricing rounds on levels refined "
            "further and `max_rounds` more on the finest, the defaults of `W1Options`) vs POT "
            "`ot.emd` on the full dense problem where it fits. Reference: `transport_w1` "
            "with no coarse nodes and every pair priced (certified exact W1). Time: median "
            f"of {args.repeat} runs, each in a fresh subprocess warmed by one small solve "
            "(peak RSS "
            "of that process; CPU s = user + "
            "system time of the solve, less sensitive to other load on the machine). "
            "Gradient cosine after a 1.5 px Gaussian on the source pixel grid. "
            "Where the reference is skipped, the cost error is against the `before` run when "
            "that solved the same problem (the sphere problems' renders changed for non-square "
            "targets: there `before` is the old strategy's own problem). "
            "`error` = the solver's own estimate (a bound on the binning error of node "
            "pairs kept coarse; 0 = exact path). "
            f"Load average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the "
            "end (a shared 2-core machine: wall seconds include waiting for a core, read the "
            "CPU column).",
            "",
            "| problem | N × M | solver | seconds | CPU s | peak MiB | cost rel. err | "
            "grad cos (1.5 px) | error est. |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )
    write_section("bench_w1", body)


if __name__ == "__main__":
    main()
