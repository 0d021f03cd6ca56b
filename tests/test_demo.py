"""The demo's run: what the README promises of it."""

import json

import numpy as np
import pytest

from otsil import load_mesh
from otsil.demo import DEMO, run_demo
from otsil.metrics import coverage_holes
from otsil.morph import prepare_target
from otsil.raster import rasterize_mask


@pytest.mark.slow
def test_the_demo_converges_with_no_hole_in_the_coverage(tmp_path):
    # issue 17: final IoU >= 0.98, no uncovered hole > 10 px farther than 2 px from the outline
    assert run_demo(tmp_path / "demo", quiet=True) == 0
    history = json.loads((tmp_path / "demo" / "history.json").read_text())["history"]
    iou = np.array([r["iou"] for r in history])
    assert iou[-1] >= 0.98
    assert len(iou) - 1 <= DEMO["iterations"]
    mask, camera = prepare_target(DEMO["target"], None, DEMO["resolution"], True)
    final = load_mesh(tmp_path / "demo" / "final.obj")
    holes = coverage_holes(rasterize_mask(final, camera), mask)
    assert holes.size == 0 or holes[0] <= 10, holes[:3]
