"""Many morphs from a table of jobs, on a Dask cluster or in this process, resumable.

A job table (CSV or JSON) lists one :func:`otsil.morph` call per row; each job
writes the usual outputs of ``otsil morph`` (:func:`otsil.report.write_outputs`)
into ``OUT/<name>/`` and, last, a completion manifest ``OUT/<name>/job.json``
holding the job as run and its summary record. A rerun skips the jobs whose
manifest says done for the same job with every output present; a job killed
halfway has no manifest and is redone from an empty folder; a failed job is
retried. ``OUT/summary.csv`` (one row per job, in table order, columns
:data:`SUMMARY_COLUMNS`) is rewritten atomically each time a job finishes.

Columns of the table (:data:`COLUMNS`; empty cells take the defaults of
``otsil morph``):

========== ==========================================================================
name       the job's folder under OUT: letters, digits, ``.``, ``_``, ``-``; unique
source     source mesh: a file or a registry name (:func:`otsil.data.names`)
target     target: a mesh file, a registry name or a mask image …
views      … or a views file (:func:`otsil.multiview.load_views`): exactly one of the two
strategy   ``centroids`` (default), ``vertices``, ``pixels``, ``pixels-w1``, ``diffrast``
integrator ``largesteps`` (default), ``adam``, ``gd``
options    a JSON object of further keyword arguments of :func:`otsil.morph`
           (:data:`OPTION_KEYS`), e.g. ``{"integrator_options": {"lr": 0.1}}``
iterations maximum iterations (default 100)
resolution evaluation resolution for mesh targets (default 1024)
========== ==========================================================================

Relative file names in a table file are relative to the table's folder. A
JSON table is a list of objects with these keys (or ``{"jobs": [...]}``).

Examples
--------
A CSV table::

    name,source,target,strategy,iterations,resolution,options
    blob-c,sphere,blob,centroids,20,256,
    blob-p,sphere,blob,pixels,20,256,"{""integrator_options"": {""lr"": 0.1}}"
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import re
import shutil
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any

from otsil.io import atomic_path

__all__ = [
    "Job",
    "read_jobs",
    "make_jobs",
    "run",
    "run_job",
    "completed",
    "write_summary",
    "COLUMNS",
    "OPTION_KEYS",
    "SUMMARY_COLUMNS",
    "MANIFEST",
]

#: Columns of a job table.
COLUMNS = (
    "name",
    "source",
    "target",
    "views",
    "strategy",
    "integrator",
    "options",
    "iterations",
    "resolution",
)
#: Keys the ``options`` cell may hold: the JSON-expressible keyword arguments of
#: :func:`otsil.morph` that no column sets.
OPTION_KEYS = (
    "normalize",
    "target_iou",
    "patience",
    "min_delta",
    "save",
    "solver",
    "strategy_options",
    "integrator_options",
    "transport_options",
    "combine",
    "combine_options",
)
#: Columns of ``summary.csv`` and keys of the records :func:`run` returns. ``status`` is
#: ``done``, ``failed`` (``error`` says why) or ``pending`` (not run yet).
SUMMARY_COLUMNS = (
    "name",
    "status",
    "start_iou",
    "final_iou",
    "best_iou",
    "iterations",
    "seconds",
    "cpu_seconds",
    "stopped",
    "error",
)
#: The completion manifest in each job's folder, written after every other output.
MANIFEST = "job.json"

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
_REQUIRED = ("name", "source")


@dataclass(frozen=True)
class Job:
    """One morph of a batch: the row of a job table, checked (see the module docstring)."""

    name: str
    source: str
    target: str | None = None
    views: str | None = None
    strategy: str = "centroids"
    integrator: str = "largesteps"
    options: dict = field(default_factory=dict)
    iterations: int = 100
    resolution: int = 1024

    def spec(self) -> dict[str, Any]:
        """The job as JSON-ready data (what the manifest compares on a rerun)."""
        return asdict(self)


# --------------------------------------------------------------------------- job tables


def read_jobs(path: str | Path) -> list[Job]:
    """Read and check a job table (``.csv`` or ``.json``).

    Raises
    ------
    ValueError
        One line naming the file, the row and the column at fault, for an
        unknown column (the message lists the valid ones), a missing or bad
        value, or a repeated name.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise ValueError(f"job table {path} must be a .csv or .json file")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's byte-order mark is fine
    except FileNotFoundError:
        raise ValueError(f"job table {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"cannot read job table {path}: {err}") from None
    if suffix == ".csv":
        reader = csv.DictReader(io.StringIO(text, newline=""))  # quoted cells may span lines
        _check_columns(reader.fieldnames or [], f"{path}, header")
        rows: list = list(reader)
        if any(None in row for row in rows):  # more cells than the header has columns
            bad = next(i for i, row in enumerate(rows, 1) if None in row)
            raise ValueError(f"{path}, row {bad}: more cells than the header has columns")
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"job table {path} is not valid JSON: {err}") from None
        rows = doc.get("jobs") if isinstance(doc, dict) else doc
        if not isinstance(rows, list):
            raise ValueError(f"job table {path} must be a list of jobs (or {{'jobs': [...]}})")
    return make_jobs(rows, base=path.parent, where=str(path))


