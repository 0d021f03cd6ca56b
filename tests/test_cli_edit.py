"""``otsil edit-mask`` and ``otsil animate``: outputs, refusals, one-line errors, interruption."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest

from otsil import cli
from otsil.edit import rotate_region, warp_points
from otsil.io import load_mesh, read_mask, write_mask
from otsil.strategies import Hybrid, Pixels, PixelsW1, PixelsW2


def run(capsys, *argv):
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def bar_mask(shape=(64, 64)):
    m = np.zeros(shape, bool)
    m[28:36, 12:52] = True
    return m


def test_edit_mask_rotate_matches_the_library_and_refuses_to_overwrite(tmp_path, capsys):
    src, out = tmp_path / "in.png", tmp_path / "out.png"
    write_mask(src, bar_mask())
    code, stdout, _ = run(capsys, "edit-mask", str(src), "--out", str(out),
                          "--rotate", "32,32,45,20,6")  # fmt: skip
    assert code == 0 and "pixels changed" in stdout
    expected = rotate_region(bar_mask(), (32, 32), 45, 20, 6)
    assert np.array_equal(read_mask(out), expected) and not np.array_equal(expected, bar_mask())
    before = out.read_bytes()
    code, _, err = run(capsys, "edit-mask", str(src), "--out", str(out), "--rotate", "32,32,9,20")
    assert code == 2 and "exists" in err and "--force" in err and out.read_bytes() == before
    code, _, _ = run(capsys, "edit-mask", str(src), "--out", str(out), "--rotate", "32,32,9,20",
                     "--force")  # fmt: skip
    assert code == 0 and np.array_equal(read_mask(out), rotate_region(bar_mask(), (32, 32), 9, 20))


def test_edit_mask_box_turns_only_the_part_inside(tmp_path, capsys):
    src, out = tmp_path / "in.png", tmp_path / "out.png"
    write_mask(src, bar_mask())
    code, _, _ = run(capsys, "edit-mask", str(src), "--out", str(out), "--rotate",
                     "32,32,-60,30,5", "--box", "0,0,32,64")  # fmt: skip
    assert code == 0
    edited = read_mask(out)
    assert np.array_equal(edited[:, 40:], bar_mask()[:, 40:])  # the right half is kept
    assert edited[:28, :32].any()  # the left half turned up (clockwise on screen)


def test_edit_mask_warp_matches_the_library(tmp_path, capsys):
    src, out = tmp_path / "in.png", tmp_path / "out.png"
    write_mask(src, bar_mask())
    pairs = "14,32:14,20; 50,32:50,32;32,32:32,32"
    code, _, _ = run(capsys, "edit-mask", str(src), "--out", str(out), "--warp", pairs,
                     "--method", "piecewise-affine")  # fmt: skip
    assert code == 0
    expected = warp_points(bar_mask(), [[14, 32], [50, 32], [32, 32]],
                           [[14, 20], [50, 32], [32, 32]], method="piecewise-affine")  # fmt: skip
    assert np.array_equal(read_mask(out), expected) and expected[20, 14]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rotate", "32,32,45"], "PX,PY,ANGLE,RADIUS"),
        (["--rotate", "32,32,45,nan"], "PX,PY,ANGLE,RADIUS"),
        (["--rotate", "99,32,45,10"], "outside"),
        (["--rotate", "32,32,45,-3"], "radius"),
        (["--rotate", "32,32,45,10", "--box", "5,5,1,1"], "X0 < X1"),
        (["--box", "0,0,9,9", "--warp", "1,1:2,2"], "give --rotate too"),
        (["--warp", "1,1:2,2;3,3"], "source:destination"),
        (["--warp", "1,1:2,2", "--method", "cage"], "invalid choice: 'cage'"),
        (["--warp", "1,1:2,99"], "outside"),
        (["--rotate", "32,32,45,10", "--warp", "1,1:2,2"], "not allowed with"),
        ([], "one of the arguments"),
    ],
)
def test_edit_mask_mistakes_give_one_line_and_status_2(tmp_path, capsys, args, message):
    src = tmp_path / "in.png"
    write_mask(src, bar_mask())
    code, _, err = run(capsys, "edit-mask", str(src), "--out", str(tmp_path / "o.png"), *args)
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("usage:")]
    assert code == 2 and len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "o.png").exists()


def test_edit_mask_refuses_a_missing_or_grey_input(tmp_path, capsys):
    code, _, err = run(capsys, "edit-mask", str(tmp_path / "nope.png"), "--out",
                       str(tmp_path / "o.png"), "--rotate", "1,1,1,1")  # fmt: skip
    assert code == 2 and "nope.png" in err and "Traceback" not in err
    empty = tmp_path / "empty.png"
    write_mask(empty, np.zeros((16, 16), bool))
    code, _, err = run(capsys, "edit-mask", str(empty), "--out", str(tmp_path / "o.png"),
                       "--rotate", "8,8,10,4")  # fmt: skip
    assert code == 2 and "empty" in err


def render_and_edit(tmp_path, capsys, res=96):
    """A sphere's silhouette, shifted right by a tenth of the image (one-point warp)."""
    mask = tmp_path / "sphere.png"
    assert run(capsys, "render", "sphere", "--res", str(res), "--out", str(mask))[0] == 0
    edited = tmp_path / "edited.png"
    c = res / 2
    code, _, _ = run(capsys, "edit-mask", str(mask), "--out", str(edited), "--warp",
                     f"{c},{c}:{c + res / 10},{c}")  # fmt: skip
    assert code == 0
    return mask, edited


