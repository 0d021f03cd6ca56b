"""The disjoint experiment's quick version: every strategy and the baseline from no overlap."""

from __future__ import annotations

import json

import numpy as np
import pytest

from otsil import Camera, shapes
from otsil.experiments import EXPERIMENTS, run_experiment
from otsil.experiments.disjoint import METHODS, place_apart
from otsil.raster import rasterize_mask


def test_place_apart_leaves_a_gap_of_empty_columns():
    camera = Camera.default(64)
    s, t = place_apart(shapes.sphere(2), shapes.box(), camera, gap=0.1)
    ms, mt = rasterize_mask(s, camera), rasterize_mask(t, camera)
    cs, ct = np.flatnonzero(ms.any(axis=0)), np.flatnonzero(mt.any(axis=0))
    assert ms.any() and mt.any() and cs[0] - ct[-1] - 1 >= 0.1 * 64
    assert not (ms & mt).any()
    with pytest.raises(ValueError, match="apart"):
        place_apart(shapes.sphere(2), shapes.box(), camera, gap=0.9)


def test_disjoint_quick(tmp_path, data_dir):
    summary = run_experiment("disjoint", tmp_path, quick=True)
    doc = json.loads((tmp_path / "disjoint.json").read_text())
    assert [r["method"] for r in doc["rows"]] == list(METHODS)
    for m in METHODS:
        assert (tmp_path / f"disjoint_filmstrip_armadillo-suzanne_{m}.png").stat().st_size > 0
    assert (tmp_path / "disjoint_iou_armadillo-suzanne.png").stat().st_size > 0
    rows = {r["method"]: r for r in summary["rows"]}
    curves = doc["iou"]["armadillo-suzanne"]
    for m in METHODS:
        assert curves[m][0] == 0.0, m  # the silhouettes start apart
        assert rows[m]["final_iou"] == curves[m][-1]
        assert rows[m]["start_self_intersections"] == 0 and rows[m]["closed"]
    # the paper's argument: transport moves the shape across the gap, the baseline cannot
    for m in ("pixels-w1", "pixels", "vertices", "centroids"):
        assert rows[m]["moved"] and rows[m]["final_iou"] > 0.2, m
    assert not rows["diffrast"]["moved"] and rows["diffrast"]["final_iou"] == 0.0
    assert "disjoint" in EXPERIMENTS