def make_jobs(
    rows: Iterable[Mapping[str, Any] | Job], base: str | Path | None = None, where: str = "jobs"
) -> list[Job]:
    """Check job rows (mappings of :data:`COLUMNS`, or :class:`Job`) and return the jobs.

    ``base`` is the folder that relative file names are relative to (None:
    leave them as given); ``where`` names the table in error messages.
    """
    jobs, names = [], set()
    for i, row in enumerate(rows, 1):
        job = row if isinstance(row, Job) else _job(row, i, base, where)
        if job.name in names:
            raise ValueError(f"{where}, row {i}, column 'name': {job.name!r} is used twice")
        names.add(job.name)
        jobs.append(job)
    if not jobs:
        raise ValueError(f"{where} has no jobs")
    return jobs


def _check_columns(columns: Iterable[str], where: str, row: int | None = None) -> None:
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown:
        at = f", row {row}" if row is not None else ""
        raise ValueError(
            f"{where}{at}: unknown column(s) {', '.join(map(repr, unknown))}; "
            f"the columns are {', '.join(COLUMNS)}"
        )


def _job(row, i: int, base, where: str) -> Job:
    from otsil.integrators import INTEGRATORS
    from otsil.strategies import STRATEGIES

    if not isinstance(row, Mapping):
        raise ValueError(f"{where}, row {i}: a job must be an object of columns, got {row!r}")
    _check_columns(row, where, i)
    cells = {k: _blank_to_none(v) for k, v in row.items()}

    def fail(column: str, problem: str) -> ValueError:
        return ValueError(f"{where}, row {i}, column {column!r}: {problem}")

    for column in _REQUIRED:
        if cells.get(column) is None:
            raise fail(column, "missing; every job needs a name and a source")
    values: dict[str, Any] = {}
    for column in ("name", "source", "target", "views", "strategy", "integrator"):
        v = cells.get(column)
        if v is not None and not isinstance(v, str):
            raise fail(column, f"expected text, got {v!r}")
        values[column] = v
    if not _NAME.fullmatch(values["name"]):
        raise fail(
            "name",
            f"{values['name']!r} is not a folder name: use letters, digits, '.', '_' or '-' "
            "(up to 100, not starting with '.', '_' or '-')",
        )
    if (values["target"] is None) == (values["views"] is None):
        raise fail("target", "give either a target or a views file (not both)")
    for column, known in (("strategy", STRATEGIES), ("integrator", INTEGRATORS)):
        if values[column] is None:
            del values[column]
        elif values[column] not in known:
            raise fail(column, f"unknown {column} {values[column]!r}; choose one of "
                       f"{', '.join(sorted(known))}")  # fmt: skip
    for column in ("iterations", "resolution"):
        if cells.get(column) is not None:
            values[column] = _positive_int(cells[column], fail, column)
    if cells.get("options") is not None:
        values["options"] = _options(cells["options"], fail)
    for column in ("source", "target", "views"):
        if values.get(column) is not None:
            values[column] = _locate(values[column], base)
    return Job(**values)


def _blank_to_none(v):
    return None if v is None or (isinstance(v, str) and not v.strip()) else v


def _positive_int(v, fail, column: str) -> int:
    if isinstance(v, str) and re.fullmatch(r"\s*\d+\s*", v):
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise fail(column, f"expected a positive integer, got {v!r}")
    return v


