"""Tiny hostile inputs for tests/test_bad_input.py, written into a folder."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

from otsil.io import save_mesh, write_mask
from otsil.shapes import box


def disc(n: int, radius: float | None = None) -> np.ndarray:
    y, x = np.mgrid[:n, :n] + 0.5
    r = n / 3 if radius is None else radius
    return (x - n / 2) ** 2 + (y - n / 2) ** 2 < r**2


def png_header_only(path: Path, width: int, height: int) -> None:
    """A PNG whose header claims ``width`` x ``height`` and which holds no pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))


def make_inputs(d: Path) -> dict[str, Path]:
    """Write every input the bad-input cases use; returns them by name."""
    d.mkdir(parents=True, exist_ok=True)
    p = {name: d / name for name in (
        "disc.png", "tiny.png", "one.png", "empty.png", "white.png", "inverted.png",
        "grey.png", "noisy.jpg", "soft_edge.png", "rect.png", "huge.png", "big.png",
        "corrupt.png", "text.png", "float.tif", "box.obj", "zero.obj", "points.obj",
        "empty.obj", "nan.obj", "range.obj", "trunc.off", "trunc.ply", "trunc_bin.ply",
        "mesh.xyz", "garbage.stl",
    )}  # fmt: skip
    write_mask(p["disc.png"], disc(48))
    write_mask(p["tiny.png"], disc(8))
    write_mask(p["one.png"], np.ones((1, 1), bool))
    write_mask(p["empty.png"], np.zeros((32, 32), bool))
    write_mask(p["white.png"], np.ones((32, 32), bool))
    write_mask(p["inverted.png"], ~disc(48))
    write_mask(p["rect.png"], disc(48)[:, :32])
    ramp = np.tile(np.linspace(0, 255, 48), (48, 1)).astype(np.uint8)  # a photo-like gradient
    Image.fromarray(ramp).save(p["grey.png"])
    Image.fromarray(np.where(disc(48), 255, 0).astype(np.uint8)).save(p["noisy.jpg"], quality=60)
    yy, xx = np.mgrid[:48, :48] + 0.5
    dist = np.hypot(xx - 24, yy - 24) - 16  # a one-pixel antialiased edge
    Image.fromarray((255 * np.clip(0.5 - dist, 0, 1)).astype(np.uint8)).save(p["soft_edge.png"])
    png_header_only(p["huge.png"], 14000, 14000)
    png_header_only(p["big.png"], 9000, 9000)
    p["corrupt.png"].write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    p["text.png"].write_text("not an image\n")
    Image.fromarray(disc(32).astype(np.float32)).save(p["float.tif"])
    save_mesh(box(), p["box.obj"])
    p["zero.obj"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 0 1 2\nf 1 2 3\n")
    p["points.obj"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    p["empty.obj"].write_text("")
    p["nan.obj"].write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    p["range.obj"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    save_mesh(box(), d / "full.off")
    lines = (d / "full.off").read_text().splitlines()
    p["trunc.off"].write_text("\n".join(lines[:-4]) + "\n")
    (d / "full.off").unlink()
    import trimesh

    tm = trimesh.Trimesh(box().vertices, box().faces, process=False)
    text = tm.export(file_type="ply", encoding="ascii").decode().splitlines()
    p["trunc.ply"].write_text("\n".join(text[:-5]) + "\n")
    save_mesh(box(), d / "full.ply")
    p["trunc_bin.ply"].write_bytes((d / "full.ply").read_bytes()[:-40])
    (d / "full.ply").unlink()
    p["mesh.xyz"].write_text("0 0 0\n")
    p["garbage.stl"].write_bytes(b"solid x\nfacet normal oops\n")
    (d / "folder.png").mkdir()
    p["folder.png"] = d / "folder.png"
    views = {
        "good": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5]}]},
        "ortho_string": {
            "views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "orthographic": "false"}]
        },
        "ortho_int": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "orthographic": 0}]},
        "fovy": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "fovy": 30}]},
        "orthograhpic": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "orthograhpic": True}]},
        "resolution": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "resolution": 64}]},
        "fov_word": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "fov": "wide"}]},
        "fov_zero": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "fov": 0}]},
        "fov_180": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "fov": 180}]},
        "fov_bool": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "fov": True}]},
        "eye_short": {"views": [{"mask": "disc.png", "eye": [0, 3.5]}]},
        "eye_words": {"views": [{"mask": "disc.png", "eye": ["a", "b", "c"]}]},
        "eye_string": {"views": [{"mask": "disc.png", "eye": "0,0,3.5"}]},
        "eye_nan": {"views": [{"mask": "disc.png", "eye": [0, 0, float("nan")]}]},
        "eye_bool": {"views": [{"mask": "disc.png", "eye": [True, 0, 3]}]},
        "eye_target": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "target": [0, 0, 3.5]}]},
        "up_parallel": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "up": [0, 0, 1]}]},
        "up_short": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5], "up": [0, 1]}]},
        "mask_number": {"views": [{"mask": 3, "eye": [0, 0, 3.5]}]},
        "mask_missing": {"views": [{"mask": "nope.png", "eye": [0, 0, 3.5]}]},
        "mask_tiny": {"views": [{"mask": "tiny.png", "eye": [0, 0, 3.5]}]},
        "mask_empty": {"views": [{"mask": "empty.png", "eye": [0, 0, 3.5]}]},
        "no_eye": {"views": [{"mask": "disc.png"}]},
        "no_mask": {"views": [{"eye": [0, 0, 3]}]},
        "entry_list": {"views": [[0, 0, 3]]},
        "views_empty": {"views": []},
        "views_dict": {"views": {"mask": "disc.png"}},
        "top_list": [{"mask": "disc.png", "eye": [0, 0, 3.5]}],
        "top_extra": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5]}], "camera": "x"},
        "second_bad": {"views": [{"mask": "disc.png", "eye": [0, 0, 3.5]},
                                 {"mask": "disc.png", "eye": [3.5, 0, 0], "fov": -5}]},
    }  # fmt: skip
    for name, doc in views.items():
        p[f"{name}.json"] = d / f"{name}.json"
        p[f"{name}.json"].write_text(json.dumps(doc))
    p["broken.json"] = d / "broken.json"
    p["broken.json"].write_text('{"views": [')
    p["binary.json"] = d / "binary.json"
    p["binary.json"].write_bytes(b"\xff\xfe\x00garbage")
    return p
