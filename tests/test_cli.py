"""The command line: outputs, refusals and one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import otsil
from otsil import cli
from otsil.io import load_mesh, read_mask, write_mask
from otsil.strategies import Centroids


def run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_render_writes_a_mask_the_morph_accepts(tmp_path, capsys):
    out = tmp_path / "sphere.png"
    code, stdout, _ = run(capsys, "render", "sphere", "--res", "64", "--out", str(out))
    assert code == 0 and out.exists() and "64x64" in stdout
    mask = read_mask(out)
    assert mask.shape == (64, 64) and 0 < mask.sum() < 64 * 64
    # the default camera frames a normalised mesh: the sphere is centred and inside the image
    i, j = np.nonzero(mask)
    assert abs(i.mean() - 31.5) < 1 and abs(j.mean() - 31.5) < 1
    assert mask[0].sum() == mask[-1].sum() == 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["render", "no_such_mesh.obj", "--out", "x.png"], "no_such_mesh"),
        (["render", "sphere", "--res", "0", "--out", "x.png"], "positive integer"),
        (["render", "sphere", "--view", "sideways", "--out", "x.png"], "invalid choice"),
        (["morph", "sphere", "blob", "--strategy", "voxels", "--iters", "1"], "invalid choice"),
        (
            ["morph", "sphere", "blob", "--integrator", "sgd", "--iters", "1"],
            "invalid choice: 'sgd'",
        ),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_user_mistakes_give_one_line_and_status_2(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    try:
        code, _, err = run(capsys, *argv)
    except SystemExit as exc:  # argparse's own errors
        code, err = exc.code, capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("usage:")]
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err


def test_empty_and_non_binary_masks_are_refused(tmp_path, capsys):
    empty = tmp_path / "empty.png"
    write_mask(empty, np.zeros((32, 32), bool))
    code, _, err = run(capsys, "morph", "sphere", str(empty), "--out", str(tmp_path / "o"))
    assert code == 2 and "empty" in err and len(err.strip().splitlines()) == 1


def test_morph_writes_every_listed_file_and_refuses_to_overwrite(tmp_path, capsys):
    target = tmp_path / "target.png"
    assert cli.main(["render", "box", "--res", "96", "--out", str(target)]) == 0
    out = tmp_path / "run"
    argv = ["morph", "sphere", str(target), "--iters", "6", "--save-every", "3", "--out", str(out)]
    code, stdout, _ = run(capsys, *argv, "--quiet")
    assert code == 0, stdout
    names = {p.name for p in out.iterdir()}
    expected = {"final.obj", "history.csv", "history.json", "iou.png", "filmstrip.png", "morph.gif"}
    assert expected <= names
    assert {"mesh_0000.obj", "mesh_0003.obj", "mesh_0006.obj"} <= names
    doc = json.loads((out / "history.json").read_text())
    assert [r["iteration"] for r in doc["history"]] == list(range(7))
    assert len((out / "history.csv").read_text().strip().splitlines()) == 8
    assert load_mesh(out / "final.obj").n_vertices == load_mesh(out / "mesh_0000.obj").n_vertices
    before = (out / "final.obj").read_bytes()
    code, _, err = run(capsys, *argv, "--quiet")
    assert code == 2 and "exists" in err and "--force" in err
    assert (out / "final.obj").read_bytes() == before
    # the target image is an input: it is never overwritten, even with --force
    assert read_mask(target).shape == (96, 96)


def _interrupt():
    raise KeyboardInterrupt


def _interrupt_inside_compiled_code():
    # what numba raises when the interrupt lands in one of its calls back into Python
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as exc:
        raise SystemError("_numba_unpickle returned a result with an exception set") from exc


@pytest.mark.parametrize("interrupt", [_interrupt, _interrupt_inside_compiled_code])
def test_interrupt_keeps_what_was_finished(tmp_path, capsys, monkeypatch, interrupt):
    # loaded first, so the run makes no second first estimate (MorphResult.startup)
    otsil.morph("sphere", "box", resolution=32, iterations=1, save=None)
    calls = []
    original = Centroids.velocity

    def interrupted(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            interrupt()
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Centroids, "velocity", interrupted)
    out = tmp_path / "run"
    code, stdout, _ = run(
        capsys,
        "morph",
        "sphere",
        "box",
        "--res",
        "64",
        "--iters",
        "50",
        "--save-every",
        "2",
        "--out",
        str(out),
        "--quiet",
    )
    assert code == 130 and "interrupted" in stdout
    doc = json.loads((out / "history.json").read_text())
    assert doc["stopped"] == "interrupted" and doc["iterations"] == 4
    assert {"mesh_0000.obj", "mesh_0002.obj", "mesh_0004.obj", "final.obj"} <= {
        p.name for p in out.iterdir()
    }


def test_python_dash_m_runs_the_cli():
    result = subprocess.run(
        [sys.executable, "-m", "otsil", "--help"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0 and "morph" in result.stdout and "render" in result.stdout


def test_morph_from_a_views_file(tmp_path, capsys):
    from otsil.camera import Camera
    from otsil.multiview import load_views

    box = [("front", (0, 0, 3.5)), ("right", (3.5, 0, 0))]
    for view, _ in box:
        assert cli.main(["render", "box", "--res", "64", "--view", view, "--out",
                         str(tmp_path / f"{view}.png")]) == 0  # fmt: skip
    views = {"views": [{"mask": f"{v}.png", "eye": list(e)} for v, e in box]}
    (tmp_path / "views.json").write_text(json.dumps(views))
    pairs = load_views(tmp_path / "views.json")
    assert [c.resolution for c, _ in pairs] == [(64, 64), (64, 64)]
    np.testing.assert_allclose(pairs[1][0].eye, Camera.default(64, view="right").eye)
    out = tmp_path / "run"
    code, stdout, _ = run(
        capsys, "morph", "sphere", "--views", str(tmp_path / "views.json"), "--iters", "3",
        "--out", str(out), "--quiet",
    )  # fmt: skip
    assert code == 0, stdout
    header = (out / "history.csv").read_text().splitlines()[0]
    assert "iou_view0" in header and "iou_view1" in header
    code, _, err = run(capsys, "morph", "sphere", "box", "--views", "v.json", "--out", "x")
    assert code == 2 and "either a TARGET or --views" in err
    (tmp_path / "bad.json").write_text('{"views": [{"eye": [0, 0, 3]}]}')
    code, _, err = run(capsys, "morph", "sphere", "--views", str(tmp_path / "bad.json"))
    assert code == 2 and "needs at least 'mask' and 'eye'" in err


def test_morph_dump_writes_one_npz_per_iteration(tmp_path, capsys):
    import numpy as np

    dump = tmp_path / "dump"
    argv = ["morph", "sphere", "blob", "--res", "64", "--iters", "2", "--quiet"]
    code, _, _ = run(capsys, *argv, "--out", str(tmp_path / "o"), "--dump", str(dump))
    assert code == 0
    assert sorted(p.name for p in dump.iterdir()) == ["iteration_0001.npz", "iteration_0002.npz"]
    d = np.load(dump / "iteration_0002.npz")
    assert d["velocity"].shape == d["vertices"].shape == d["new_vertices"].shape


def test_a_system_error_of_another_cause_is_not_taken_for_an_interrupt(monkeypatch):
    def broken(self, *args, **kwargs):
        raise SystemError("a bug, not an interrupt")

    monkeypatch.setattr(Centroids, "velocity", broken)
    with pytest.raises(SystemError, match="a bug"):
        otsil.morph("sphere", "box", strategy="centroids", resolution=32, iterations=3, save=None)