def test_animate_writes_frames_gif_and_history_and_follows_the_edit(tmp_path, capsys):
    mask, edited = render_and_edit(tmp_path, capsys)
    out = tmp_path / "anim"
    code, stdout, _ = run(capsys, "animate", "sphere", str(edited), "--out", str(out), "--iters",
                          "6", "--save-every", "3", "--frame-res", "48", "--lr", "0.05",
                          "--quiet")  # fmt: skip
    assert code == 0, stdout
    frames = sorted(p.name for p in (out / "frames").iterdir())
    assert frames == ["frame_0000.png", "frame_0003.png", "frame_0006.png"]
    assert iio.imread(out / "frames" / "frame_0003.png").shape == (48, 48, 3)
    gif = iio.imread(out / "animation.gif", index=None)
    assert gif.shape[0] == 3
    doc = json.loads((out / "history.json").read_text())
    ious = [r["iou"] for r in doc["history"]]
    assert len(ious) == 7 and all(np.diff(ious) > 0)  # the sphere follows the edit
    assert ious[-1] > ious[0] + 0.1
    assert load_mesh(out / "final.obj").n_faces > 0
    code, _, err = run(capsys, "animate", "sphere", str(edited), "--out", str(out), "--iters", "1")
    assert code == 2 and "--force" in err


def test_animate_mistakes_give_one_line(tmp_path, capsys):
    _, edited = render_and_edit(tmp_path, capsys, res=32)
    for args, message in [
        (["no_such_mesh.obj", str(edited)], "no_such_mesh"),
        (["sphere", str(tmp_path / "nope.png")], "nope.png"),
        (["sphere", str(edited), "--strategy", "voxels"], "invalid choice"),
        (["sphere", str(edited), "--integrator", "sgd"], "invalid choice: 'sgd'"),
        (["sphere", str(edited), "--fps", "0"], "expected 1 to 50"),
    ]:
        code, _, err = run(capsys, "animate", *args, "--out", str(tmp_path / "o"), "--quiet")
        lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("usage:")]
        assert code == 2 and len(lines) == 1 and message in lines[0], err
        assert not (tmp_path / "o").exists()  # refused before anything is written


def test_animate_interrupted_keeps_the_frames_so_far(tmp_path, capsys, monkeypatch):
    _, edited = render_and_edit(tmp_path, capsys, res=48)
    calls = []
    original = Hybrid.velocity

    def interrupted(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Hybrid, "velocity", interrupted)
    out = tmp_path / "anim"
    code, stdout, _ = run(capsys, "animate", "sphere", str(edited), "--out", str(out), "--iters",
                          "50", "--save-every", "1", "--frame-res", "32", "--quiet")  # fmt: skip
    assert code == 130 and "interrupted" in stdout
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        f"frame_{i:04d}.png" for i in range(4)
    ]
    assert (out / "animation.gif").exists() and (out / "final.obj").exists()
    assert json.loads((out / "history.json").read_text())["iterations"] == 3


@pytest.mark.parametrize(
    ("argv", "expected", "cls"),
    [
        (["--strategy", "pixels-w1"], None, PixelsW1),  # at the edit's size: no pooled target
        (["--strategy", "pixels-w1", "--pixel-res", "24"], 24, PixelsW1),
        (["--strategy", "pixels", "--pixel-res", "24"], 24, Pixels),
        (["--strategy", "pixels-w2"], None, PixelsW2),
    ],
)
def test_animate_renders_the_pixel_strategy_at_the_edit_size_unless_told(
    tmp_path, capsys, monkeypatch, argv, expected, cls
):
    _, edited = render_and_edit(tmp_path, capsys, res=48)
    seen = []
    original = Pixels.velocity

    def spy(self, *args, **kwargs):
        seen.append((type(self), self.resolution))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Pixels, "velocity", spy)
    code, _, _ = run(capsys, "animate", "sphere", str(edited), "--out", str(tmp_path / "a"),
                     "--iters", "1", "--frame-res", "16", "--quiet", *argv)  # fmt: skip
    assert code == 0 and seen == [(cls, expected)]


def test_animate_defaults_are_the_hybrid_strategy_without_remeshing(tmp_path, capsys, monkeypatch):
    """otsil animate's defaults: the hybrid strategy, Large Steps at 0.1, faces kept.

    ``otsil.morph`` with the same strategy remeshes after iteration 10 (checked here, so the
    test can fail); the animation must not.
    """
    from otsil import morph
    from otsil.camera import Camera
    from otsil.data import resolve_mesh

    _, edited = render_and_edit(tmp_path, capsys, res=48)
    seen = []
    original = Hybrid.velocity

    def spy(self, *args, **kwargs):
        seen.append(type(self))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Hybrid, "velocity", spy)
    out = tmp_path / "anim"
    code, _, _ = run(capsys, "animate", "sphere", str(edited), "--out", str(out), "--iters", "11",
                     "--frame-res", "16", "--save-every", "11", "--quiet")  # fmt: skip
    assert code == 0 and seen and set(seen) == {Hybrid}
    record = json.loads((out / "run.json").read_text())["settings"]
    assert record["strategy"]["name"] == "hybrid" and record["remesh"] is False
    assert record["integrator"]["name"] == "largesteps"
    assert record["integrator"]["options"]["lr"] == 0.1  # a third of its own, for an edit
    sphere = resolve_mesh("sphere")
    assert np.array_equal(load_mesh(out / "final.obj").faces, sphere.faces)
    target = read_mask(edited)
    remeshed = morph(sphere, target, Camera.default(48), iterations=11, save=None)
    assert remeshed.mesh.faces.shape != sphere.faces.shape  # the library's default remeshes
