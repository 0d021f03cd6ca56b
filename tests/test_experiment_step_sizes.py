"""The step-sizes experiment: the baseline at two steps, each integrator at its best step."""

from __future__ import annotations

import json

from otsil.experiments import EXPERIMENTS, run_experiment
from otsil.experiments.step_sizes import BASELINE_METHODS, GRIDS, best_step


def test_best_step_is_the_highest_mean_iou_and_ties_take_the_smaller():
    rows = [{"lr": 0.3, "iou@1": 0.5, "iou@3": 0.9}, {"lr": 0.1, "iou@1": 0.8, "iou@3": 0.7},
            {"lr": 0.03, "iou@1": 0.1, "iou@3": 0.2}]  # fmt: skip
    assert best_step(rows, (1, 3)) == 0.1  # mean 0.75 beats 0.70
    assert best_step(rows, (3,)) == 0.3
    tie = [{"lr": 0.3, "iou@3": 0.5}, {"lr": 0.03, "iou@3": 0.5}]
    assert best_step(tie, (3,)) == 0.03


def test_step_sizes_quick(tmp_path, data_dir):
    summary = run_experiment("step-sizes", tmp_path, quick=True)
    base = json.loads((tmp_path / "step_sizes_baseline.json").read_text())
    assert [(r["method"].split(",")[0], r["lr"]) for r in base["rows"]] == [
        (m, lr) for lr in (0.03, 0.3) for m in BASELINE_METHODS
    ]
    rows = summary["integrators"]
    best = [r for r in rows if r["stage"] == "best"]
    assert len(best) == 6 and len([r for r in rows if r["stage"] == "select"]) == 18
    for r in best:  # the full run is at the step its own selection runs scored best
        sel = [s for s in rows if s["stage"] == "select" and s["strategy"] == r["strategy"]
               and s["integrator"] == r["integrator"]]  # fmt: skip
        assert r["lr"] in GRIDS[r["integrator"]]
        assert r["lr"] == best_step(sel, (1, 3))
    assert (tmp_path / "step_sizes_baseline.png").stat().st_size > 0
    assert "step-sizes" in EXPERIMENTS
