"""The integrators experiment (Fig. 5): the quick run writes its outputs and measures."""

from __future__ import annotations

import json
import os

import pytest

needs_data = pytest.mark.skipif(
    not os.environ.get("OTSIL_DATA_DIR"),
    reason="needs the benchmark meshes: set OTSIL_DATA_DIR (e.g. /work/shared/meshes)",
)


@needs_data
def test_integrators_quick(tmp_path):
    from otsil.experiments import run_experiment

    run_experiment("integrators", tmp_path, quick=True)
    for name in ["integrators.json", "integrators.csv", "iou.png", "final_meshes.png",
                 "filmstrip_pixels-w1,_Adam.png",
                 "filmstrip_centroids,_Large_Steps.png"]:  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    doc = json.loads((tmp_path / "integrators.json").read_text())
    rows = doc["rows"]
    assert {(r["strategy"], r["integrator"]) for r in rows} == {
        (s, i) for s in ("pixels-w1", "vertices", "centroids") for i in ("largesteps", "adam")
    }
    for r in rows:
        curve = doc["iou"][r["method"]]
        assert len(curve) == r["iterations"] + 1 and r["final_iou"] == curve[-1]
        assert curve[-1] > curve[0]  # every configuration moves Igea toward Lucy
        assert r["jaggedness"] >= 0 and r["self_intersections"] >= 0
        assert 0 < r["edge_ratio_p5"] <= r["edge_ratio_p50"] <= r["edge_ratio_p95"]
    assert len({r["target_jaggedness"] for r in rows}) == 1
