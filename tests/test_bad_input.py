"""Hostile input, CLI and API: every case ends in a defined result, never a traceback.

Each CLI case runs ``otsil.cli.main(argv)`` in-process on tiny inputs (16-64
pixel masks, two-iteration runs) and checks the exit status, that stderr
names the problem and the fix in one line (or warns, for an accepted run),
that no traceback is printed, and that no input changed (SHA-256 of every
file in the inputs folder before and after). The API cases check the
exception type and message the same way; a few cases run ``python -m otsil``
as a real process.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import otsil
from otsil import cli
from otsil.camera import Camera
from otsil.io import atomic_path, load_mesh, read_mask, write_mask
from otsil.metrics import check_target_mask
from otsil.morph import morph
from otsil.multiview import load_views
from otsil.strategies import Centroids

sys.path.insert(0, str(Path(__file__).parent))
from _bad_inputs import disc, make_inputs  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("inputs")
    make_inputs(d)
    return d


def _checksums(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def run_cli(capsys, argv: list[str]) -> tuple[int, str, str]:
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse's own errors and --version
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


# --------------------------------------------------------------------------- CLI cases
# (argv, exit status, fragments the one stderr line must hold: the problem and the fix).
# "{out}" is a fresh output path; other names are files of tests/_bad_inputs.py.
M = ["morph", "sphere"]
Q = ["--out", "{out}", "--iters", "2", "--quiet"]
REFUSED = [
    # target masks
    (M + ["tiny.png", *Q], ["8x8", "minimum of 16x16", "larger mask"]),
    (M + ["one.png", *Q], ["1x1", "minimum of 16x16"]),
    (M + ["empty.png", *Q], ["empty", "no foreground", "check the image"]),
    (M + ["huge.png", *Q], ["196,000,000 pixels", "8192", "save it at most"]),
    (M + ["big.png", *Q], ["9000x9000", "limit of 8192", "GB of memory", "save it at most"]),
    (M + ["corrupt.png", *Q], ["corrupt.png", "not an image", "give a PNG"]),
    (M + ["text.png", *Q], ["text.png", "not an image", "give a PNG"]),
    (M + ["float.tif", *Q], ["floating-point", "save the mask as 8- or 16-bit"]),
    (M + ["folder.png", *Q], ["folder.png is not a file", "give the path"]),
    (M + ["nope.png", *Q], ["nope.png does not exist", "check the path"]),
    # source meshes
    (["morph", "zero.obj", "disc.png", *Q], ["vertex index 0", "counts vertices from 1", "add 1"]),
    (["morph", "points.obj", "disc.png", *Q], ["no triangle faces", "give a triangle mesh"]),
    (["morph", "empty.obj", "disc.png", *Q], ["no triangle faces", "give a triangle mesh"]),
    (["morph", "nan.obj", "disc.png", *Q], ["NaN", "clean the mesh"]),
    (["morph", "range.obj", "disc.png", *Q], ["out of bounds", "corrupt"]),
    (["morph", "trunc.off", "disc.png", *Q], ["announces 8 vertices and 12 faces", "truncated"]),
    (["morph", "trunc.ply", "disc.png", *Q], ["announces 8 vertices and 12 faces", "re-export"]),
    (["morph", "trunc_bin.ply", "disc.png", *Q], ["unexpected length", "corrupt"]),
    (["morph", "mesh.xyz", "disc.png", *Q], ["unknown mesh format (.xyz)", "use one of"]),
    (["morph", "garbage.stl", "disc.png", *Q], ["no triangle faces", "give a triangle mesh"]),
    (["morph", "nosuchmesh", "disc.png", *Q], ["'nosuchmesh' is neither", "one of: sphere"]),
    (M + ["nosuchmesh", *Q], ["'nosuchmesh' is neither", "give a path"]),
    # sizes
    (M + ["blob", "--res", "100000", *Q], ["100000x100000", "745.5 GB", "--res between 16"]),
    (M + ["blob", "--res", "9000", *Q], ["limit of 8192", "--res between 16 and 8192"]),
    (M + ["blob", "--res", "1", *Q], ["1x1", "minimum of 16x16", "--res between 16"]),
    (M + ["blob", "--res", "15", *Q], ["15x15", "minimum of 16x16", "--res between 16"]),
    (M + ["blob", "--res", "0", *Q], ["--res", "positive integer", "--help"]),
    (M + ["blob", "--res", "abc", *Q], ["--res", "positive integer", "--help"]),
    (["render", "sphere", "--res", "1", "--out", "{out}.png"], ["minimum of 16x16", "--res"]),
    (["render", "sphere", "--res", "100000", "--out", "{out}.png"], ["GB of memory", "--res"]),
    (["render", "sphere", "--res", "20000", "--out", "{out}.png"], ["limit of 8192", "--res"]),
    # options
    (M + ["disc.png", "--view", "sideways", *Q], ["invalid choice: 'sideways'", "choose from"]),
    (M + ["disc.png", "--vie", "left", *Q], ["unrecognized arguments: --vie", "--help"]),
    (M + ["disc.png", "--vi", "left", *Q], ["unrecognized arguments: --vi", "--help"]),
    (M + ["disc.png", "--combine", "max", *Q], ["invalid choice: 'max'", "choose from"]),
    (M + ["disc.png", "--integrator", "sgd", *Q], ["invalid choice: 'sgd'", "choose from"]),
    (M + ["disc.png", "--strategy", "voxels", *Q], ["invalid choice: 'voxels'", "choose from"]),
    (M + ["disc.png", "--iters", "-3", "--out", "{out}"], ["--iters", "positive integer"]),
    (M + ["disc.png", "--iters", "0", "--out", "{out}"], ["--iters", "positive integer"]),
    (M + ["disc.png", "--iters", "lots", "--out", "{out}"], ["--iters", "'lots'"]),
    (M + ["disc.png", "--target-iou", "1.5", *Q], ["--target-iou", "(0, 1]"]),
    (M + ["disc.png", "--target-iou", "nan", *Q], ["--target-iou", "(0, 1]"]),
    (M + ["disc.png", "--target-iou", "-0.2", *Q], ["--target-iou", "(0, 1]"]),
    (M + ["disc.png", "--save-every", "0", *Q], ["--save-every", "positive integer"]),
    (M + ["disc.png", "--frobnicate", *Q], ["unrecognized arguments: --frobnicate", "--help"]),
    (["morph", "sphere", *Q], ["give either a TARGET or --views"]),
    (M + ["disc.png", "--views", "good.json", *Q], ["either a TARGET or --views"]),
    (M + ["--views", "good.json", "--view", "left", *Q], ["--view picks", "drop --view"]),
    (["frobnicate"], ["invalid choice: 'frobnicate'", "--help"]),
    (["morph"], ["the following arguments are required: source", "--help"]),
    # output paths
    (M + ["disc.png", "--out", "disc.png"], ["disc.png: file exists", "give a folder name"]),
    (M + ["disc.png", "--out", "box.obj"], ["box.obj: file exists", "not a folder"]),
    (["render", "sphere", "--res", "32", "--out", "disc.png"], ["file exists", "--force"]),
    (["render", "sphere", "--res", "32", "--out", "{out}.jpg"], ["written as PNG", ".png"]),
    (["render", "sphere", "--res", "32", "--out", "folder.png"], ["is a directory", "file name"]),
    (["render", "sphere", "--res", "32", "--out", "nodir/x.png"], ["does not exist", "create"]),
    (["demo", "--out", "disc.png"], ["file exists", "give a folder name"]),
    (["animate", "sphere", "disc.png", "--out", "disc.png"], ["file exists", "folder name"]),
    (["experiment", "frob", "--out", "{out}"], ["invalid choice: 'frob'", "choose from"]),
    # views files: schema
    (M + ["--views", "ortho_string.json", *Q], ["view 0", "'orthographic'", "JSON boolean"]),
    (M + ["--views", "ortho_int.json", *Q], ["view 0", "'orthographic'", "got 0"]),
    (M + ["--views", "fovy.json", *Q], ["view 0", "unknown key 'fovy'", "valid keys are mask"]),
    (M + ["--views", "orthograhpic.json", *Q], ["unknown key 'orthograhpic'", "valid keys"]),
    (M + ["--views", "resolution.json", *Q], ["unknown key 'resolution'", "valid keys"]),
    (M + ["--views", "fov_word.json", *Q], ["view 0", "key 'fov'", "(0, 180)", "'wide'"]),
    (M + ["--views", "fov_zero.json", *Q], ["key 'fov'", "(0, 180)", "got 0"]),
    (M + ["--views", "fov_180.json", *Q], ["key 'fov'", "(0, 180)", "got 180"]),
    (M + ["--views", "fov_bool.json", *Q], ["key 'fov'", "got True"]),
    (M + ["--views", "eye_short.json", *Q], ["view 0", "key 'eye'", "list of 3 numbers"]),
    (M + ["--views", "eye_words.json", *Q], ["key 'eye'", "list of 3 numbers"]),
    (M + ["--views", "eye_string.json", *Q], ["key 'eye'", "'0,0,3.5'"]),
    (M + ["--views", "eye_nan.json", *Q], ["key 'eye'", "nan"]),
    (M + ["--views", "eye_bool.json", *Q], ["key 'eye'", "True"]),
    (M + ["--views", "eye_target.json", *Q], ["view 0", "eye and target coincide"]),
    (M + ["--views", "up_parallel.json", *Q], ["view 0", "up is parallel", "pick another up"]),
    (M + ["--views", "up_short.json", *Q], ["key 'up'", "list of 3 numbers"]),
    (M + ["--views", "mask_number.json", *Q], ["key 'mask'", "a string"]),
    (M + ["--views", "mask_missing.json", *Q], ["key 'mask'", "nope.png does not exist"]),
    (M + ["--views", "mask_tiny.json", *Q], ["key 'mask'", "minimum of 16x16"]),
    (M + ["--views", "mask_empty.json", *Q], ["key 'mask'", "empty"]),
    (M + ["--views", "no_eye.json", *Q], ["view 0", "needs at least 'mask' and 'eye'", "'eye'"]),
    (M + ["--views", "no_mask.json", *Q], ["view 0", "missing 'mask'"]),
    (M + ["--views", "entry_list.json", *Q], ["view 0", "expected an object with keys"]),
    (M + ["--views", "views_empty.json", *Q], ["non-empty list", "'views'"]),
    (M + ["--views", "views_dict.json", *Q], ["non-empty list", "'views'"]),
    (M + ["--views", "top_list.json", *Q], ["JSON object with the single key 'views'", "e.g."]),
    (M + ["--views", "top_extra.json", *Q], ["single key 'views'", "not ['camera']"]),
    (M + ["--views", "second_bad.json", *Q], ["view 1", "key 'fov'", "got -5"]),
    (M + ["--views", "broken.json", *Q], ["cannot read views file", "must be JSON"]),
    (M + ["--views", "binary.json", *Q], ["cannot read views file", "must be JSON"]),
    (M + ["--views", "nope.json", *Q], ["nope.json does not exist", "check the path"]),
    (M + ["--views", "disc.png", *Q], ["cannot read views file", "must be JSON"]),
    (M + ["--views", "folder.png", *Q], ["is a folder", "give the JSON file"]),
    # edit-mask
    (["edit-mask", "disc.png", "--out", "disc.png", "--rotate", "10,10,30,5"], ["input image"]),
    (["edit-mask", "disc.png", "--out", "{out}.jpg", "--rotate", "10,10,30,5"], ["as PNG"]),
    (["edit-mask", "huge.png", "--out", "{out}.png", "--rotate", "1,1,3,5"], ["8192", "save it"]),
    (["edit-mask", "disc.png", "--out", "{out}.png", "--rotate", "10,10"], ["PX,PY,ANGLE"]),
    (["edit-mask", "disc.png", "--out", "{out}.png", "--rotate", "1,1,nan,5"], ["PX,PY,ANGLE"]),
    (["edit-mask", "disc.png", "--out", "{out}.png", "--warp", "1,1"], ["x1,y1:x2,y2"]),
    (
        ["edit-mask", "disc.png", "--out", "{out}.png", "--warp", "1,1:2,2", "--method", "cage"],
        ["invalid choice: 'cage'", "choose from"],
    ),  # fmt: skip
    (["edit-mask", "disc.png", "--out", "folder.png", "--rotate", "1,1,3,5"], ["is a folder"]),
    (["edit-mask", "disc.png", "--out", "box.obj", "--rotate", "1,1,3,5"], ["as PNG", ".png"]),
    (
        ["edit-mask", "disc.png", "--out", "tiny.png", "--rotate", "1,1,3,5"],
        ["file exists", "--force"],
    ),
    # animate
    (["animate", "sphere", "disc.png", "--frame-res", "100000", *Q], ["--frame-res", "8192"]),
    (["animate", "sphere", "disc.png", "--frame-res", "4", *Q], ["--frame-res", "minimum"]),
    (["animate", "sphere", "disc.png", "--pixel-res", "1", *Q], ["--pixel-res", "minimum"]),
    (["animate", "sphere", "tiny.png", *Q], ["8x8", "minimum of 16x16"]),
    (["animate", "sphere", "huge.png", *Q], ["196,000,000 pixels", "save it"]),
    (["animate", "sphere", "empty.png", *Q], ["empty", "check the image"]),
    (["animate", "sphere", "disc.png", "--fps", "1000", *Q], ["--fps", "1 to 50"]),
    (["animate", "sphere", "disc.png", "--lr", "-1", *Q], ["--lr", "positive number"]),
    (["animate", "sphere", "disc.png", "--lr", "inf", *Q], ["--lr", "positive number"]),
    (["animate", "zero.obj", "disc.png", *Q], ["vertex index 0", "add 1"]),
    (["animate", "sphere", "disc.png", "--view", "under", *Q], ["invalid choice: 'under'"]),
]

#: Accepted with a warning (exit 0): the fragments are in a warning line.
WARNED = [
    (M + ["white.png", *Q], ["every pixel is foreground", "is it inverted", "white"]),
    (M + ["inverted.png", *Q], ["whole border is foreground", "inverted"]),
    (M + ["grey.png", *Q], ["mid-grey", "the 1%", "black-and-white mask"]),
    (M + ["disc.png", "--res", "64", *Q], ["--res 64 is ignored", "48x48"]),
    (M + ["--views", "good.json", "--res", "64", *Q], ["--res 64 is ignored", "each view"]),
    (["animate", "sphere", "grey.png", *Q], ["mid-grey", "threshold"]),
]

#: Accepted without a word (exit 0): near-binary images that must not warn.
ACCEPTED = [
    M + ["noisy.jpg", *Q],
    M + ["soft_edge.png", *Q],
    ["morph", "box.obj", "rect.png", "--view", "left", *Q],
]


def _argv(argv: list[str], out: Path) -> list[str]:
    return [a.replace("{out}", str(out)) for a in argv]


@pytest.mark.parametrize(("argv", "fragments"), REFUSED, ids=[" ".join(c[0]) for c in REFUSED])
def test_cli_refuses_in_one_line(inputs, tmp_path, monkeypatch, capsys, argv, fragments):
    monkeypatch.chdir(inputs)
    before = _checksums(inputs)
    out = tmp_path / "o"
    code, stdout, err = run_cli(capsys, _argv(argv, out))
    assert code == 2, (stdout, err)
    lines = _lines(err)
    assert len(lines) == 1 and "error" in lines[0], err
    assert all(f in lines[0] for f in fragments), err
    assert "Traceback" not in err + stdout and ".part" not in err
    assert _checksums(inputs) == before
    assert not out.exists()  # refused before anything is written


@pytest.mark.parametrize(("argv", "fragments"), WARNED, ids=[" ".join(c[0]) for c in WARNED])
def test_cli_warns_and_runs(inputs, tmp_path, monkeypatch, capsys, argv, fragments):
    monkeypatch.chdir(inputs)
    before = _checksums(inputs)
    out = tmp_path / "o"
    code, stdout, err = run_cli(capsys, _argv(argv, out))
    assert code == 0, err
    lines = _lines(err)
    assert lines and all(line.startswith("otsil: warning: ") for line in lines), err
    assert len(lines) == 1, err  # said once, not again by the library
    assert all(f in lines[0] for f in fragments), err
    assert "Traceback" not in err + stdout
    assert _lines(stdout)[-1].startswith("stopped: reached 2 iterations")
    assert _checksums(inputs) == before


@pytest.mark.parametrize("argv", ACCEPTED, ids=[" ".join(a) for a in ACCEPTED])
def test_cli_accepts_near_binary_images_silently(inputs, tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(inputs)
    before = _checksums(inputs)
    code, stdout, err = run_cli(capsys, _argv(argv, tmp_path / "o"))
    assert code == 0 and err == "", err
    assert _checksums(inputs) == before


# --------------------------------------------------------------------------- API cases


def _api_cases():
    cam64 = Camera.default(64)
    return [
        ("mask smaller than camera", lambda p: morph("sphere", disc(32), cam64, iterations=1),
         ValueError, ["32x32", "camera renders 64x64", "with_resolution"]),
        ("mask wider than camera", lambda p: morph("sphere", disc(64)[:, :48], cam64,
                                                   iterations=1),
         ValueError, ["48x64", "64x64"]),
        ("tiny mask", lambda p: morph("sphere", disc(8), iterations=1),
         ValueError, ["8x8", "minimum of 16x16"]),
        ("1x1 mask", lambda p: morph("sphere", np.ones((1, 1), bool), iterations=1),
         ValueError, ["1x1", "minimum"]),
        ("resolution 1", lambda p: morph("sphere", "blob", resolution=1, iterations=1),
         ValueError, ["minimum of 16x16", "resolution"]),
        ("resolution 1e5", lambda p: morph("sphere", "blob", resolution=100000, iterations=1),
         ValueError, ["limit of 8192", "GB of memory"]),
        ("empty mask", lambda p: morph("sphere", np.zeros((32, 32), bool), iterations=1),
         ValueError, ["empty", "check the image"]),
        ("grey array", lambda p: morph("sphere", disc(32) * 0.5, iterations=1),
         ValueError, ["not binary", "threshold it first"]),
        ("3D array", lambda p: morph("sphere", np.zeros((4, 32, 32), bool), iterations=1),
         ValueError, ["2D array"]),
        ("string array", lambda p: morph("sphere", np.full((32, 32), "x"), iterations=1),
         TypeError, ["boolean or numeric"]),
        ("view list bad mask", lambda p: morph("sphere", [(cam64, disc(64)), (cam64, disc(8))],
                                               iterations=1),
         ValueError, ["view 1", "8x8"]),
        ("huge image", lambda p: read_mask(p / "huge.png"), ValueError, ["8192", "save it"]),
        ("big image", lambda p: read_mask(p / "big.png"), ValueError, ["9000x9000", "save it"]),
        ("corrupt image", lambda p: read_mask(p / "corrupt.png"), ValueError, ["not an image"]),
        ("zero index", lambda p: load_mesh(p / "zero.obj"), ValueError, ["index 0", "add 1"]),
        ("truncated off", lambda p: load_mesh(p / "trunc.off"), ValueError, ["truncated"]),
        ("truncated ply", lambda p: load_mesh(p / "trunc.ply"), ValueError, ["truncated"]),
        ("views ortho string", lambda p: load_views(p / "ortho_string.json"), ValueError,
         ["view 0", "'orthographic'", "JSON boolean"]),
        ("views fovy", lambda p: load_views(p / "fovy.json"), ValueError,
         ["unknown key 'fovy'", "valid keys"]),
        ("views second", lambda p: load_views(p / "second_bad.json"), ValueError,
         ["view 1", "'fov'"]),
        ("look_at nan eye", lambda p: Camera.look_at((0, 0, np.nan)), ValueError,
         ["eye must be 3 finite numbers"]),
        ("look_at short eye", lambda p: Camera.look_at((0, 3)), ValueError,
         ["eye must be 3 finite numbers"]),
        ("look_at word up", lambda p: Camera.look_at((0, 0, 3), up="up"), ValueError,
         ["up must be 3 finite numbers"]),
        ("look_at fov string", lambda p: Camera.look_at((0, 0, 3), fov="wide"), ValueError,
         ["fov must be in (0, 180)"]),
        ("look_at fov nan", lambda p: Camera.look_at((0, 0, 3), fov=np.nan), ValueError,
         ["fov must be in (0, 180)"]),
        ("resolution string", lambda p: Camera.default("big"), ValueError,
         ["resolution must be a positive int"]),
        ("resolution float", lambda p: Camera.default(12.5), ValueError,
         ["resolution must be a positive int"]),
        ("resolution zero", lambda p: Camera.default((0, 32)), ValueError,
         ["resolution must be a positive int"]),
        ("rotation not orthonormal", lambda p: Camera(np.ones((3, 3)), (0, 0, 3), 32, 10.0),
         ValueError, ["proper orthonormal", "Camera.look_at"]),
        ("focal string", lambda p: Camera(np.eye(3), (0, 0, 3), 32, "ten"), ValueError,
         ["focal must be a positive number"]),
        ("write existing", lambda p: write_mask(p / "disc.png", disc(16)), ValueError,
         ["file exists", "overwrite=True"]),
        ("check target camera", lambda p: check_target_mask(disc(32), "m", cam64), ValueError,
         ["m is 32x32", "64x64"]),
    ]  # fmt: skip


API = _api_cases()


@pytest.mark.parametrize(("name", "call", "kind", "fragments"), API, ids=[c[0] for c in API])
def test_api_refuses_with_a_message(inputs, name, call, kind, fragments):
    before = _checksums(inputs)
    with pytest.raises(kind) as info:
        call(inputs)
    assert all(f in str(info.value) for f in fragments), str(info.value)
    assert _checksums(inputs) == before


def test_api_warns_when_a_mask_looks_inverted():
    with pytest.warns(UserWarning, match="is it inverted"):
        morph("sphere", ~disc(32), iterations=1)


# --------------------------------------------------------------------------- --force and outputs


def _morph(capsys, target, out, *extra):
    return run_cli(capsys, ["morph", "sphere", str(target), "--out", str(out), "--quiet",
                            "--iters", "2", *extra])  # fmt: skip


def test_force_removes_only_the_previous_runs_files(inputs, tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = _morph(capsys, inputs / "disc.png", out, "--iters", "4", "--save-every", "1")
    assert code == 0, err
    assert (out / "mesh_0003.obj").exists() and (out / "best.obj").exists()
    listed = json.loads((out / "run.json").read_text())["files"]
    assert "mesh_0003.obj" in listed and "final.obj" in listed
    (out / "notes.txt").write_text("mine")
    code, _, err = _morph(capsys, inputs / "disc.png", out)
    assert code == 2 and "--force" in err and "not empty" in err
    code, _, err = _morph(capsys, inputs / "disc.png", out, "--save-every", "2", "--force")
    assert code == 0, err
    names = {p.name for p in out.iterdir()}
    assert "mesh_0003.obj" not in names and "mesh_0001.obj" not in names  # the earlier run's
    assert {"mesh_0000.obj", "mesh_0002.obj", "notes.txt", "run.json"} <= names
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("role", ["SOURCE final.obj", "TARGET iou.png", "views mask"])
def test_force_never_overwrites_an_input(inputs, tmp_path, capsys, role):
    out = tmp_path / "run"
    code, _, err = _morph(capsys, inputs / "disc.png", out)
    assert code == 0, err
    if role.startswith("SOURCE"):
        argv = ["morph", str(out / "final.obj"), "blob", "--res", "32"]
    elif role.startswith("TARGET"):
        argv = ["morph", "sphere", str(out / "iou.png")]
    else:
        views = tmp_path / "views.json"
        views.write_text(json.dumps({"views": [{"mask": "run/filmstrip.png", "eye": [0, 0, 3]}]}))
        argv = ["morph", "sphere", "--views", str(views)]
    before = _checksums(out)
    code, _, err = run_cli(capsys, [*argv, "--out", str(out), "--force", "--quiet", "--iters", "1"])
    assert code == 2 and len(_lines(err)) == 1, err
    assert "lies in the output folder" in err and "would be overwritten" in err
    assert "copy it out of the folder or pick another --out" in err
    assert _checksums(out) == before


def test_a_killed_writes_leftover_does_not_make_the_folder_busy(inputs, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    leftover = out / ".final.obj.0123456789ab.part.obj"
    leftover.write_text("half a mesh")
    code, _, err = _morph(capsys, inputs / "disc.png", out)
    assert code == 0, err
    assert not leftover.exists()


def test_write_errors_name_the_file_not_the_temporary(tmp_path):
    dest = tmp_path / "r.png"
    with pytest.raises(OSError) as info, atomic_path(dest) as tmp:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    text = str(info.value)
    assert str(dest) in text and ".part" not in text and "free some space" in text
    assert not list(tmp_path.iterdir())


def test_sigterm_stops_like_ctrl_c_and_keeps_the_work(inputs, tmp_path, capsys, monkeypatch):
    # loaded first, so the run makes no second first estimate (MorphResult.startup)
    otsil.morph("sphere", "box", resolution=32, iterations=1, save=None)
    calls = []
    original = Centroids.velocity

    def terminated(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # the CLI's handler stops the loop
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Centroids, "velocity", terminated)
    out = tmp_path / "run"
    code, stdout, err = _morph(capsys, inputs / "disc.png", out, "--iters", "50", "--save-every",
                               "1")  # fmt: skip
    assert code == 143, err
    assert _lines(stdout)[-1].startswith("stopped: terminated (SIGTERM) after 2 iterations")
    assert {"final.obj", "best.obj", "history.json", "run.json"} <= {p.name for p in out.iterdir()}
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored after the run


# --------------------------------------------------------------------------- real processes


def _python_m_otsil(args, cwd, **kwargs):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.Popen(
        [sys.executable, "-m", "otsil", *args], cwd=cwd, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["morph", "sphere", "huge.png", "--out", "o"], ["196,000,000 pixels", "save it"]),
        (["morph", "sphere", "blob", "--res", "100000", "--out", "o"], ["GB of memory", "--res"]),
        (["morph", "sphere", "--views", "ortho_string.json", "--out", "o"], ["JSON boolean"]),
    ],
    ids=["huge mask", "huge --res", "views string boolean"],
)
def test_real_process_one_line(inputs, args, fragments):
    before = _checksums(inputs)
    proc = _python_m_otsil(args, inputs)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2, stderr
    assert len(_lines(stderr)) == 1 and all(f in stderr for f in fragments), stderr
    assert "Traceback" not in stderr
    assert _checksums(inputs) == before
    assert not (inputs / "o").exists()


def test_real_process_sigterm_keeps_the_outputs(inputs, tmp_path):
    out = tmp_path / "run"
    proc = _python_m_otsil(
        ["morph", "sphere", str(inputs / "disc.png"), "--iters", "100000", "--save-every", "1",
         "--out", str(out), "--quiet"],
        tmp_path,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / "mesh_0002.obj").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr
    assert _lines(stdout)[-1].startswith("stopped: terminated (SIGTERM)")
    assert {"final.obj", "best.obj", "history.json", "morph.gif"} <= {p.name for p in out.iterdir()}
    shutil.rmtree(out)
