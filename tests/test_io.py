"""Mesh and mask I/O: formats, the tristrip decoder, atomic writes, clear errors."""

from __future__ import annotations

import hashlib
import os
import struct
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from otsil.io import atomic_path, load_mesh, read_mask, save_mesh, write_mask
from otsil.mesh import Mesh
from otsil.shapes import box, torus

DATA = os.environ.get("OTSIL_DATA_DIR")
_skip_without_data = pytest.mark.skipif(
    not DATA, reason="OTSIL_DATA_DIR is not set (point it at the benchmark meshes)"
)


def needs_data(test):
    """Mark a test as needing the benchmark meshes; skip it when they are not configured."""
    return pytest.mark.data(_skip_without_data(test))


def _tm(mesh: Mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)


def _canonical(faces: np.ndarray) -> set[tuple[int, ...]]:
    """Oriented triangles up to cyclic rotation."""
    out = set()
    for f in np.asarray(faces):
        k = int(np.argmin(f))
        out.add(tuple(int(x) for x in np.roll(f, -k)))
    return out


# --------------------------------------------------------------------------- tristrips


def _sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _strips_reference(s: list[int]) -> list[tuple[int, int, int]]:
    """Plain loop decoder, written independently of the vectorised one."""
    tris = []
    strips, cur = [], []
    for x in s:
        if x < 0:
            strips.append(cur)
            cur = []
        else:
            cur.append(x)
    strips.append(cur)
    for strip in strips:
        for k in range(len(strip) - 2):
            a, b, c = strip[k], strip[k + 1], strip[k + 2]
            if k % 2:
                a, b = b, a
            if len({a, b, c}) == 3:
                tris.append((a, b, c))
    return tris


def _write_strip_ply(path: Path, vertices: np.ndarray, strip: list[int], order: str = "<") -> None:
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    header = (
        f"ply\nformat {fmt} 1.0\ncomment synthetic\nelement vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
    )
    body = np.asarray(vertices, dtype=order + "f4").tobytes()
    body += np.array([len(strip)], dtype=order + "i4").tobytes()
    body += np.asarray(strip, dtype=order + "i4").tobytes()
    path.write_bytes(header.encode("ascii") + body)


def _grid_strips(nx: int, ny: int) -> tuple[np.ndarray, list[int], np.ndarray]:
    """A (nx+1) x (ny+1) grid as one strip per row, and its faces as plain triangles."""
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    x, y = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    v = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3).astype(float)
    strip: list[int] = []
    faces = []
    for r in range(ny):
        for c in range(nx + 1):
            strip += [int(idx[r + 1, c]), int(idx[r, c])]
        strip.append(-1)
        for c in range(nx):
            a, b, cc, d = idx[r, c], idx[r, c + 1], idx[r + 1, c + 1], idx[r + 1, c]
            faces += [(d, a, cc), (cc, a, b)]  # counter-clockwise seen from +z
    return v, strip[:-1], np.array(faces)