def _options(v, fail) -> dict:
    if isinstance(v, str):
        try:
            v = json.loads(v)
        except json.JSONDecodeError as err:
            raise fail("options", f"not valid JSON ({err}): {v!r}") from None
    if not isinstance(v, dict):
        raise fail("options", f"expected a JSON object of morph options, got {v!r}")
    unknown = sorted(set(v) - set(OPTION_KEYS))
    if unknown:
        raise fail(
            "options", f"unknown option(s) {unknown}; the options are {', '.join(OPTION_KEYS)}"
        )
    return v


def _locate(spec: str, base) -> str:
    """A registry name as it is; a relative file name taken relative to ``base``."""
    from otsil.data import names

    if base is None or spec in names() or Path(spec).is_absolute():
        return spec
    return str((Path(base) / spec).resolve())


# --------------------------------------------------------------------------- one job


def run_job(job: Job, out: str | Path) -> dict[str, Any]:
    """Run one job into ``out/<job.name>/`` and return its summary record.

    The folder is emptied first (a half-finished attempt is redone from
    scratch); the manifest is written last. An exception from the morph or
    from writing its outputs is caught and recorded (``status`` ``failed``)
    rather than raised, so a batch goes on; a NaN stop is recorded as failed
    too, with the outputs of the last good mesh written.
    """
    from otsil.morph import morph
    from otsil.report import write_outputs

    folder = Path(out) / job.name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    record = _pending(job)
    outputs: dict[str, str] = {}
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    try:
        if job.views is not None:
            from otsil.multiview import load_views

            target = load_views(job.views)
        else:
            target = job.target
        result = morph(
            job.source,
            target,
            strategy=job.strategy,
            integrator=job.integrator,
            iterations=job.iterations,
            resolution=job.resolution,
            **job.options,
        )
        wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
        label = f"{Path(job.source).stem} -> {Path(job.views or job.target).stem}"
        paths = write_outputs(result, folder, label=label)
        outputs = {role: p.name for role, p in paths.items()}
        iou = result.iou
        failed = result.stopped in ("diverged", "error")  # the step failed; outputs are kept
        record.update(
            status="failed" if failed else "done",
            start_iou=float(iou[0]),
            final_iou=float(iou[-1]),
            best_iou=float(iou.max()),
            iterations=int(result.history[-1].iteration),
            seconds=wall,
            cpu_seconds=cpu,
            stopped=result.stopped,
            error=result.message if failed else "",
        )
    except Exception as err:  # recorded, so that the other jobs go on
        record.update(
            status="failed",
            seconds=time.perf_counter() - t_wall,
            cpu_seconds=time.process_time() - t_cpu,
            error=_one_line(err),
        )
    manifest = {
        "job": job.spec(),
        "record": record,
        "outputs": outputs,
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    with atomic_path(folder / MANIFEST, overwrite=True) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1))
    return record


def completed(folder: str | Path, job: Job) -> dict[str, Any] | None:
    """The record of ``job`` if ``folder`` holds its finished, successful run; else None.

    Finished means: the manifest exists, was written for this very job (same
    columns, same options), says ``done``, and every output it lists is there.
    """
    folder = Path(folder)
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(manifest, dict) or manifest.get("job") != json.loads(json.dumps(job.spec())):
        return None
    record, outputs = manifest.get("record"), manifest.get("outputs")
    if not isinstance(record, dict) or record.get("status") != "done":
        return None
    if not isinstance(outputs, dict) or not all((folder / n).is_file() for n in outputs.values()):
        return None
    return {k: record.get(k) for k in SUMMARY_COLUMNS}


def _pending(job: Job) -> dict[str, Any]:
    return {k: None for k in SUMMARY_COLUMNS} | {"name": job.name, "status": "pending"}


def _one_line(err: BaseException) -> str:
    text = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    return " ".join(text.split())


# --------------------------------------------------------------------------- a batch


