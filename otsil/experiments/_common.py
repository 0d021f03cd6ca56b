"""Shared pieces of the experiments: run one morph configuration, summarise it, write tables.

An experiment is a list of :class:`Run` (one morph each, timed in wall and
CPU seconds, with the structural measures of its final mesh), summarised by
:func:`summary_row` into flat table rows, written by :func:`write_table`
(JSON and CSV, atomically), plotted by :func:`plot_runs` and shown by
:func:`write_filmstrips`. Everything here is a plain function of its
arguments: no state is kept between calls.

Example (a few seconds)::

    from otsil import shapes
    from otsil.experiments._common import run_morph, summary_row
    run = run_morph(shapes.sphere(2), "puppet", "centroids", iterations=5, resolution=128)
    summary_row(run, checkpoints=(1, 5), thresholds=(0.8,))
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from otsil.io import atomic_path
from otsil.mesh import Mesh
from otsil.morph import MorphResult, morph
from otsil.quality import MeshQuality, count_self_intersections, mesh_quality

__all__ = [
    "Run",
    "run_morph",
    "load_mesh_pair",
    "iou_at",
    "iterations_to",
    "seconds_to",
    "summary_row",
    "iou_table",
    "quality_at",
    "write_table",
    "write_json",
    "plot_runs",
    "markdown_table",
    "write_filmstrips",
    "machine",
    "CHECKPOINTS",
    "THRESHOLDS",
]

#: Iterations at which the tables report IoU (paper Fig. 4 runs 200 iterations).
CHECKPOINTS = (10, 25, 50, 100, 200)
#: IoU levels whose first crossing the tables report (the paper quotes 0.8).
THRESHOLDS = (0.8, 0.95)


@dataclass(frozen=True, eq=False)
class Run:
    """One timed morph and what it produced.

    Attributes
    ----------
    label : str
        Name in tables, legends and file names (e.g. ``"centroids"``).
    result : MorphResult
    wall_seconds, cpu_seconds : float
        Wall-clock and process CPU time (``time.process_time``: all threads of
        this process) of the :func:`otsil.morph` call, setup included.
    quality : MeshQuality or None
        Structural measures of the final mesh against the start, if computed.
    config : dict
        The parameters of the run (strategy, integrator, options, …), for tables.
    """

    label: str
    result: MorphResult
    wall_seconds: float
    cpu_seconds: float
    quality: MeshQuality | None = None
    config: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        """Iterations actually run (the last history row)."""
        return int(self.result.history[-1].iteration)

    @property
    def loop_seconds_per_iteration(self) -> float:
        """Median over iterations of the loop's own stage timings (sample … evaluate)."""
        secs = [sum(r.seconds.values()) for r in self.result.history[1:]]
        return float(np.median(secs)) if secs else float("nan")


def run_morph(
    source,
    target,
    strategy: str = "centroids",
    *,
    label: str | None = None,
    iterations: int = 200,
    resolution: int = 1024,
    integrator: str = "largesteps",
    save: Sequence[int] | int | None = (0, 10, 25, 50, 100, 200),
    strategy_options: dict | None = None,
    integrator_options: dict | None = None,
    quality: bool = True,
    verbose: bool = True,
    **morph_options,
) -> Run:
    """Run :func:`otsil.morph` once, timed, and measure the final mesh.

    Parameters
    ----------
    source, target
        As for :func:`otsil.morph` (meshes, registry names, masks, ...).
    strategy : str
        ``"pixels"`` (W2), ``"pixels-w1"`` (the paper's W1), ``"vertices"``, ``"centroids"``
        or ``"diffrast"``.
    label : str, optional
        Defaults to the strategy name.
    iterations, resolution, integrator, save, strategy_options, integrator_options
        Passed to :func:`otsil.morph` (``target_iou``, ``camera``, ``normalize``
        … go through ``**morph_options``).
    quality : bool
        Compute :func:`otsil.quality.mesh_quality` of the final mesh against
        the start (about 2 s per 100k faces).
    verbose : bool
        Print one line when done.

    Returns
    -------
    Run
    """
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    result = morph(
        source,
        target,
        strategy=strategy,
        integrator=integrator,
        iterations=iterations,
        resolution=resolution,
        save=save,
        strategy_options=strategy_options,
        integrator_options=integrator_options,
        **morph_options,
    )
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    q = mesh_quality(result.mesh_at(0), result.mesh) if quality else None
    config = {
        "strategy": strategy if isinstance(strategy, str) else type(strategy).__name__,
        "integrator": integrator,
        "iterations": iterations,
        "resolution": resolution,
        "strategy_options": dict(strategy_options or {}),
        "integrator_options": dict(integrator_options or {}),
        "n_vertices": result.mesh.n_vertices,
        "n_faces": result.mesh.n_faces,
    }
    run = Run(label or config["strategy"], result, wall, cpu, q, config)
    if verbose:
        print(
            f"{run.label:>24s}: IoU {result.iou[-1]:.4f} after {run.iterations} it, "
            f"{wall:.1f} s wall, {cpu:.1f} s CPU",
            flush=True,
        )
    return run