def _strips_via_ply(s: list[int]) -> list[tuple[int, int, int]]:
    """Decode a strip index list by writing it as a binary PLY and loading it."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "s.ply"
        v = np.random.default_rng(0).random((max(s, default=0) + 1, 3))
        _write_strip_ply(p, v, s)
        return [tuple(int(x) for x in t) for t in load_mesh(p).faces]


def _rotations(tris) -> list[tuple[int, ...]]:
    """Each triangle rotated to start at its smallest index (winding and order kept)."""
    out = []
    for t in tris:
        k = t.index(min(t))
        out.append(tuple(t[k:] + t[:k]))
    return out


def test_strips_hand_example():
    # Two strips; the second restarts the parity after the separator. A repeated
    # index makes two degenerate triangles, which are dropped but still count for
    # the parity (that is how strips swap winding): (6, 7, 8) sits at odd k = 3.
    got = _strips_via_ply([0, 1, 2, 3, -1, 4, 5, 6, 6, 7, 8])
    expected = [(0, 1, 2), (2, 1, 3), (4, 5, 6), (7, 6, 8)]
    assert _rotations(got) == _rotations(expected)


@settings(deadline=None, max_examples=30)
@given(st.lists(st.integers(-1, 6), max_size=40))
def test_strips_match_reference(s):
    ref = _strips_reference(s)
    if not ref:  # no triangle at all: a point cloud, refused
        with pytest.raises(ValueError, match="no triangle faces"):
            _strips_via_ply(s)
        return
    assert _rotations(_strips_via_ply(s)) == _rotations(ref)


@pytest.mark.parametrize("order", ["<", ">"])
def test_tristrip_ply_decodes_to_the_grid(tmp_path, order):
    v, strip, faces = _grid_strips(4, 3)
    p = tmp_path / "grid.ply"
    _write_strip_ply(p, v, strip, order)
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, v)
    assert _canonical(m.faces) == _canonical(faces)
    assert np.all(_tm(m).face_normals[:, 2] > 0.99)  # all wound like the first triangle


def test_truncated_tristrip_ply_is_reported(tmp_path):
    v, strip, _ = _grid_strips(3, 2)
    p = tmp_path / "cut.ply"
    _write_strip_ply(p, v, strip)
    p.write_bytes(p.read_bytes()[:-9])
    with pytest.raises(ValueError, match="cut.ply.*truncated"):
        load_mesh(p)


@needs_data
def test_igea_decodes_watertight():
    m = load_mesh(Path(DATA) / "igea.ply")
    assert (m.n_vertices, m.n_faces) == (134_345, 268_686)
    # checksums of the hand-written strip decoder's mesh, which libigl's reader
    # replaced: the same vertices, and the same triangles in the same order
    # with the same winding (each rotated to start at its smallest index)
    assert _sha256(m.vertices) == (
        "3426ee95be96f4fc3b20b1e7525eb06b845e168a894be438a1d4557610badda3"
    )
    f = m.faces
    canonical = np.take_along_axis(f, (np.argmin(f, axis=1)[:, None] + np.arange(3)) % 3, axis=1)
    assert _sha256(canonical) == (
        "812b680ca5bae7a54e0ef83f732cd322ea08b0dc9aac40e2803d370ef2563ddc"
    )
    tm = _tm(m)
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume > 0  # outward
    assert len(tm.split(only_watertight=False)) == 1
    assert m.path == (Path(DATA) / "igea.ply").resolve()


# --------------------------------------------------------------------------- mesh formats


@pytest.mark.parametrize("ext", ["obj", "ply", "off"])
def test_round_trip_exact(tmp_path, ext):
    m = torus(n=12, m=7)
    out = tmp_path / f"t.{ext}"
    save_mesh(m, out)
    back = load_mesh(out)
    np.testing.assert_array_equal(back.vertices, m.vertices)
    np.testing.assert_array_equal(back.faces, m.faces)
    assert back.path == out.resolve()


@pytest.mark.parametrize("ext", ["stl", "glb"])
def test_round_trip_float32_formats_are_merged(tmp_path, ext):
    m = torus(n=12, m=7)
    out = tmp_path / f"t.{ext}"
    save_mesh(m, out)
    back = load_mesh(out)
    assert (back.n_vertices, back.n_faces) == (m.n_vertices, m.n_faces)
    corners = m.vertices[m.faces]
    np.testing.assert_allclose(back.vertices[back.faces], corners, rtol=0, atol=1e-6)
    assert _tm(back).is_watertight


def test_obj_keeps_v_order_ignores_uv_seams_and_splits_quads(tmp_path):
    # A unit square as one quad with texture coordinates that differ per corner
    # use: vertices must stay the four 'v' lines, in order.
    p = tmp_path / "quad.obj"
    p.write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\n"
        "f 1/1 2/2 3/3 4/4\nf 1/5 3/3 2/2\n"
    )
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    assert m.n_faces == 3
    assert set(np.unique(m.faces)) == {0, 1, 2, 3}


def test_glb_scene_is_flattened_with_transforms(tmp_path):
    scene = trimesh.Scene()
    b = trimesh.Trimesh(box().vertices, box().faces, process=False)
    scene.add_geometry(b, node_name="a", geom_name="a")
    shift = np.eye(4)
    shift[:3, 3] = [5.0, 0.0, 0.0]
    scene.add_geometry(b.copy(), node_name="b", geom_name="b", transform=shift)
    p = tmp_path / "scene.glb"
    p.write_bytes(scene.export(file_type="glb"))
    m = load_mesh(p)
    assert (m.n_vertices, m.n_faces) == (16, 24)
    np.testing.assert_allclose(m.vertices.min(0), [-0.5, -0.5, -0.5])
    np.testing.assert_allclose(m.vertices.max(0), [5.5, 0.5, 0.5])
    assert len(_tm(m).split()) == 2


# --------------------------------------------------------------------------- load errors


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"nothere\.obj does not exist"):
        load_mesh(tmp_path / "nothere.obj")


def test_unknown_extension(tmp_path):
    p = tmp_path / "points.xyz"
    p.write_text("0 0 0\n")
    with pytest.raises(ValueError, match=r"points\.xyz: unknown mesh format \(\.xyz\); use one of"):
        load_mesh(p)


@pytest.mark.parametrize("ext", ["ply", "glb", "stl", "off"])
def test_corrupt_file(tmp_path, ext):
    p = tmp_path / f"junk.{ext}"
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ValueError, match=rf"junk\.{ext}"):
        load_mesh(p)


def test_obj_without_faces(tmp_path):
    p = tmp_path / "cloud.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match=r"cloud\.obj holds no triangle faces"):
        load_mesh(p)


def test_point_cloud_ply(tmp_path):
    p = tmp_path / "cloud.ply"
    p.write_bytes(
        trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(file_type="ply")
    )
    with pytest.raises(ValueError, match="point cloud"):
        load_mesh(p)


# --------------------------------------------------------------------------- saving


def test_save_refuses_existing_and_source(tmp_path):
    src = tmp_path / "box.ply"
    save_mesh(box(), src)
    loaded = load_mesh(src)
    before = src.read_bytes()
    with pytest.raises(ValueError, match="the file this mesh was loaded from"):
        save_mesh(loaded, src)
    with pytest.raises(ValueError, match="file exists; pass overwrite=True"):
        save_mesh(box((2, 2, 2)), src)
    assert src.read_bytes() == before
    save_mesh(box((2, 2, 2)), src, overwrite=True)
    np.testing.assert_array_equal(load_mesh(src).vertices, box((2, 2, 2)).vertices)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["box.ply"]  # no temp left


def test_save_rejects_unknown_format_and_non_mesh(tmp_path):
    with pytest.raises(ValueError, match="unknown mesh format"):
        save_mesh(box(), tmp_path / "b.3ds")
    with pytest.raises(TypeError, match="otsil.Mesh"):
        save_mesh(trimesh.creation.box(), tmp_path / "b.obj")
    with pytest.raises(ValueError, match="does not exist; create it"):
        save_mesh(box(), tmp_path / "no" / "b.obj")


def test_atomic_path_failure_leaves_destination_untouched(tmp_path):
    dest = tmp_path / "out.txt"
    dest.write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(dest, overwrite=True) as tmp:
            assert tmp.parent == dest.parent and tmp.suffix == ".txt" and tmp != dest
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert dest.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["out.txt"]


def test_atomic_path_refuses_file_created_meanwhile(tmp_path):
    dest = tmp_path / "race.txt"
    with pytest.raises(ValueError, match="file exists"):
        with atomic_path(dest) as tmp:
            tmp.write_text("mine")
            dest.write_text("theirs")
    assert dest.read_text() == "theirs"
    assert [x.name for x in tmp_path.iterdir()] == ["race.txt"]


def test_atomic_path_permissions_follow_umask(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_path(tmp_path / "p.txt") as tmp:
            tmp.write_text("x")
    finally:
        os.umask(old)
    assert (tmp_path / "p.txt").stat().st_mode & 0o777 == 0o644


# --------------------------------------------------------------------------- masks


def _png16(path: Path, arr: np.ndarray, color_type: int) -> None:
    """Write a 16-bit PNG by hand (Pillow cannot write 16-bit colour PNGs)."""
    a = np.asarray(arr, dtype=">u2")
    h, w = a.shape[:2]
    raw = b"".join(b"\x00" + a[i].tobytes() for i in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", w, h, 16, color_type, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )  # fmt: skip


def _mode(path: Path) -> str:
    with Image.open(path) as img:
        return img.mode


#: these tests put grey values on both sides of the threshold on purpose
_GREY_LEVELS = pytest.mark.filterwarnings("ignore:.*mid-grey:UserWarning")


def _random_mask(seed: int, shape=(13, 17)) -> np.ndarray:
    m = np.random.default_rng(seed).random(shape) < 0.5
    m[0, 0], m[0, 1] = True, False  # both classes present
    return m


def _levels(mask: np.ndarray, top: int, seed: int) -> np.ndarray:
    """Inside -> values in [half+1/2, top], outside -> [0, half-1/2], both ends hit."""
    rng = np.random.default_rng(seed)
    half = (top + 1) // 2  # 128 or 32768: the first value counted as inside
    hi = rng.integers(half, top + 1, mask.shape)
    lo = rng.integers(0, half, mask.shape)
    hi.flat[0], lo.flat[1] = half, half - 1  # the exact threshold
    return np.where(mask, hi, lo)


@pytest.mark.parametrize("ext", ["png", "tif"])
def test_mask_1bit(tmp_path, ext):
    m = _random_mask(1)
    p = tmp_path / f"m.{ext}"
    Image.fromarray(m).save(p)
    assert _mode(p) == "1"
    np.testing.assert_array_equal(read_mask(p), m)


@pytest.mark.parametrize("ext", ["png", "tif"])
@_GREY_LEVELS
def test_mask_grey_8_and_16_bit(tmp_path, ext):
    m = _random_mask(2)
    p8, p16 = tmp_path / f"m8.{ext}", tmp_path / f"m16.{ext}"
    Image.fromarray(_levels(m, 255, 3).astype(np.uint8)).save(p8)
    Image.fromarray(_levels(m, 65535, 4).astype(np.uint16)).save(p16)
    assert _mode(p8) == "L" and _mode(p16).startswith("I;16")
    np.testing.assert_array_equal(read_mask(p8), m)
    np.testing.assert_array_equal(read_mask(p16), m)


@pytest.mark.parametrize("ext", ["png", "tif"])
@_GREY_LEVELS
def test_mask_alpha_wins_over_colour(tmp_path, ext):
    m = _random_mask(5)
    rng = np.random.default_rng(6)
    alpha = _levels(m, 255, 7).astype(np.uint8)
    grey = np.where(m, 0, 255).astype(np.uint8)  # luminance says the opposite
    rgb = rng.integers(0, 256, (*m.shape, 3)).astype(np.uint8)
    p_la, p_rgba = tmp_path / f"la.{ext}", tmp_path / f"rgba.{ext}"
    Image.fromarray(np.dstack([grey, alpha])).save(p_la)  # (H, W, 2) uint8: LA
    Image.fromarray(np.dstack([rgb, alpha])).save(p_rgba)
    np.testing.assert_array_equal(read_mask(p_la), m)
    np.testing.assert_array_equal(read_mask(p_rgba), m)


@_GREY_LEVELS
def test_mask_opaque_alpha_falls_back_to_luminance(tmp_path):
    m = _random_mask(8)
    grey = _levels(m, 255, 9).astype(np.uint8)
    p = tmp_path / "opaque.png"
    Image.fromarray(np.dstack([grey, np.full_like(grey, 255)])).save(p)
    np.testing.assert_array_equal(read_mask(p), m)


def test_mask_rgb_luminance_weights(tmp_path):
    # Rec. 601 luminance of pure colours: red 76, green 150, blue 29, yellow 226,
    # cyan 179, magenta 105; mid-grey at the threshold 127/128.
    colours = np.array(
        [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [0, 255, 255], [255, 0, 255],
         [127, 127, 127], [128, 128, 128]],
        dtype=np.uint8,
    )  # fmt: skip
    expected = np.array([False, True, False, True, True, False, False, True])
    for ext in ("png", "tif"):
        p = tmp_path / f"rgb.{ext}"
        Image.fromarray(colours[None]).save(p)
        np.testing.assert_array_equal(read_mask(p), expected[None])


@_GREY_LEVELS
def test_mask_16_bit_colour_png(tmp_path):
    m = _random_mask(10)
    v = _levels(m, 65535, 11)
    noise = np.random.default_rng(12).integers(0, 65536, m.shape)
    _png16(tmp_path / "rgb16.png", np.dstack([v, v, v]), color_type=2)
    _png16(tmp_path / "rgba16.png", np.dstack([noise, noise, noise, v]), color_type=6)
    _png16(tmp_path / "la16.png", np.dstack([noise, v]), color_type=4)
    for name in ("rgb16.png", "rgba16.png", "la16.png"):
        np.testing.assert_array_equal(read_mask(tmp_path / name), m, err_msg=name)


def test_mask_palette_with_transparency(tmp_path):
    m = _random_mask(13)
    img = Image.fromarray(m.astype(np.uint8))
    img.putpalette([0, 0, 0, 0, 0, 0])  # both entries black: only transparency tells them apart
    assert img.mode == "P"
    p = tmp_path / "pal.png"
    img.save(p, transparency=0)
    np.testing.assert_array_equal(read_mask(p), m)


@pytest.mark.parametrize("mode", ["L", "RGB"])
def test_mask_jpeg(tmp_path, mode):
    blocks = _random_mask(14, (6, 5))
    m = np.kron(blocks, np.ones((8, 8), dtype=bool))  # JPEG-block aligned, no ringing across
    img = Image.fromarray(np.where(m, 255, 0).astype(np.uint8)).convert(mode)
    p = tmp_path / "m.jpg"
    img.save(p, quality=95)
    np.testing.assert_array_equal(read_mask(p), m)


@settings(deadline=None, max_examples=20)
@given(st.integers(1, 40), st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_write_read_round_trip(tmp_path_factory, h, w, seed):
    m = np.random.default_rng(seed).random((h, w)) < 0.5
    p = tmp_path_factory.mktemp("rt") / "mask.png"
    write_mask(p, m)
    with Image.open(p) as img:
        assert img.mode == "L" and img.format == "PNG"
        assert set(np.unique(np.asarray(img))) <= {0, 255}
    np.testing.assert_array_equal(read_mask(p), m)


def test_write_mask_errors(tmp_path):
    m = np.ones((3, 3), dtype=bool)
    with pytest.raises(ValueError, match="ending in .png"):
        write_mask(tmp_path / "m.jpg", m)
    with pytest.raises(TypeError, match="boolean"):
        write_mask(tmp_path / "m.png", m.astype(np.uint8))
    with pytest.raises(ValueError, match=r"2D \(H, W\)"):
        write_mask(tmp_path / "m.png", np.ones((3, 3, 3), dtype=bool))
    write_mask(tmp_path / "m.png", m)
    with pytest.raises(ValueError, match="file exists"):
        write_mask(tmp_path / "m.png", ~m)
    write_mask(tmp_path / "m.png", ~m, overwrite=True)
    assert not read_mask(tmp_path / "m.png").any()


def test_read_mask_errors(tmp_path):
    with pytest.raises(ValueError, match=r"gone\.png does not exist"):
        read_mask(tmp_path / "gone.png")
    (tmp_path / "text.png").write_text("not an image")
    with pytest.raises(ValueError, match=r"text\.png is not an image"):
        read_mask(tmp_path / "text.png")
    write_mask(tmp_path / "cut.png", _random_mask(15, (64, 64)))
    data = (tmp_path / "cut.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"cut\.png"):
        read_mask(tmp_path / "cut.png")
    Image.fromarray(np.ones((4, 4), dtype=np.float32)).save(tmp_path / "f.tif")
    with pytest.raises(ValueError, match="floating-point"):
        read_mask(tmp_path / "f.tif")
