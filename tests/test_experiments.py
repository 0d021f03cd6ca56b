"""Quick versions of the experiments run in CI."""

from __future__ import annotations

import json

import pytest

from otsil.experiments import EXPERIMENTS, run_experiment


def test_shape_from_silhouettes_quick(tmp_path):
    run_experiment("shape-from-silhouettes", tmp_path, quick=True)
    for name in ["shape_from_silhouettes.json", "shape_from_silhouettes.csv",
                 "held_out_iou.png", "recovered.png"]:  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0
    rows = json.loads((tmp_path / "shape_from_silhouettes.json").read_text())["rows"]
    hull = {r["views"]: r for r in rows if r["method"] == "visual hull"}
    # more views carve a tighter hull: better on held-out views and closer to the truth
    assert hull[4]["held_out_iou"] > hull[1]["held_out_iou"]
    assert hull[4]["chamfer"] < hull[1]["chamfer"]
    assert all(0 <= r["held_out_iou"] <= 1 and r["chamfer"] > 0 for r in rows)
    # four silhouettes pin the shape down better than one, for the morph too
    otsil = {r["views"]: r for r in rows if r["method"] == "otsil (rim)"}
    assert otsil[4]["held_out_iou"] > otsil[1]["held_out_iou"] + 0.1
    assert otsil[4]["chamfer"] < otsil[1]["chamfer"]


def test_unknown_experiment_is_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiment("nope", tmp_path)
    assert "shape-from-silhouettes" in EXPERIMENTS
