"""otsil batch: job tables, a Dask LocalCluster of two workers, resuming, serial identity."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import sys
from functools import partial

import numpy as np
import pytest

from otsil import batch, cli
from otsil.executor import WORKER_ENVIRON, SerialExecutor, open_executor, run_all
from otsil.experiments import sweeps
from otsil.experiments._common import run_morph

pytest.importorskip("distributed", reason="otsil[batch] (dask.distributed) is not installed")

#: Six tiny jobs (sphere -> blob at 64², three iterations); the fourth has a target that
#: does not exist, so it fails when it runs (not when the table is read).
ROWS = [
    {"name": "c", "source": "sphere", "target": "blob", "strategy": "centroids"},
    {"name": "v", "source": "sphere", "target": "blob", "strategy": "vertices"},
    {"name": "p", "source": "sphere", "target": "blob", "strategy": "pixels"},
    {"name": "bad", "source": "sphere", "target": "no_such_target.png"},
    {"name": "w1", "source": "sphere", "target": "torus", "strategy": "pixels-w1"},
    {"name": "adam", "source": "sphere", "target": "blob", "integrator": "adam",
     "options": '{"integrator_options": {"lr": 0.02}, "save": [0, 1, 2, 3]}'},
]  # fmt: skip


def write_table(folder, rows=ROWS, iterations=3, resolution=64):
    path = folder / "jobs.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=batch.COLUMNS)
        w.writeheader()
        w.writerows([{"iterations": iterations, "resolution": resolution, **r} for r in rows])
    return path


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster of two worker processes for the module (starting one takes seconds)."""
    with open_executor(workers=2) as ex:
        yield ex


