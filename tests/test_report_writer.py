"""Outputs prepared on a thread while the run goes on are those written after it."""

from __future__ import annotations

import threading

import numpy as np

from otsil.morph import morph, prepare_target
from otsil.report import BestMesh, RunRecord, SnapshotWriter, write_outputs

SETTINGS = dict(
    source="puppet", target="blob", strategy="centroids", iterations=6, resolution=64, save=2,
    refine=None,
)  # fmt: skip


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != "run.json"}


def test_snapshot_writer_gives_the_files_of_write_outputs(tmp_path):
    alone, ahead = tmp_path / "alone", tmp_path / "ahead"
    alone.mkdir()
    ahead.mkdir()
    best = BestMesh()
    result = morph(callback=best, **SETTINGS)
    write_outputs(result, alone, label="a", best=best)

    mask, camera = prepare_target("blob", None, 64, True)
    record = RunRecord(ahead, ["test"], [], {})
    writer = SnapshotWriter(ahead, 2, camera, mask, record)
    best2 = BestMesh(then=writer)
    result2 = morph(callback=best2, **SETTINGS)
    writer.close()
    frames = writer.frames(result2)
    # the saved iterations the callback saw (the start is not among them) are rendered ahead
    assert sorted(frames) == [2, 4, 6]
    assert {"mesh_0002.obj", "mesh_0004.obj", "mesh_0006.obj"} <= set(record.doc["files"])
    write_outputs(result2, ahead, label="a", best=best2, record=record, frames=frames)
    a, b = _files(alone), _files(ahead)
    assert a.keys() == b.keys() and "morph.gif" in a and "mesh_0004.obj" in a
    for name in a:
        if not name.startswith("history"):  # the history holds the stages' seconds
            assert a[name] == b[name], name
    assert not [t for t in threading.enumerate() if t.name.startswith("otsil-outputs")]


def test_frames_of_another_mesh_are_not_used(tmp_path):
    # a frame rendered for a mesh the result does not hold at that iteration is dropped
    mask, camera = prepare_target("blob", None, 64, True)
    writer = SnapshotWriter(tmp_path, 2, camera, mask)
    result = morph(callback=writer, **SETTINGS)
    other = morph(**{**SETTINGS, "source": "sphere"})
    assert sorted(writer.frames(result)) == [2, 4, 6]
    assert writer.frames(other) == {}
    assert not np.array_equal(other.mesh.vertices[:3], result.mesh.vertices[:3])
