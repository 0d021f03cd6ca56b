"""A step that fails mid-run stops the run and keeps the finished work (API and CLI)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import otsil
from otsil import cli
from otsil.errors import BehindCameraError, DivergedError, SolverError, solver_failures
from otsil.integrators import LargeSteps
from otsil.io import load_mesh
from otsil.morph import DIVERGED, morph
from otsil.strategies import Centroids


def _break_step_at(monkeypatch, iteration: int, how):
    """Make LargeSteps.step return ``how(x)`` from the given (1-based) iteration on."""
    original, calls = LargeSteps.step, []

    def step(self, velocity):
        x = original(self, velocity)
        calls.append(1)
        return how(x) if len(calls) >= iteration else x

    monkeypatch.setattr(LargeSteps, "step", step)


@pytest.mark.parametrize(
    ("how", "stopped", "words"),
    [
        (lambda x: x * np.nan, "diverged", "NaN or infinite"),
        (lambda x: x * 2 * DIVERGED, "diverged", "bounding box grew"),
        (lambda x: x + [0.0, 0.0, 10.0], "error", "behind the camera"),  # past the eye at z=3.5
    ],
    ids=["nan", "blown up", "behind the camera"],
)
def test_a_failed_step_keeps_the_last_good_mesh_and_history(monkeypatch, how, stopped, words):
    _break_step_at(monkeypatch, 3, how)
    with pytest.warns(RuntimeWarning, match="keeping the last good mesh"):
        result = morph("sphere", "blob", resolution=32, iterations=10, save=1)
    assert result.stopped == stopped and words in result.message
    assert "iteration 3" in result.message and "step size" in result.message
    assert [r.iteration for r in result.history] == [0, 1, 2]
    np.testing.assert_array_equal(result.mesh.vertices, result.snapshots[2])
    assert np.all(np.isfinite(result.mesh.vertices))


def test_a_growing_box_below_the_limit_is_not_divergence(monkeypatch):
    _break_step_at(monkeypatch, 2, lambda x: x * 2)  # radius 2: still in front of the camera
    result = morph("sphere", "blob", resolution=32, iterations=3, save=1)
    assert result.stopped == "iterations"  # grown 2x, far from DIVERGED


def test_a_solver_failure_stops_with_error(monkeypatch):
    original, calls = Centroids.velocity, []

    def velocity(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("network simplex did not converge")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Centroids, "velocity", velocity)
    with pytest.warns(RuntimeWarning):
        result = morph("sphere", "blob", resolution=32, iterations=5)
    assert result.stopped == "error" and "did not converge" in result.message
    assert "velocity estimate failed" in result.message and len(result.history) == 2


def test_other_errors_propagate(monkeypatch):
    def velocity(self, *args, **kwargs):
        raise IndexError("a bug")

    monkeypatch.setattr(Centroids, "velocity", velocity)
    with pytest.raises(IndexError, match="a bug"):
        morph("sphere", "blob", resolution=32, iterations=2)


def test_solver_failures_maps_only_solver_errors():
    with pytest.raises(SolverError, match="the step failed .LinAlgError"):
        with solver_failures("the step"):
            raise np.linalg.LinAlgError("singular")
    for err in (NotImplementedError("todo"), KeyError("k"), DivergedError("x")):
        with pytest.raises(type(err)):
            with solver_failures("the step"):
                raise err


def test_behind_the_camera_at_the_start_is_a_user_error():
    from otsil.camera import Camera

    camera = Camera.look_at((0, 0, 0.5), resolution=32)  # inside the unit sphere
    with pytest.raises(BehindCameraError, match="move the camera back"):
        morph("sphere", np.pad(np.ones((16, 16), bool), 8), camera, iterations=1)


def test_cli_writes_every_output_and_exits_1_naming_the_step_size(tmp_path, capsys, monkeypatch):
    _break_step_at(monkeypatch, 3, lambda x: x * np.inf)
    out = tmp_path / "run"
    code = cli.main(["morph", "sphere", "blob", "--res", "32", "--iters", "9", "--save-every",
                     "1", "--out", str(out), "--quiet"])  # fmt: skip
    stdout, err = capsys.readouterr()
    assert code == 1
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "step size is probably too large: lower --lr" in lines[0]
    assert "last good mesh (iteration 2)" in lines[0]
    assert stdout.splitlines()[-1].startswith("stopped: diverged after 2 iterations")
    names = {p.name for p in out.iterdir()}
    assert {"final.obj", "best.obj", "history.csv", "history.json", "iou.png", "filmstrip.png",
            "morph.gif", "run.json", "mesh_0002.obj"} <= names  # fmt: skip
    doc = json.loads((out / "run.json").read_text())
    assert doc["status"] == "diverged" and doc["iterations"] == 2
    np.testing.assert_array_equal(
        load_mesh(out / "final.obj").vertices, load_mesh(out / "mesh_0002.obj").vertices
    )


def test_cli_saves_the_finished_work_before_a_bug_propagates(tmp_path, capsys, monkeypatch):
    original, calls = Centroids.velocity, []

    def velocity(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise IndexError("a bug")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Centroids, "velocity", velocity)
    out = tmp_path / "run"
    with pytest.raises(IndexError):
        cli.main(["morph", "sphere", "blob", "--res", "32", "--iters", "9", "--save-every", "2",
                  "--out", str(out), "--quiet"])  # fmt: skip
    doc = json.loads((out / "run.json").read_text())
    assert doc["status"] == "crashed" and "IndexError: a bug" in doc["message"]
    assert doc["iterations"] == 3
    assert {"final.obj", "best.obj", "mesh_0002.obj"} <= set(doc["files"])
    assert load_mesh(out / "final.obj").n_vertices == load_mesh(out / "best.obj").n_vertices


def test_the_network_simplex_solvers_raise_solver_error_a_runtime_error(monkeypatch):
    """Exact and W1 report a failed network simplex as SolverError themselves (so the loop
    stops with its history); callers catching RuntimeError still catch it."""
    import ot

    assert issubclass(SolverError, RuntimeError)
    rng = np.random.default_rng(6)
    x, y = rng.uniform(0, 10, (60, 2)), rng.uniform(0, 10, (60, 2))
    with pytest.raises(SolverError, match="numItermax"):
        otsil.transport(x, None, y, None, solver="exact", num_iter_max=5)

    def not_optimal(a, b, C, **options):
        return np.zeros((len(a), len(b))), {"result_code": 0, "warning": "not optimal"}

    monkeypatch.setattr(ot, "emd", not_optimal)
    with pytest.raises(SolverError, match="W1 network simplex failed: not optimal"):
        otsil.transport(x, None, y, None, p=1)
