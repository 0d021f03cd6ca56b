"""Hard targets (thin parts, deep notches): every strategy against the new default.

Sphere and puppet into each target of :mod:`otsil.targets`. Every strategy
runs 100 iterations at 256² with its own settings and no remeshing (the
morph as it was before the default changed); the default of
:func:`otsil.morph` runs 200 iterations at 512². Each run is capped in CPU
time (reported as "timeout", with the figures reached until then). The table
gives the IoU at 50/100/200, the best IoU, the first iteration reaching 0.9
and 0.95, CPU seconds per iteration, and the :func:`otsil.quality.mesh_quality`
measures of the final mesh that do not need a common connectivity
(self-intersecting pairs, share of faces below 10% of the median face area,
minimum angles). Filmstrips of the default's runs go to ``docs/images/hard/``.

    OTSIL_DATA_DIR=/work/shared/meshes python benchmarks/bench_hard_targets.py [--quick] [--jobs 2]

``--quick`` runs three targets and the default only (for iterating).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's otsil

from _results import write_section  # noqa: E402

OLD = ("centroids", "vertices", "pixels", "pixels-w1", "diffrast")
SOURCES = ("sphere", "puppet")
QUICK_TARGETS = ("star", "quadruped", "letter-m")
FILMSTRIPS = Path(__file__).resolve().parent.parent / "docs" / "images" / "hard"


class _Cap:
    """Stops a morph once its CPU time passes ``seconds`` (a morph callback).

    CPU time of the worker process, not wall time: on a machine shared with
    other jobs the wall time measures the load, not the method.
    """

    def __init__(self, seconds: float):
        self.deadline = time.process_time() + seconds
        self.hit = False

    def __call__(self, record, mesh) -> bool:
        self.hit = time.process_time() > self.deadline
        return self.hit


def one_run(source: str, target: str, config: str, cap: float, strip: bool) -> dict:
    """One morph; returns its row (runs in a worker process)."""
    import otsil
    from otsil.quality import angle_quantiles, small_face_share
    from otsil.targets import target_mask

    size, iters = (512, 200) if config == "default" else (256, 100)
    mask = target_mask(target, size)
    kwargs = {} if config == "default" else {"strategy": config, "refine": None}
    cap_cb = _Cap(cap)
    c0, w0 = time.process_time(), time.perf_counter()
    save = (0, 10, 25, 50, 100, 200) if strip else None
    result = otsil.morph(source, mask, iterations=iters, save=save, callback=cap_cb, **kwargs)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    iou = result.iou
    n = len(iou) - 1

    def first(thr):
        hit = np.flatnonzero(iou >= thr)
        return int(hit[0]) if hit.size else None

    mesh = result.mesh
    row = {
        "source": source,
        "target": target,
        "config": config,
        "size": size,
        "cap": cap,
        "iters": n,
        "stopped": "timeout" if cap_cb.hit else result.stopped,
        "iou": {str(k): float(iou[k]) for k in (50, 100, 200) if k <= n},
        "best": float(iou.max()),
        "to90": first(0.9),
        "to95": first(0.95),
        "cpu_per_it": cpu / max(n, 1),
        "wall_per_it": wall / max(n, 1),
        "faces": mesh.n_faces,
        "intersections": int(otsil.quality.count_self_intersections(mesh)),
        "small_faces": float(small_face_share(mesh)),
        "min_angle": [float(a) for a in angle_quantiles(mesh)],
        "load": os.getloadavg()[0],  # the machine's 1-min load average at the end
    }
    if strip:
        _filmstrip(result, FILMSTRIPS / f"{source}-{target}.png")
    return row


def _filmstrip(result, path: Path) -> None:
    """Target outline and rendered silhouette at a few saved iterations, small PNG."""
    import matplotlib.pyplot as plt

    from otsil.raster import rasterize_mask

    its = sorted(result.snapshots)
    frames = [its[0], *[k for k in (10, 25, 50, 100) if k in result.snapshots], its[-1]]
    fig, axes = plt.subplots(1, len(frames), figsize=(1.3 * len(frames), 1.45), dpi=80)
    for ax, k in zip(axes, frames, strict=True):
        mesh = result.mesh_at(k)
        img = np.zeros((*result.target.shape, 3))
        img[..., 0] = result.target
        img[..., 1] = rasterize_mask(mesh, result.camera)
        ax.imshow(img, interpolation="nearest")
        ax.set_title(f"{k}", fontsize=7)
        ax.axis("off")
    fig.tight_layout(pad=0.2)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _fmt(v, digits=3):
    if v is None:
        return "–"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def table(rows: list[dict]) -> str:
    """Every measure of every run, one row per run (rows of one source)."""
    head = (
        "| target | config | IoU 50 | 100 | 200 | best | it → 0.9 | it → 0.95 | "
        "CPU s/it | faces | self-int. | faces < 10% med. | min angle q10/q50 (°) | stop |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        iou = r["iou"]
        lines.append(
            f"| {r['target']} | {r['config']} | {_fmt(iou.get('50'))} | "
            f"{_fmt(iou.get('100'))} | {_fmt(iou.get('200'))} | {_fmt(r['best'])} | "
            f"{_fmt(r['to90'])} | {_fmt(r['to95'])} | {r['cpu_per_it']:.3f} | {r['faces']} | "
            f"{r['intersections']} | {r['small_faces']:.4f} | "
            f"{r['min_angle'][0]:.1f} / {r['min_angle'][1]:.1f} | {r['stopped']} |"
        )
    return "\n".join(lines)


def matrix(rows: list[dict], configs, targets) -> str:
    """Best IoU of one source's runs, target × config (≥ 0.95 in bold, † capped)."""
    have = [c for c in configs if any(r["config"] == c for r in rows)]
    by = {(r["target"], r["config"]): r for r in rows}
    lines = [
        "| target | " + " | ".join(have) + " |",
        "|---|" + "---:|" * len(have),
    ]
    for t in targets:
        cells = []
        for c in have:
            r = by.get((t, c))
            if r is None:
                cells.append("")
                continue
            v = f"{r['best']:.3f}" + ("†" if r["stopped"] == "timeout" else "")
            cells.append(f"**{v}**" if r["best"] >= 0.95 else v)
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _setting(config: str) -> str:
    return "512², 200 it." if config == "default" else "256², 100 it."