def load_mesh_pair(source: str, target: str, max_faces: int | None = None) -> tuple[Mesh, Mesh]:
    """Two registry meshes, normalized; the source decimated to ``max_faces`` if given."""
    from otsil import data
    from otsil.mesh import decimate, normalize

    src = data.load(source)
    if max_faces is not None:
        src = decimate(src, max_faces)
    return normalize(src), normalize(data.load(target))


def iou_at(result: MorphResult, iterations: Iterable[int]) -> dict[int, float]:
    """IoU after each of ``iterations`` (NaN where the run stopped earlier)."""
    by_it = {r.iteration: r.iou for r in result.history}
    return {int(i): float(by_it.get(int(i), math.nan)) for i in iterations}


def iterations_to(result: MorphResult, threshold: float) -> int | None:
    """First iteration whose IoU reaches ``threshold``, or None if none does."""
    for r in result.history:
        if r.iou >= threshold:
            return int(r.iteration)
    return None


def seconds_to(result: MorphResult, threshold: float) -> float | None:
    """Loop seconds (sum of the stage timings) until the IoU first reaches ``threshold``.

    None if it never does; 0.0 if the start already does.
    """
    total = 0.0
    for r in result.history:
        total += sum(r.seconds.values())
        if r.iou >= threshold:
            return total
    return None


def summary_row(
    run: Run,
    checkpoints: Sequence[int] = CHECKPOINTS,
    thresholds: Sequence[float] = THRESHOLDS,
) -> dict[str, Any]:
    """One flat table row: label, IoU at checkpoints, iterations to thresholds, times, quality.

    Column names: ``iou@K``, ``it_to_T`` (None when never reached), ``s_to_T``
    (loop seconds until then, :func:`seconds_to`),
    ``final_iou``, ``iterations``, ``wall_s``, ``cpu_s``, ``wall_s_per_it``,
    ``cpu_s_per_it`` (totals over iterations run, setup included),
    ``loop_s_per_it`` (median of the loop's stage timings), then the
    :class:`MeshQuality` fields.
    """
    res = run.result
    n = max(run.iterations, 1)
    row: dict[str, Any] = {"method": run.label}
    row.update({f"iou@{k}": v for k, v in iou_at(res, checkpoints).items()})
    row.update({f"it_to_{t:g}": iterations_to(res, t) for t in thresholds})
    row.update({f"s_to_{t:g}": seconds_to(res, t) for t in thresholds})
    row.update(
        {
            "final_iou": float(res.iou[-1]),
            "iterations": run.iterations,
            "wall_s": run.wall_seconds,
            "cpu_s": run.cpu_seconds,
            "wall_s_per_it": run.wall_seconds / n,
            "cpu_s_per_it": run.cpu_seconds / n,
            "loop_s_per_it": run.loop_seconds_per_iteration,
        }
    )
    if run.quality is not None:
        row.update(run.quality.row())
    return row


def quality_at(run: Run, iterations: Iterable[int] | None = None) -> list[dict[str, Any]]:
    """Structural measures of the mesh at saved iterations (all saved ones by default).

    Rows ``{"method", "iteration", **MeshQuality.row()}`` against the start
    mesh; iterations that were not saved are skipped.
    """
    res = run.result
    its = sorted(res.snapshots) if iterations is None else [i for i in iterations]
    start = res.mesh_at(0)
    known = run.quality.start_self_intersections if run.quality is not None else None
    known = count_self_intersections(start) if known is None else known
    return [
        {
            "method": run.label,
            "iteration": int(i),
            **mesh_quality(start, res.mesh_at(i), start_self_intersections=known).row(),
        }
        for i in its
        if i in res.snapshots
    ]


