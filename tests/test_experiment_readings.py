"""The readings experiment: Fig. 2 and Fig. 4 under six named readings of Eq. 9–10."""

from __future__ import annotations

import json

from otsil.experiments import EXPERIMENTS, run_experiment
from otsil.experiments.readings import READINGS, verdicts


def row(reading, render, early, reach, final):
    return {"reading": reading, "render": render, "iou@10": early, "it_to_0.8": reach,
            "final_iou": final}  # fmt: skip


def test_verdicts_follow_the_claims():
    rows = [
        row("a", 128, 0.9, 12, 0.96),
        row("a", 256, 0.8, 30, 0.9),  # coarser faster
        row("b", 128, 0.7, None, 0.7),
        row("b", 256, 0.8, 60, 0.97),  # finer faster
        row("c", 128, 0.8, 40, 0.94),
        row("c", 256, 0.8, 45, 0.93),
    ]  # a tie is no claim
    v = {r["reading"]: r for r in verdicts(rows, 10, 100)}
    assert v["a"]["fig2_coarser_faster"] and v["a"]["fig4_0.8_in_50_and_0.95"]
    assert not v["b"]["fig2_coarser_faster"] and not v["b"]["fig4_0.8_in_50_and_0.95"]
    assert v["b"]["it_to_0.8_best"] == 60 and v["b"]["final_iou_best"] == 0.97
    assert not v["c"]["fig2_coarser_faster"]
    assert not v["c"]["fig4_0.8_in_50_and_0.95"]  # 0.8 in time, 0.95 never


def test_readings_quick(tmp_path, data_dir):
    summary = run_experiment("readings", tmp_path, quick=True)
    doc = json.loads((tmp_path / "readings.json").read_text())
    renders = doc["config"]["pixel_resolutions"]
    assert [(r["reading"], r["render"]) for r in doc["rows"]] == [
        (n, r) for n in READINGS for r in renders
    ]
    assert len(READINGS) <= 6 and (tmp_path / "readings_iou.png").stat().st_size > 0
    for r in summary["rows"]:
        curve = doc["iou"][r["method"]]
        assert len(curve) == doc["config"]["iterations"] + 1
        assert curve[-1] > curve[0], r["method"]  # every reading moves towards the target
    assert [v["reading"] for v in summary["verdicts"]] == list(READINGS)
    assert (tmp_path / "readings_verdicts.csv").stat().st_size > 0
    assert "readings" in EXPERIMENTS
