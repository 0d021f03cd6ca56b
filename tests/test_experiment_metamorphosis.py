"""The metamorphosis experiment's quick version (Fig. 4 at 128², decimated Armadillo)."""

from __future__ import annotations

import csv
import json

import numpy as np

from otsil.experiments import EXPERIMENTS, run_experiment

METHODS = ["pixels-w1", "pixels", "vertices", "centroids", "diffrast"]  # W1 (paper), W2 (default)


def test_metamorphosis_quick_writes_sane_outputs(tmp_path, data_dir):
    summary = run_experiment("metamorphosis", tmp_path, quick=True)
    names = ["metamorphosis.json", "metamorphosis.csv", "metamorphosis_iou.png",
             "metamorphosis_quality.png", "metamorphosis_quality.csv"]  # fmt: skip
    names += [f"metamorphosis_filmstrip_{m}.png" for m in METHODS]
    for name in names:
        assert (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.glob(".*.part*"))  # no temporary file left behind

    doc = json.loads((tmp_path / "metamorphosis.json").read_text())
    rows = {r["method"]: r for r in doc["rows"]}
    assert sorted(rows) == sorted(METHODS)
    with open(tmp_path / "metamorphosis.csv") as fh:
        assert [r["method"] for r in csv.DictReader(fh)] == METHODS
    iterations = doc["config"]["iterations"]
    for m in METHODS:
        curve = np.array(doc["iou"][m])
        assert len(curve) == iterations + 1 and np.all((curve >= 0) & (curve <= 1))
        assert curve[-1] > curve[0] + 0.1, m  # every method moves towards the target
        r = rows[m]
        assert r["iou@25"] == curve[25] and r["final_iou"] == curve[-1]
        first = r["it_to_0.8"]
        if first is None:
            assert curve.max() < 0.8
        else:
            assert curve[first] >= 0.8 and np.all(curve[:first] < 0.8)
        assert r["wall_s"] > 0 and r["cpu_s"] > 0 and r["iterations"] == iterations
        assert 0 <= r["collapsed_share"] <= 1 and r["self_intersections"] >= 0
        assert r["start_self_intersections"] == 0 and r["closed"]
        assert r["edge_ratio_p5"] <= r["edge_ratio_p50"] <= r["edge_ratio_p95"]
        assert 0 < r["outside_share"] < 1  # Armadillo's limbs start outside Suzanne
    # the measures at every saved iteration, the start being untouched
    over_time = summary["quality"]
    starts = [q for q in over_time if q["iteration"] == 0]
    assert len(starts) == len(METHODS)
    assert all(q["collapsed_share"] == 0 and q["edge_ratio_p50"] == 1 for q in starts)
    assert "metamorphosis" in EXPERIMENTS