def counts(rows: list[dict], source: str, config: str) -> str | None:
    """One line: how many targets a source/config's best IoU takes to 0.95 and 0.93."""
    got = [r for r in rows if r["source"] == source and r["config"] == config]
    if not got:
        return None
    n95 = sum(r["best"] >= 0.95 for r in got)
    n93 = sum(r["best"] >= 0.93 for r in got)
    lo = min(got, key=lambda r: r["best"])
    hi = max(got, key=lambda r: r["best"])
    capped = sum(r["stopped"] == "timeout" for r in got)
    return (
        f"- {source}, `{config}` ({_setting(config)}): best IoU ≥ 0.95 on {n95}, ≥ 0.93 on "
        f"{n93} of {len(got)} targets (lowest {lo['target']} {lo['best']:.3f}, highest "
        f"{hi['target']} {hi['best']:.3f}" + (f"; {capped} capped)." if capped else ").")
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cap", type=float, default=30.0, help="CPU seconds per 256² run")
    ap.add_argument("--default-cap", type=float, default=150.0, help="CPU seconds, 512² run")
    ap.add_argument("--configs", default=None, help="comma-separated subset of configs")
    ap.add_argument("--sources", default=",".join(SOURCES), help="comma-separated sources")
    ap.add_argument("--targets", default=None, help="comma-separated subset of targets")
    ap.add_argument("--json", type=Path, default=None, help="append each row here (JSON lines)")
    ap.add_argument("--from-json", default=None, help="only write the table from these files")
    ap.add_argument("--note", type=Path, default=None, help="a file whose text ends the caption")
    args = ap.parse_args()
    from otsil.targets import target_names

    targets = QUICK_TARGETS if args.quick else tuple(target_names())
    if args.targets:
        targets = tuple(args.targets.split(","))
    sources = tuple(args.sources.split(","))
    configs = ("default",) if args.quick else ("default", *OLD)
    if args.configs:
        configs = tuple(args.configs.split(","))
    jobs = [
        (s, t, c, args.default_cap if c == "default" else args.cap, c == "default")
        for c in configs
        for s in sources
        for t in targets
    ]
    t0 = time.perf_counter()
    if args.from_json:
        rows = [json.loads(line) for f in args.from_json.split(",") for line in open(f) if line]
        seen = set(r["target"] for r in rows)
        targets = tuple(t for t in target_names() if t in seen) + tuple(
            dict.fromkeys(r["target"] for r in rows if r["target"] not in target_names())
        )
        configs = tuple(dict.fromkeys(r["config"] for r in rows))
    else:
        rows = []
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futures = [pool.submit(one_run, *job) for job in jobs]
            for fut in as_completed(futures):  # each row kept as it comes
                r = fut.result()
                rows.append(r)
                print(r["source"], r["target"], r["config"], r["iou"], round(r["best"], 4),
                      r["stopped"], flush=True)  # fmt: skip
                if args.json:
                    with open(args.json, "a") as fh:
                        fh.write(json.dumps(r) + "\n")
    order = {c: k for k, c in enumerate(configs)}
    rows.sort(key=lambda r: (r["source"], r["target"], order.get(r["config"], 99)))
    wall = time.perf_counter() - t0
    body = _summary(rows, configs, targets, wall, args)
    write_section("hard-targets", body)


def _caps(rows, old: bool, fallback: float) -> str:
    """The caps the rows record (rows written before the field existed: ``fallback``)."""
    caps = sorted({r.get("cap", fallback) for r in rows if (r["config"] != "default") == old})
    return " / ".join(f"{c:.0f}" for c in caps) or f"{fallback:.0f}"


def _summary(rows, configs, targets, wall, args) -> str:
    seen = tuple(dict.fromkeys(r["source"] for r in rows))
    sources = tuple(s for s in SOURCES if s in seen) + tuple(s for s in seen if s not in SOURCES)
    loads = [r["load"] for r in rows if "load" in r]
    load = (
        f"1-min load average {min(loads):.1f}–{max(loads):.1f} at the end of the runs that "
        "recorded it"
        if loads
        else "load not recorded"
    )
    lines = [
        "## Hard targets (`bench_hard_targets`)",
        "",
        f"{' and '.join(sources)} into {len(targets)} procedural targets of `otsil.targets` "
        f"({', '.join(targets)}). Old strategies (each with its own settings, Large Steps "
        "λ 19): 100 iterations at 256², no remeshing, a cap of "
        f"{_caps(rows, True, args.cap)} CPU s per run; `default` (what `otsil.morph` does with no "
        "options: hybrid strategy, remeshing, λ 4): 200 iterations at 512², a cap of "
        f"{_caps(rows, False, args.default_cap)} CPU s. Caps are CPU time of the run's "
        f"process (the machine has 2 cores shared with other jobs; {load}); a capped run "
        "is marked timeout (†) with the figures it reached.",
    ]
    if args.note:
        lines += ["", args.note.read_text().strip()]
    lines += ["", "### Targets reached, per source and config", ""]
    order = ("default", *OLD)
    configs = tuple(sorted(configs, key=lambda c: order.index(c) if c in order else 99))
    for source in sources:
        lines += [x for c in configs if (x := counts(rows, source, c))]
    lines += [
        "",
        "### Best IoU, target × config",
        "",
        "Bold: ≥ 0.95 (the sphere's acceptance; the puppet's is 0.93). † capped.",
    ]
    for source in sources:
        mine = [r for r in rows if r["source"] == source]
        lines += ["", f"**{source}**", "", matrix(mine, configs, targets)]
    for source in sources:
        mine = [r for r in rows if r["source"] == source]
        lines += ["", f"### Every run: {source}", "", table(mine)]
    if args.from_json:
        lines += ["", f"Rows read from {args.from_json} (the runs' own commands: see docs)."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
