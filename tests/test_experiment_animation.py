"""The animation experiment (Fig. 3): its edit, its vertex-motion measure, and the quick run."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from otsil import shapes
from otsil.camera import Camera
from otsil.experiments.animation import vertex_motion
from otsil.mesh import Mesh

needs_data = pytest.mark.skipif(
    not os.environ.get("OTSIL_DATA_DIR"),
    reason="needs the benchmark meshes: set OTSIL_DATA_DIR (e.g. /work/shared/meshes)",
)


def test_vertex_motion_splits_by_the_projected_region():
    mesh = shapes.sphere(2)
    cam = Camera.default(64)
    uv, _ = cam.project(mesh.vertices)
    region = np.zeros((64, 64), bool)
    region[:, :32] = True  # the image's left half
    left = uv[:, 0] < 32
    moved = mesh.vertices.copy()
    moved[left] += [0.0, 0.3, 0.0]  # move only the vertices projecting into the region
    moved[~left] += [0.0, 0.0, 0.01]
    row = vertex_motion(mesh, Mesh(moved, mesh.faces), cam, region)
    diag = np.linalg.norm(mesh.vertices.max(0) - mesh.vertices.min(0))
    assert row["n_inside"] == left.sum() and row["n_outside"] == (~left).sum()
    assert row["outside_median"] == pytest.approx(0.01 / diag)
    assert row["outside_p95"] == pytest.approx(0.01 / diag)
    assert row["inside_median"] == pytest.approx(0.3 / diag)


@needs_data
def test_the_edit_raises_the_arm_and_touches_only_its_region():
    from otsil import data
    from otsil.experiments.animation import armadillo_edit
    from otsil.mesh import decimate, normalize

    mesh = normalize(decimate(data.load("armadillo"), 20_000))
    cam = Camera.default(128)
    mask, edited, touched = armadillo_edit(mesh, cam)
    assert np.array_equal(mask[~touched], edited[~touched])  # nothing outside the region changed
    changed = mask ^ edited
    assert changed.sum() > 0.03 * mask.sum()
    ii, jj = np.nonzero(changed)
    assert jj.max() < 64 and ii.max() < 64  # all of it in the upper left: the arm's quadrant
    # raised: the arm's pixels (left of the body) moved up, their mean row decreased
    arm_before, arm_after = np.nonzero(mask[:64, :50])[0], np.nonzero(edited[:64, :50])[0]
    assert arm_after.mean() < arm_before.mean() - 1


@needs_data
def test_animation_quick(tmp_path):
    from otsil.experiments import run_experiment
    from otsil.experiments.animation import QUICK

    run_experiment("animation", tmp_path, quick=True)
    for name in ["animation.json", "animation.csv", "animation.gif", "edit.png", "edited.png",
                 "filmstrip.png", "iou.png", "frames/frame_0000.png", "animation_select.csv",
                 "filmstrip_arm_vertices.png"]:  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    doc = json.loads((tmp_path / "animation.json").read_text())
    select = json.loads((tmp_path / "animation_select.json").read_text())["rows"]
    assert [r["strategy"] for r in doc["rows"]] == list(QUICK["methods"])
    assert len(select) == len(QUICK["methods"]) * len(QUICK["lr_grid"])
    for row in doc["rows"]:
        # each method runs at the one step of its selection marked chosen
        (pick,) = [r["lr"] for r in select if r["method"] == row["strategy"] and r["chosen"]]
        assert row["lr"] == pick and pick in QUICK["lr_grid"]
        assert len(doc["iou"][row["method"]]) == row["iterations"] + 1
    (pixel,) = [r for r in doc["rows"] if r["strategy"] == "pixels-w1"]
    assert pixel["final_iou"] > pixel["start_iou"]  # the mesh follows the edit
    # the arm moves more than the rest of the body
    assert pixel["inside_p95"] > 3 * pixel["outside_p95"] and pixel["n_outside"] > pixel["n_inside"]


def test_step_rule_takes_the_largest_monotone_improving_step():
    from otsil.experiments.animation import choose_step

    rising, overshoot = [0.90, 0.93, 0.95], [0.90, 0.96, 0.91]
    flat = [0.90, 0.90, 0.90]
    assert choose_step({0.01: rising, 0.1: rising, 0.3: overshoot}) == 0.1
    assert choose_step({0.01: rising, 0.3: rising}) == 0.3
    # a dip within the tolerance still counts as monotone; a flat curve does not improve
    assert choose_step({0.01: rising, 0.1: [0.90, 0.95, 0.9495], 0.3: flat}) == 0.1
    # nothing qualifies: the smallest step
    assert choose_step({0.03: overshoot, 0.01: flat, 0.3: overshoot}) == 0.01
