"""The resolution experiment's quick version (Fig. 2 at 128²)."""

from __future__ import annotations

import json

import numpy as np

from otsil.experiments import run_experiment
from otsil.experiments.resolution import QUICK


def test_resolution_quick_writes_sane_outputs(tmp_path, data_dir):
    run_experiment("resolution", tmp_path, quick=True)
    for name in ["resolution.json", "resolution.csv", "resolution_iou.png"]:
        assert (tmp_path / name).stat().st_size > 0, name
    doc = json.loads((tmp_path / "resolution.json").read_text())
    rows = doc["rows"]
    names = ("pixels-w1", "vertices", "centroids")
    groups = {g: [r for r in rows if r["group"] == g] for g in names}
    assert [r["setting"] for r in groups["pixels-w1"]] == list(QUICK["pixel_resolutions"])
    for g in ("vertices", "centroids"):
        faces = [r["n_faces"] for r in groups[g]]
        # base, 1x, 2x tessellation: each level has four times the faces
        assert faces == [QUICK["base_faces"], 4 * QUICK["base_faces"], 16 * QUICK["base_faces"]]
    assert len(rows) == 9
    for r in rows:
        curve = np.array(doc["iou"][r["method"]])
        assert len(curve) == QUICK["iterations"] + 1
        assert np.all((curve >= 0) & (curve <= 1))
        assert curve[-1] > curve[0] + 0.1, r["method"]  # IoU rises
        assert r["final_iou"] == curve[-1] and r["iou@10"] == curve[10]
        assert r["wall_s"] > 0 and r["cpu_s"] > 0
