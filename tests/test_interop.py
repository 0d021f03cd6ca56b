"""Other libraries' objects as inputs, and exports that never alias a Mesh."""

from __future__ import annotations

import ctypes
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

import otsil
from otsil.data import resolve_mesh
from otsil.interop import is_pil_image, mask_from_image
from otsil.io import read_mask
from otsil.mesh import Mesh


def _write_through(a: np.ndarray) -> np.ndarray:
    """A writable array on ``a``'s memory, made as VTK does: from the raw pointer.

    This is what pyvista's ``PolyData.from_regular_faces`` does with the
    arrays it is given; numpy's read-only flag does not stop it.
    """
    ptr = a.__array_interface__["data"][0]
    buf = (ctypes.c_char * a.nbytes).from_address(ptr)
    return np.frombuffer(buf, dtype=a.dtype).reshape(a.shape)


@pytest.fixture
def tri() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=1)


def test_coerce_accepts_trimesh_pairs_and_duck_types(tri):
    m = Mesh.coerce(tri)
    assert (m.n_vertices, m.n_faces) == (len(tri.vertices), len(tri.faces))
    np.testing.assert_array_equal(m.vertices, tri.vertices)
    np.testing.assert_array_equal(m.faces, tri.faces)
    assert Mesh.from_trimesh(tri).n_faces == len(tri.faces)
    pair = Mesh.coerce((tri.vertices.tolist(), tri.faces.tolist()))
    np.testing.assert_array_equal(pair.faces, tri.faces)
    Duck = namedtuple("Duck", "vertices faces")
    assert Mesh.coerce(Duck(tri.vertices, tri.faces)).n_faces == len(tri.faces)
    PolyData = namedtuple("PolyData", "points regular_faces")  # pyvista's names
    assert Mesh.coerce(PolyData(tri.vertices, tri.faces)).n_vertices == len(tri.vertices)
    m0 = otsil.data.load("box")
    assert Mesh.coerce(m0) is m0


def test_coerce_refuses_other_objects_with_a_hint(tri):
    with pytest.raises(TypeError, match=r"\(vertices, faces\) pair"):
        Mesh.coerce(42)
    with pytest.raises(TypeError, match="to_geometry"):
        Mesh.coerce(trimesh.Scene([tri]))
    with pytest.raises(ValueError, match="shape"):
        Mesh.coerce((np.zeros((3, 2)), [[0, 1, 2]]))


def test_a_coerced_mesh_does_not_alias_its_input(tri):
    v = np.array(tri.vertices)
    m = Mesh.coerce((v, tri.faces))
    v[:] = 7.0
    assert not np.shares_memory(m.vertices, v)
    assert np.abs(m.vertices).max() < 2


def test_exports_copy_and_properties_stay_read_only(tri):
    m = Mesh.coerce(tri)
    before = m.vertices.copy()
    v, f = m.to_arrays()
    assert v.flags.writeable and f.flags.writeable
    assert not np.shares_memory(v, m.vertices) and not np.shares_memory(f, m.faces)
    _write_through(v)[:] = 0.0  # a VTK-style consumer writing into what it was given
    t = m.to_trimesh()
    assert isinstance(t, trimesh.Trimesh) and len(t.faces) == m.n_faces
    t.vertices += 1.0
    assert not np.shares_memory(np.asarray(t.vertices), m.vertices)
    np.testing.assert_array_equal(m.vertices, before)
    assert not m.vertices.flags.writeable and not m.faces.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        m.vertices[0, 0] = 1.0


def test_the_write_through_helper_can_fail():
    """The simulation does write through a read-only view: the exports are what protect."""
    m = otsil.data.load("box")
    alias = _write_through(m.vertices)
    alias[0, 0] += 1.0
    assert m.vertices[0, 0] == alias[0, 0]


def test_resolve_mesh_and_morph_take_trimesh_objects(tri):
    assert resolve_mesh(tri).n_faces == len(tri.faces)
    assert resolve_mesh((tri.vertices, tri.faces)).n_faces == len(tri.faces)
    with pytest.raises(TypeError, match="cannot make a mesh"):
        resolve_mesh(3.5)
    res = otsil.morph(tri, trimesh.creation.box(), iterations=2, resolution=48, save=None)
    assert len(res.history) == 3  # the start and two steps
    assert res.history[-1].iou > 0.5


def test_mask_from_pil_image_matches_read_mask(tmp_path: Path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(9, 11, 3), dtype=np.uint8)
    alpha = np.where(rng.random((9, 11)) < 0.5, 0, 255).astype(np.uint8)
    cases = {
        "L": Image.fromarray(rgb[..., 0]),
        "RGB": Image.fromarray(rgb),
        "RGBA": Image.fromarray(np.dstack([rgb, alpha])),
        "1": Image.fromarray(rgb[..., 0] > 100),
        "P": Image.fromarray(rgb).convert("P"),
    }
    lum = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    near = np.abs(lum - 127.5) < 1.0  # Pillow rounds luminance to integers
    for mode, img in cases.items():
        assert img.mode == mode
        img.save(tmp_path / f"{mode}.png")
        got, ref = mask_from_image(img), read_mask(tmp_path / f"{mode}.png")
        assert got.shape == (9, 11) and got.dtype == bool
        ok = got == ref
        if mode in ("RGB", "P"):
            ok |= near
        assert ok.all(), mode
    # alpha decides when it is not opaque everywhere
    np.testing.assert_array_equal(mask_from_image(cases["RGBA"]), alpha > 0)


def test_mask_from_image_refuses_float_and_non_images():
    assert not is_pil_image(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="floating-point"):
        mask_from_image(Image.fromarray(np.zeros((2, 2), np.float32)))
    with pytest.raises(TypeError, match="PIL.Image.Image"):
        mask_from_image(np.zeros((2, 2)))


def test_morph_takes_a_pil_image_and_an_array_as_target():
    camera = otsil.Camera.default(40)
    mask = otsil.rasterize(otsil.normalize(otsil.data.load("box")), camera).mask
    img = Image.fromarray(np.where(mask, 255, 0).astype(np.uint8))
    a = otsil.morph("sphere", img, iterations=1, save=None)
    b = otsil.morph("sphere", mask, iterations=1, save=None)
    assert a.history[-1].iou == b.history[-1].iou
    assert a.history[0].iou < 1.0
