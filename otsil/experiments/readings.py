"""Fig. 2 and Fig. 4 under six named readings of the paper's pixel strategy (Eq. 9–10).

The paper's words leave three choices open in its pixel strategy; each
reading below fixes them (``PixelsW1`` options, every one pinned here, not
taken from the library's defaults):

- ``centre-means``: the centre ray (faces under a pixel's centre), exact W1
  plan, face and vertex means — the reading of the other reproductions;
- ``cone``: every face overlapping the pixel's square, area-weighted
  (Eq. 10's "visual cone");
- ``entropic``: the regularised W1 plan of §2.4 / Eq. 5, blur 2 rendering
  pixels;
- ``printed-sums``: Eq. 10 as printed (a face sums its pixels, a vertex
  divides by all its faces);
- ``cone+entropic`` and ``cone+entropic+sums``: the combinations.

Each reading runs Armadillo → Suzanne with the source rendered at each of
``pixel_resolutions`` (Fig. 2) under one pinned Large Steps setting, IoU
evaluated at ``resolution``. Two verdicts per reading: Fig. 2 (*coarser
renders converge faster*: IoU at the first checkpoint strictly decreases with
the render size) and Fig. 4 (*the transport strategy reaches IoU 0.8 within
50 iterations*, at the best render size, and 0.95 by the end).

Outputs in ``out``: ``readings.csv`` / ``.json`` (one row per reading and
render size; ``readings_verdicts.csv`` one row per reading) and
``readings_iou.png`` (one panel per reading).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from otsil.executor import run_all
from otsil.experiments._common import (
    THRESHOLDS,
    iou_table,
    load_mesh_pair,
    machine,
    run_morph,
    summary_row,
    write_table,
)

__all__ = ["run", "FULL", "QUICK", "READINGS", "BASE", "verdicts"]

#: Every option of the pixel strategy, pinned (the paper's Eq. 9–10 as read by the
#: other reproductions); each reading overrides some of them.
BASE = dict(p=1, lift="pinv", average="all", footprint="centre", plan="solver", blur=2.0)
READINGS = {
    "centre-means": {},
    "cone": dict(footprint="cone"),
    "entropic": dict(plan="entropic"),
    "printed-sums": dict(average="sum"),
    "cone+entropic": dict(footprint="cone", plan="entropic"),
    "cone+entropic+sums": dict(footprint="cone", plan="entropic", average="sum"),
}
#: Large Steps' step and λ (its defaults when written).
LR, LAMBDA = 0.3, 19.0

#: Renders 64² and 128², not the paper's 128² to 512²: an entropic reading's iteration
#: costs tens of exact ones at 256² and over a hundred at 512² (Sinkhorn at p = 1; the
#: figures are in ``docs/results.md``), so the paper's axis does not fit the experiment's
#: budget; the exact readings at 256² and 512² are in the sweeps there.
FULL = dict(source="armadillo", target="suzanne", max_faces=None, resolution=1024,
            pixel_resolutions=(64, 128), iterations=50, checkpoints=(10, 25, 50))  # fmt: skip
QUICK = dict(source="armadillo", target="suzanne", max_faces=1000, resolution=96,
             pixel_resolutions=(48, 96), iterations=6, checkpoints=(3, 6))  # fmt: skip


def run(out, quick: bool = False, executor=None) -> dict:
    """Run the experiment into ``out``; returns ``{"rows": [...], "verdicts": [...]}``.

    ``executor`` (:mod:`otsil.executor`) runs the morphs; None: here, in turn.
    """
    from otsil.strategies import PixelsW1

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else FULL
    source, target = load_mesh_pair(cfg["source"], cfg["target"], cfg["max_faces"])
    cases = [(name, r) for name in READINGS for r in cfg["pixel_resolutions"]]
    jobs = [
        partial(
            run_morph,
            source,
            target,
            PixelsW1(resolution=r, **{**BASE, **READINGS[name]}),
            label=f"{name} {r}²",
            iterations=cfg["iterations"],
            resolution=cfg["resolution"],
            save=None,
            normalize=False,
            refine=None,
            integrator="largesteps",
            integrator_options={"lr": LR, "lambda_": LAMBDA},
        )
        for name, r in cases
    ]
    runs = run_all(executor, jobs)
    rows = [
        {"reading": name, "render": r, **summary_row(run_, cfg["checkpoints"], THRESHOLDS)}
        for (name, r), run_ in zip(cases, runs, strict=True)
    ]
    verdict_rows = verdicts(rows, cfg["checkpoints"][0], cfg["iterations"])
    meta = {"config": {**cfg, "readings": READINGS, "base": BASE, "lr": LR, "lambda": LAMBDA},
            "machine": machine(), "iou": iou_table(runs)}  # fmt: skip
    write_table(rows, out, "readings", meta)
    write_table(verdict_rows, out, "readings_verdicts", {"config": cfg})
    _plot(rows, meta["iou"], out / "readings_iou.png")
    return {"rows": rows, "verdicts": verdict_rows}


def verdicts(rows, first: int, iterations: int) -> list[dict]:
    """Per reading: whether Fig. 2's and Fig. 4's claims hold in ``rows`` (see the module).

    ``first`` is the checkpoint Fig. 2 compares at; Fig. 4 asks for 0.8 within
    ``min(50, iterations)`` iterations and 0.95 by the end.
    """
    out = []
    for name in dict.fromkeys(r["reading"] for r in rows):
        sel = sorted((r for r in rows if r["reading"] == name), key=lambda r: r["render"])
        early = [r[f"iou@{first}"] for r in sel]
        fig2 = all(a > b for a, b in zip(early, early[1:], strict=False))
        reach = [r["it_to_0.8"] for r in sel if r["it_to_0.8"] is not None]
        fastest = min(reach) if reach else None
        best_final = max(r["final_iou"] for r in sel)
        fig4 = fastest is not None and fastest <= min(50, iterations) and best_final >= 0.95
        out.append({
            "reading": name,
            f"iou@{first} by render": " / ".join(f"{v:.3f}" for v in early),
            "fig2_coarser_faster": fig2,
            "it_to_0.8_best": fastest,
            "final_iou_best": best_final,
            "fig4_0.8_in_50_and_0.95": fig4,
        })  # fmt: skip
    return out


def _plot(rows, curves, path: Path) -> Path:
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    from otsil.io import atomic_path

    names = list(dict.fromkeys(r["reading"] for r in rows))
    fig = Figure(figsize=(3.0 * len(names), 2.8), dpi=100)
    axes = fig.subplots(1, len(names), sharey=True, squeeze=False)[0]
    for ax, name in zip(axes, names, strict=True):
        for r in rows:
            if r["reading"] == name:
                ax.plot(curves[r["method"]], label=f"{r['render']}²")
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("iteration", fontsize=8)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("IoU")
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return path