def write_summary(records: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Write the records as a CSV table (:data:`SUMMARY_COLUMNS`), atomically."""
    path = Path(path)
    with atomic_path(path, overwrite=True) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(SUMMARY_COLUMNS), extrasaction="ignore")
        writer.writeheader()
        for r in records:
            writer.writerow({k: _cell(r.get(k)) for k in SUMMARY_COLUMNS})
    return path


def _cell(v):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else v  # repr: every digit, the table is exact


def run(
    jobs: str | Path | Iterable[Mapping[str, Any] | Job],
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    executor=None,
    force: bool = False,
    max_jobs: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run a batch of morphs into ``out``; returns the summary, one record per job.

    Parameters
    ----------
    jobs : path, or iterable of mappings or :class:`Job`
        A job table file (:func:`read_jobs`) or its rows (:func:`make_jobs`).
    out : path
        The batch folder: ``out/<name>/`` per job and ``out/summary.csv``.
        A non-empty folder that holds no ``summary.csv`` is refused unless
        ``force``.
    workers, scheduler
        Where the jobs run (:func:`otsil.executor.open_executor`): a
        ``LocalCluster`` of ``workers`` processes (default: one per core), or
        the cluster at ``scheduler``, whose workers must see ``out`` and the
        inputs at the same paths (a shared file system).
    executor : optional
        An executor already open (e.g. :class:`otsil.executor.SerialExecutor`
        to run here, one job after the other); overrides the two above.
    force : bool
        Redo every job, even those a previous run completed.
    max_jobs : int, optional
        Run at most this many of the jobs still to do (in table order), leave the
        others ``pending``; a later run does them.
    progress : callable, optional
        Called with one line of text per finished job (e.g. ``print``).

    Returns
    -------
    list of dict
        Keys :data:`SUMMARY_COLUMNS`, in the order of the jobs.
    """
    from otsil.executor import open_executor

    if isinstance(jobs, str | Path):
        jobs = read_jobs(jobs)
    else:
        jobs = make_jobs(jobs)
    if max_jobs is not None and (isinstance(max_jobs, bool) or not isinstance(max_jobs, int)
                                 or max_jobs < 0):  # fmt: skip
        raise ValueError(f"max_jobs must be a non-negative integer, got {max_jobs!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output folder {out} is a file; pick another --out")
    if out.is_dir() and any(out.iterdir()) and not (out / "summary.csv").exists() and not force:
        raise ValueError(
            f"output folder {out} is not empty and holds no batch (no summary.csv); "
            "pass --force or pick --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    summary = out / "summary.csv"
    records = {j.name: _pending(j) for j in jobs}
    todo = []
    for j in jobs:
        done = None if force else completed(out / j.name, j)
        if done is None:
            todo.append(j)
        else:
            records[j.name] = done
    skipped = len(jobs) - len(todo)
    todo = todo if max_jobs is None else todo[:max_jobs]
    write_summary(list(records.values()), summary)
    say = progress or (lambda line: None)
    say(f"{len(jobs)} jobs: {skipped} complete already, {len(todo)} to run now")
    if not todo:
        return list(records.values())
    if executor is None and workers is None and scheduler is None:
        import os

        workers = os.cpu_count() or 1
    opened = contextlib.nullcontext(executor) if executor is not None else (
        open_executor(workers, scheduler))  # fmt: skip
    finished = failed = 0
    with opened as ex:
        for i, record, err in ex.as_completed(partial(run_job, out=str(out.resolve())), todo):
            job = todo[i]
            if err is not None:  # the worker died, or the job could not be sent or run at all
                record = _pending(job) | {"status": "failed", "error": _one_line(err)}
            records[job.name] = record
            write_summary(list(records.values()), summary)
            finished += 1
            failed += record["status"] == "failed"
            running = min(len(todo) - finished, ex.slots)
            say(
                f"[done {finished - failed}, running {running}, failed {failed}, "
                f"of {len(todo)}] {job.name}: {_describe(record)}"
            )
    return list(records.values())


def _describe(record: Mapping[str, Any]) -> str:
    if record["status"] == "failed" and record.get("final_iou") is None:
        return f"failed: {record['error']}"
    text = (
        f"IoU {record['start_iou']:.4f} -> {record['final_iou']:.4f} "
        f"(best {record['best_iou']:.4f}) after {record['iterations']} iterations, "
        f"{record['seconds']:.1f} s ({record['stopped']})"
    )
    return text if record["status"] == "done" else f"failed: {record['error']}; {text}"
