"""The pixel strategy on Armadillo → Suzanne (issue 6 acceptance): IoU per variant.

Front view, both meshes normalised, target at ``--res`` (the acceptance: 1024²),
Large Steps with its defaults (λ = 19, lr = 0.3), ``--iters`` iterations (200).
Each variant is one set of :class:`otsil.strategies.Pixels` options; its IoU at
iterations 10/25/50/100/200, the first iteration reaching 0.8 and 0.95, and
wall and CPU seconds per iteration (the machine is shared: CPU seconds are the
comparable figure) go into one row. The first row is the paper's method
(``plan="solver"``, ``average="all"``), the obvious alternative.

Runs are slow (minutes each), so every finished run is appended to a JSON-lines
cache and the table is written from the cache; run variants in separate
processes and then ``--cached-only`` to assemble them:

    OTSIL_DATA_DIR=../shared/meshes nice -n 10 python benchmarks/bench_pixels.py \
        --variants relay --cache /tmp/bench_pixels.jsonl
    python benchmarks/bench_pixels.py --cache /tmp/bench_pixels.jsonl --cached-only
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")

from _results import write_section  # noqa: E402

import otsil  # noqa: E402
from otsil.morph import STAGES  # noqa: E402
from otsil.strategies import Pixels  # noqa: E402

#: name → Pixels options, spelled out in full; the first row is the paper's method (pixels-w1)
VARIANTS = {
    "paper (pixels-w1)": {"p": 1, "average": "all"},
    "moving": {"p": 1, "average": "moving"},
    "sum": {"p": 1, "average": "sum"},
    "relay": {"p": 1, "average": "all", "plan": "relay"},
    "relay+moving": {"p": 1, "average": "moving", "plan": "relay"},
    "render128": {"p": 1, "average": "all", "resolution": 128},
    "p2": {"p": 2, "average": "all"},
    "p2+sum (default)": {"p": 2, "average": "sum"},
    "p2+sum+render128": {"p": 2, "average": "sum", "resolution": 128},
}
#: cache rows written under earlier names
ALIASES = {
    "paper": "paper (pixels-w1)",
    "paper (default)": "paper (pixels-w1)",
    "p2+sum": "p2+sum (default)",
    "p2+sum (pixels-w2)": "p2+sum (default)",
}
CHECKPOINTS = (10, 25, 50, 100, 200)


def run(name: str, res: int, iters: int) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    r = otsil.morph(
        "armadillo",
        "suzanne",
        strategy=Pixels(**VARIANTS[name]),
        iterations=iters,
        resolution=res,
        save=None,
    )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    iou = r.iou
    stage = {k: float(np.median([h.seconds.get(k, 0.0) for h in r.history[1:]])) for k in STAGES}
    return {
        "name": name,
        "options": VARIANTS[name],
        "res": res,
        "iters": iters,
        "iou": [float(v) for v in iou],
        "wall_per_it": wall / max(iters, 1),
        "cpu_per_it": cpu / max(iters, 1),
        "stage": stage,
    }


def first(iou, level):
    hit = np.flatnonzero(np.asarray(iou) >= level)
    return str(int(hit[0])) if hit.size else "–"


def table(rows: list[dict]) -> str:
    head = " | ".join(f"@{k}" for k in CHECKPOINTS)
    out = [
        "## Pixel strategy, Armadillo → Suzanne (issue 6)",
        "",
        "Both normalised, front view, Large Steps defaults (λ = 19, lr = 0.3). Variants are "
        "`otsil.strategies.Pixels` options; *paper* is Eq. 10 with the W1 solver's own plan "
        "(the overlap's shared mass kept in place) with face means, `PixelsW1` (`pixels-w1`); "
        "*p2+sum* is the default `Pixels()` (`pixels`). Acceptance: IoU ≥ 0.8 by 50 and "
        "≥ 0.95 by 200. Seconds per iteration: wall (CPU) over the whole run, shared machine; "
        "*sample / transport / lift* are medians of wall time.",
        "",
        f"| variant | options | res | {head} | max | first ≥ 0.8 | first ≥ 0.95 "
        "| s/it wall (CPU) | sample / transport / lift |",
        "|---|---|---|" + "---|" * len(CHECKPOINTS) + "---|---|---|---|---|",
    ]
    for r in rows:
        iou = r["iou"]
        cells = " | ".join(f"{iou[k]:.3f}" if k < len(iou) else "" for k in CHECKPOINTS)
        st = r["stage"]
        out.append(
            f"| {r['name']} | `{json.dumps(r['options'])}` | {r['res']}² | {cells} | "
            f"{max(iou):.3f} | {first(iou, 0.8)} | {first(iou, 0.95)} | "
            f"{r['wall_per_it']:.2f} ({r['cpu_per_it']:.2f}) | "
            f"{st['sample']:.2f} / {st['transport']:.2f} / {st['lift']:.2f} |"
        )
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=1024)
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bench_pixels.jsonl"))
    ap.add_argument("--cached-only", action="store_true")
    args = ap.parse_args()
    if not args.cached_only:
        for name in args.variants.split(","):
            row = run(name, args.res, args.iters)
            print(name, {k: round(row["iou"][k], 4) for k in CHECKPOINTS if k < len(row["iou"])})
            with args.cache.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
    rows = {}
    if args.cache.exists():
        for line in args.cache.read_text().splitlines():
            r = json.loads(line)
            if r["res"] == args.res and r["iters"] == args.iters:
                name = ALIASES.get(r["name"], r["name"])
                rows[name] = {**r, "name": name, "options": VARIANTS[name]}  # the latest run
    order = [n for n in VARIANTS if n in rows]
    write_section("bench_pixels", table([rows[n] for n in order]))


if __name__ == "__main__":
    main()