def read_csv(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def history(folder):
    rows = read_csv(folder / "history.csv")
    return [(r["iteration"], r["iou"], r["cost"]) for r in rows]  # exact text: every digit


def test_six_jobs_one_failing_on_two_workers_equal_the_serial_run(tmp_path, cluster):
    table = write_table(tmp_path)
    records = batch.run(table, tmp_path / "dask", executor=cluster)
    assert [r["name"] for r in records] == [r["name"] for r in ROWS]
    by_name = {r["name"]: r for r in records}
    assert by_name["bad"]["status"] == "failed" and "no_such_target" in by_name["bad"]["error"]
    done = [r for r in records if r["status"] == "done"]
    assert len(done) == 5 and all(r["error"] == "" and r["iterations"] == 3 for r in done)
    assert all(0 < r["final_iou"] <= r["best_iou"] <= 1 for r in done)
    assert by_name["c"]["best_iou"] > by_name["c"]["start_iou"]  # the morph did something
    summary = list(read_csv(tmp_path / "dask" / "summary.csv"))
    assert [(s["name"], s["status"]) for s in summary] == [
        (r["name"], r["status"]) for r in records
    ]
    assert float(summary[0]["final_iou"]) == by_name["c"]["final_iou"]  # every digit kept
    for r in done:
        folder = tmp_path / "dask" / r["name"]
        assert {"final.obj", "history.csv", "morph.gif", batch.MANIFEST} <= {
            p.name for p in folder.iterdir()
        }
    assert sorted(p.name for p in (tmp_path / "dask" / "adam").glob("mesh_*.obj")) == [
        f"mesh_{i:04d}.obj" for i in range(4)
    ]  # the options cell reached morph

    serial = batch.run(table, tmp_path / "serial", executor=SerialExecutor())
    timing = ("seconds", "cpu_seconds")
    assert [{k: v for k, v in r.items() if k not in timing} for r in serial] == [
        {k: v for k, v in r.items() if k not in timing} for r in records
    ]
    for r in done:  # bit for bit: the meshes as written with every digit, the IoU and cost curves
        a, b = tmp_path / "dask" / r["name"], tmp_path / "serial" / r["name"]
        assert (a / "final.obj").read_bytes() == (b / "final.obj").read_bytes()
        assert history(a) == history(b)


def test_max_jobs_then_rerun_completes_the_rest_without_redoing(
    tmp_path, cluster, monkeypatch, capsys
):
    # the command line, on the module's cluster instead of a new one
    monkeypatch.setattr(
        "otsil.executor.open_executor", lambda *a, **k: contextlib.nullcontext(cluster)
    )
    table, out = write_table(tmp_path), tmp_path / "out"
    argv = ["batch", str(table), "--out", str(out), "--workers", "2"]
    assert cli.main([*argv, "--max-jobs", "2"]) == 0
    stdout = capsys.readouterr().out
    assert "0 complete already, 2 to run now" in stdout and "2 done, 0 failed, 4 pending" in stdout
    status = {s["name"]: s["status"] for s in read_csv(out / "summary.csv")}
    assert status == {"c": "done", "v": "done", "p": "pending", "bad": "pending",
                      "w1": "pending", "adam": "pending"}  # fmt: skip
    first = {n: (out / n / batch.MANIFEST).stat().st_mtime_ns for n in ("c", "v")}
    meshes = {n: (out / n / "final.obj").stat().st_mtime_ns for n in ("c", "v")}
    # a job killed halfway: its folder exists with some outputs but no manifest
    (out / "p").mkdir()
    (out / "p" / "final.obj").write_text("half written")

    assert cli.main(argv) == 1  # one job failed
    stdout = capsys.readouterr().out
    assert "2 complete already, 4 to run now" in stdout and "5 done, 1 failed, 0 pending" in stdout
    assert "running" in stdout and "bad: failed" in stdout
    assert {n: (out / n / batch.MANIFEST).stat().st_mtime_ns for n in first} == first
    assert {n: (out / n / "final.obj").stat().st_mtime_ns for n in meshes} == meshes
    assert (out / "p" / "final.obj").read_text().startswith("# written by otsil")
    manifest = json.loads((out / "p" / batch.MANIFEST).read_text())
    assert manifest["record"]["status"] == "done" and manifest["job"]["strategy"] == "pixels"
    status = {s["name"]: s["status"] for s in read_csv(out / "summary.csv")}
    assert sorted(status.values()) == ["done"] * 5 + ["failed"]

    # a changed job is not "complete": its manifest was written for another job
    write_table(tmp_path, iterations=2)
    assert batch.completed(out / "c", batch.read_jobs(table)[0]) is None


def test_run_all_on_the_cluster_equals_the_serial_sweep(cluster):
    # what the experiments do with --workers: the same Run, whichever process made it
    tasks = [partial(run_morph, "sphere", "blob", s, iterations=2, resolution=48, save=None,
                     quality=False, verbose=False) for s in ("centroids", "pixels-w1")]  # fmt: skip
    here = run_all(None, tasks)
    # --scheduler: a client of an existing cluster (this module's, on loopback)
    with open_executor(scheduler=cluster.client.scheduler.address) as remote:
        assert remote.slots == 2
        there = run_all(remote, tasks)
    for a, b in zip(here, there, strict=True):
        assert a.label == b.label and np.array_equal(a.result.iou, b.result.iou)
        assert np.array_equal(a.result.mesh.vertices, b.result.mesh.vertices)
    assert cluster.map(abs, [-1, 2]) == [1, 2]  # the cluster outlives the client that left
    # inputs of many MiB (an experiment's meshes and masks) go without Dask's large-graph warning
    assert cluster.map(len, [np.zeros(800_000)] * 2) == [800_000] * 2


def _worker_settings(_):
    import os

    import dask

    return {k: os.environ.get(k) for k in WORKER_ENVIRON} | {
        "MALLOC_TRIM_THRESHOLD_": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
        "profile": dask.config.get("distributed.worker.profile.enabled"),
    }


def test_workers_run_with_one_thread_and_the_allocator_of_a_serial_run(cluster):
    # Dask's Nanny sets MALLOC_TRIM_THRESHOLD_=65536 by default, which makes a morph in a
    # worker page-fault its arrays back in every iteration (twice the serial CPU time)
    for seen in cluster.map(_worker_settings, [0, 1]):
        assert seen.pop("MALLOC_TRIM_THRESHOLD_") == os.environ.get("MALLOC_TRIM_THRESHOLD_")
        assert seen.pop("profile") is False
        assert seen == WORKER_ENVIRON


def test_without_dask_batch_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # makes `import distributed` fail
    table = write_table(tmp_path)
    for argv in (
        ["batch", str(table), "--out", str(tmp_path / "out")],
        ["experiment", "metamorphosis", "--quick", "--workers", "2", "--out", str(tmp_path / "e")],
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "pip install 'otsil[batch]'" in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ([{"name": "a", "source": "sphere", "target": "blob", "iters": "3"}],
         "row 1: unknown column(s) 'iters'; the columns are name, source, target, views,"),
        ([{"name": "a", "source": "sphere", "target": "blob", "iterations": "x"}],
         "row 1, column 'iterations': expected a positive integer, got 'x'"),
        ([{"name": "a", "source": "sphere", "target": "blob"}, {"name": "b", "source": ""}],
         "row 2, column 'source': missing"),
        ([{"name": "a", "source": "sphere", "target": "blob", "strategy": "voxels"}],
         "row 1, column 'strategy': unknown strategy 'voxels'; choose one of"),
        ([{"name": "a", "source": "sphere", "target": "blob", "views": "v.json"}],
         "row 1, column 'target': give either a target or a views file"),
        ([{"name": "a/b", "source": "sphere", "target": "blob"}],
         "row 1, column 'name': 'a/b' is not a folder name"),
        ([{"name": "a", "source": "sphere", "target": "blob"}] * 2,
         "row 2, column 'name': 'a' is used twice"),
        ([{"name": "a", "source": "sphere", "target": "blob", "options": "{lr: 1}"}],
         "row 1, column 'options': not valid JSON"),
        ([{"name": "a", "source": "sphere", "target": "blob", "options": '{"lr": 1}'}],
         "row 1, column 'options': unknown option(s) ['lr']; the options are normalize,"),
        ([{"name": "a", "source": "sphere", "target": "blob", "options": "[1]"}],
         "row 1, column 'options': expected a JSON object"),
    ],
)  # fmt: skip
def test_bad_tables_are_refused_with_the_row_and_column(tmp_path, capsys, rows, message):
    path = tmp_path / "jobs.json"
    path.write_text(json.dumps(rows))
    with pytest.raises(ValueError, match="^" + str(path).replace(".", r"\.")) as info:
        batch.read_jobs(path)
    assert message in str(info.value) and "\n" not in str(info.value)
    # the command line: one line, exit 2, before any cluster starts
    assert cli.main(["batch", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err
    assert not (tmp_path / "out").exists()


def test_tables_in_csv_and_json_give_the_same_jobs_with_paths_next_to_the_table(tmp_path):
    (tmp_path / "t").mkdir()
    rows = [{"name": "a", "source": "sphere", "target": "mask.png", "options": '{"save": 1}'}]
    csv_jobs = batch.read_jobs(write_table(tmp_path / "t", rows))
    (tmp_path / "t" / "jobs.json").write_text(
        json.dumps(
            {"jobs": [{**rows[0], "options": {"save": 1}, "iterations": 3, "resolution": 64}]}
        )  # fmt: skip
    )
    assert batch.read_jobs(tmp_path / "t" / "jobs.json") == csv_jobs
    (tmp_path / "t" / "bad.csv").write_text("name,source,target,iters\na,sphere,blob,3\n")
    with pytest.raises(ValueError, match="bad.csv, header: unknown column.s. 'iters'; the col"):
        batch.read_jobs(tmp_path / "t" / "bad.csv")
    (job,) = csv_jobs
    assert job.source == "sphere"  # a registry name stays a name
    assert job.target == str((tmp_path / "t" / "mask.png").resolve())
    assert (job.strategy, job.integrator, job.iterations, job.options) == (
        "centroids", "largesteps", 3, {"save": 1}
    )  # fmt: skip


def test_executor_choices_are_checked(tmp_path, capsys):
    with pytest.raises(ValueError, match="not both"), open_executor(2, "tcp://127.0.0.1:1"):
        pass
    with pytest.raises(ValueError, match="at least 1"), open_executor(0):
        pass
    argv = ["experiment", "animation", "--workers", "2", "--out", str(tmp_path / "a")]
    assert cli.main(argv) == 2  # refused before a cluster starts
    assert "runs one morph at a time" in capsys.readouterr().err
    assert sweeps() == ["disjoint", "integrators", "metamorphosis", "readings", "resolution",
                        "shape-from-silhouettes", "step-sizes"]  # fmt: skip


def test_an_unrelated_non_empty_folder_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "precious.txt").write_text("keep")
    with pytest.raises(ValueError, match="holds no batch"):
        batch.run(ROWS[:1], tmp_path / "out", executor=SerialExecutor())
    assert (tmp_path / "out" / "precious.txt").read_text() == "keep"