def iou_table(runs: Sequence[Run]) -> dict[str, list[float]]:
    """IoU per iteration of each run, by label (for the JSON output)."""
    return {r.label: [float(x) for x in r.result.iou] for r in runs}


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(doc: Mapping, path: Path) -> Path:
    """Write ``doc`` as JSON atomically (NaN and infinities become null)."""
    path = Path(path)
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_text(json.dumps(_jsonable(dict(doc)), indent=1))
    return path


def write_table(
    rows: Sequence[Mapping[str, Any]], out: Path, name: str, extra: Mapping | None = None
) -> tuple[Path, Path]:
    """Write ``rows`` to ``out/name.csv`` and ``out/name.json`` atomically.

    The JSON holds ``{"rows": rows, **extra}`` (put the configuration, the
    machine and per-iteration curves in ``extra``); the CSV holds the rows,
    its columns the union of the rows' keys in first-seen order.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    csv_path = out / f"{name}.csv"
    with atomic_path(csv_path, overwrite=True) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows([{k: _jsonable(r.get(k)) for k in fields} for r in rows])
    json_path = write_json({"rows": list(rows), **dict(extra or {})}, out / f"{name}.json")
    return json_path, csv_path


def markdown_table(
    rows: Sequence[Mapping[str, Any]], columns: Sequence[str], digits: int = 3
) -> str:
    """A GitHub-flavoured Markdown table of ``columns`` of ``rows`` (for results fragments).

    Floats are shown with ``digits`` significant digits, None and NaN as ``–``.

    Examples
    --------
    >>> print(markdown_table([{"a": 1, "b": 0.123456}, {"a": 2, "b": None}], ["a", "b"]))
    | a | b |
    |---|---|
    | 1 | 0.123 |
    | 2 | – |
    """

    def fmt(v) -> str:
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return "–"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.{digits}g}"
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def plot_runs(
    runs: Sequence[Run], path: Path, title: str = "", thresholds: Sequence[float] = ()
) -> Path:
    """IoU per iteration of several runs in one plot, dashed lines at ``thresholds``."""
    from matplotlib.figure import Figure  # no pyplot: leave the caller's backend alone

    fig = Figure(figsize=(5.2, 3.4), dpi=110)
    ax = fig.subplots()
    for r in runs:
        ax.plot([h.iteration for h in r.result.history], r.result.iou, label=r.label)
    for t in thresholds:
        ax.axhline(t, color="grey", lw=0.7, ls="--")
    ax.set_xlabel("iteration")
    ax.set_ylabel("IoU")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    return Path(path)


def write_filmstrips(
    runs: Sequence[Run],
    out: Path,
    prefix: str,
    iterations: Sequence[int] | None = None,
    resolution: int = 192,
) -> dict[str, Path]:
    """One filmstrip per run, ``out/{prefix}_{label}.png`` (spaces become ``_``)."""
    from otsil.report import filmstrip

    paths = {}
    for r in runs:
        name = f"{prefix}_{r.label}".replace(" ", "_").replace("/", "-")
        paths[r.label] = filmstrip(
            r.result, Path(out) / f"{name}.png", iterations, resolution, label=r.label
        )
    return paths


def _git_state() -> dict[str, Any]:
    """HEAD commit of the checkout holding otsil and the package files modified since (if any)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=True
        )
        return done.stdout

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", "otsil")
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"git_head": head.strip(), "modified": [ln[3:] for ln in dirty.splitlines()]}


def machine() -> dict[str, Any]:
    """Where a run happened: CPU, cores, load, Python and numpy versions, git commit of the code.

    ``modified`` lists package files that differ from that commit (others'
    work in progress in a shared tree), so a table says exactly what ran.
    """
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if "model name" in ln), cpu)
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else ()
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average": list(load),
        "python": platform.python_version(),
        "numpy": np.__version__,
        **_git_state(),
    }
