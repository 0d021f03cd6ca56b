"""Run records and CLI conventions: run.json, best.obj, the pictures, --help, --version."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from otsil import __version__, cli
from otsil.camera import Camera
from otsil.io import load_mesh, read_mask, write_mask
from otsil.metrics import iou
from otsil.raster import rasterize_mask
from otsil.report import evenly_spaced

ROOT = Path(__file__).resolve().parent.parent


def run(capsys, *argv):
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """One small morph to a mask file, shared by the tests that read its outputs."""
    d = tmp_path_factory.mktemp("run")
    target = d / "target.png"
    y, x = np.mgrid[:48, :48] + 0.5
    write_mask(target, ((x - 30) / 14) ** 2 + ((y - 22) / 9) ** 2 < 1)  # an off-centre ellipse
    out = d / "out"
    argv = ["morph", "sphere", str(target), "--iters", "7", "--save-every", "2", "--out",
            str(out), "--quiet", "--strategy", "vertices"]  # fmt: skip
    code = cli.main(argv)
    assert code == 0
    return target, out, argv


def test_run_json_records_inputs_settings_versions_and_files(finished_run):
    target, out, argv = finished_run
    doc = json.loads((out / "run.json").read_text())
    assert doc["command"] == ["otsil", *argv]
    roles = {e["role"]: e for e in doc["inputs"]}
    assert roles["SOURCE"] == {"role": "SOURCE", "name": "sphere", "kind": "built-in shape"}
    assert roles["TARGET"]["path"] == str(target.resolve())
    assert roles["TARGET"]["sha256"] == hashlib.sha256(target.read_bytes()).hexdigest()
    settings = doc["settings"]
    assert settings["strategy"]["name"] == "vertices" and settings["strategy"]["options"]
    assert settings["integrator"]["name"] == "largesteps"
    assert "lr" in settings["integrator"]["options"]
    assert settings["resolution"] == [48, 48] and settings["view"] == "front"
    assert doc["otsil"] == __version__ and doc["versions"]["numpy"] == np.__version__
    assert doc["machine"]["cpus"] >= 1
    written = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert set(doc["files"]) == written - {"run.json"}
    assert {"mesh_0000.obj", "mesh_0006.obj", "mesh_0007.obj", "best.obj"} <= set(doc["files"])
    assert doc["status"] == "iterations" and doc["iterations"] == 7
    # loading on first use (cold solvers, kernels) is recorded apart from the history
    startup = json.loads((out / "history.json").read_text())["startup_seconds"]
    assert doc["startup_seconds"] == startup >= 0.0


def test_best_obj_is_the_best_iterations_mesh(finished_run):
    target, out, _ = finished_run
    doc = json.loads((out / "run.json").read_text())
    history = json.loads((out / "history.json").read_text())["history"]
    ious = [r["iou"] for r in history]
    assert doc["best_iou"] == max(ious) and doc["best_iteration"] == int(np.argmax(ious))
    mask = read_mask(target)
    best = rasterize_mask(load_mesh(out / "best.obj"), Camera.default(48))
    assert iou(best, mask) == pytest.approx(max(ious), abs=1e-12)
    final = rasterize_mask(load_mesh(out / "final.obj"), Camera.default(48))
    assert iou(final, mask) == pytest.approx(ious[-1], abs=1e-12)


def test_gif_has_one_labelled_frame_per_saved_iteration(finished_run):
    _, out, _ = finished_run
    saved = sorted(int(p.stem.split("_")[1]) for p in out.glob("mesh_*.obj"))
    assert saved == [0, 2, 4, 6, 7]
    with Image.open(out / "morph.gif") as gif:
        assert gif.n_frames == len(saved)
        durations, bands = [], []
        for k in range(gif.n_frames):
            gif.seek(k)
            durations.append(gif.info["duration"])
            frame = np.asarray(gif.convert("L"))
            bands.append(frame[: frame.shape[0] - 256])  # the label band above the 256² render
    assert durations[-1] > durations[0] >= 200  # slow enough to read; the end is held
    assert all((band < 128).any() for band in bands)  # text was drawn in every band
    assert not np.array_equal(bands[0], bands[1])  # and it differs per frame


@pytest.mark.parametrize(
    "saved",
    [list(range(0, 101, 10)), [0, 10, 20, 30, 37], [0, 1], list(range(0, 201, 25)), [0, 5, 6]],
)
def test_filmstrip_frames_are_evenly_spaced(saved):
    picks = evenly_spaced(saved)
    assert picks[0] == saved[0] and picks[-1] == saved[-1] and set(picks) <= set(saved)
    assert len(picks) <= 7 and picks == sorted(set(picks))
    if len(picks) > 2:
        gaps = np.diff(picks)
        spacing = (saved[-1] - saved[0]) / (len(picks) - 1)
        assert np.all(np.abs(gaps - spacing) <= 0.2 * spacing), picks
    if saved == list(range(0, 101, 10)):
        assert picks == [0, 20, 40, 60, 80, 100]  # the old pick was 0 20 30 50 70 80 100


def test_last_line_says_why_the_run_stopped(tmp_path, capsys):
    code, out, _ = run(capsys, "morph", "sphere", "blob", "--res", "32", "--iters", "3",
                       "--out", str(tmp_path / "o"), "--quiet")  # fmt: skip
    assert code == 0
    assert out.splitlines()[-1] == "stopped: reached 3 iterations"
    code, out, _ = run(capsys, "morph", "sphere", "sphere", "--res", "32", "--iters", "50",
                       "--target-iou", "0.5", "--out", str(tmp_path / "p"), "--quiet")  # fmt: skip
    assert code == 0
    assert out.splitlines()[-1] == "stopped: reached the target IoU after 1 iteration"


def test_version_and_help_show_defaults_and_choices(capsys):
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"otsil {__version__}"
    code, out, _ = run(capsys, "morph", "--help")
    assert code == 0
    text = " ".join(out.split())
    for shown in ["(default: 100)", "(default: 10)", "(default: largesteps)",
                  "{adam,gd,largesteps}", "{rim,facing,mean}",
                  "{front,back,left,right,top,bottom}", "(default: 1024;"]:  # fmt: skip
        assert shown in text, shown
    assert "(default: None)" not in text and "(default: False)" not in text


def test_abbreviations_are_not_guessed(tmp_path, capsys):
    mask = tmp_path / "left.png"
    assert cli.main(["render", "box", "--res", "32", "--view", "left", "--out", str(mask)]) == 0
    capsys.readouterr()
    code, _, err = run(capsys, "morph", "box", str(mask), "--vie", "left", "--out", str(tmp_path))
    assert code == 2 and "unrecognized arguments: --vie" in err  # not read as --views


def test_morph_view_matches_a_side_render(tmp_path, capsys):
    """A mask rendered from the left is the box's own silhouette only with --view left."""
    from otsil.shapes import box

    mask = tmp_path / "left.png"
    b = box((0.4, 1.0, 1.6))  # thin in x, long in z: front and left silhouettes differ
    from otsil.io import save_mesh

    save_mesh(b, tmp_path / "b.obj")
    assert cli.main(["render", str(tmp_path / "b.obj"), "--res", "48", "--view", "left",
                     "--out", str(mask)]) == 0  # fmt: skip
    ious = {}
    for view in ("front", "left"):
        out = tmp_path / view
        code, _, _ = run(capsys, "morph", str(tmp_path / "b.obj"), str(mask), "--view", view,
                         "--iters", "1", "--out", str(out), "--quiet")  # fmt: skip
        assert code == 0
        ious[view] = json.loads((out / "history.json").read_text())["history"][0]["iou"]
    assert ious["left"] == 1.0 and ious["front"] < 0.7


def test_no_tqdm_notebook_import_without_progress():
    code = (
        "import sys, otsil\n"
        "otsil.morph('sphere', 'blob', iterations=1, resolution=32, progress=False)\n"
        "print(sorted(m for m in sys.modules if m.startswith(('tqdm.auto', 'tqdm.notebook',"
        " 'ipywidgets'))))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert result.stdout.strip() == "[]", result.stdout
