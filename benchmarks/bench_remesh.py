"""Isotropic remeshing: otsil.remesh against gpytoolbox's and pymeshlab's (issue 17).

A morph's mesh after stretching: a 5k-face sphere scaled (3, 1, 0.6), so its
faces are long and thin. Each remesher takes it to a target edge length chosen
for about 2.5k, 10k and 40k equilateral faces, with the same number of
iterations (5). Timings are CPU seconds (``time.process_time``, all threads)
and wall seconds, medians of interleaved repeats, so machine load hits every
remesher alike. The quality columns are measured on each output by the same
code: closed and consistently oriented, Euler characteristic kept, share of
edges within [0.5, 2]× target, the 5th percentile of the minimum angle, the
share of faces below 10% of the median area, the largest distance of a vertex
from the input surface, and whether a second run gives the same arrays.
``otsil.mesh.subdivide`` (the refinement otsil has without remeshing: every face
split in four, long faces stay long) is timed to at least the asked face count.

Run from the repository root: ``PYTHONPATH=. python benchmarks/bench_remesh.py
[--repeats 3] [--no-write]`` (gpytoolbox and pymeshlab are optional: a remesher
that is not installed is listed as such).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import igl
import numpy as np

from otsil import shapes
from otsil.mesh import Mesh, edges, face_areas, subdivide
from otsil.quality import min_angles, signed_volume, small_face_share
from otsil.remesh import RemeshOptions, remesh

ITERATIONS = 5
SIZES = (2_500, 10_000, 40_000)


def _input() -> Mesh:
    s = shapes.sphere(4)
    return Mesh(s.vertices * [3.0, 1.0, 0.6], s.faces)


def _target(m: Mesh, n_faces: int) -> float:
    return float(np.sqrt(face_areas(m.vertices, m.faces).sum() / (n_faces * np.sqrt(3) / 4)))


def _otsil(m: Mesh, t: float):
    r = remesh(m, t, options=RemeshOptions(iterations=ITERATIONS))
    return r.vertices, r.faces


def _gpytoolbox(m: Mesh, t: float):
    import gpytoolbox

    v, f = gpytoolbox.remesh_botsch(
        np.array(m.vertices, dtype=np.float64), np.array(m.faces, dtype=np.int32), ITERATIONS, t
    )
    return v, f


def _pymeshlab(m: Mesh, t: float):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.array(m.vertices), np.array(m.faces, dtype=np.int32)))
    ms.meshing_isotropic_explicit_remeshing(iterations=ITERATIONS, targetlen=pymeshlab.PureValue(t))
    out = ms.current_mesh()
    return out.vertex_matrix(), out.face_matrix()


REMESHERS = {"otsil.remesh": _otsil, "gpytoolbox": _gpytoolbox, "pymeshlab": _pymeshlab}


def _available(name: str) -> str | None:
    """None if the remesher can run here, else why not."""
    if name == "otsil.remesh":
        return None
    try:
        __import__(name)
    except ImportError as exc:
        return f"not installed ({exc})"
    return None


def _quality(m: Mesh, v, f, t: float) -> dict:
    f = np.asarray(f, dtype=np.int64)
    v = np.asarray(v, dtype=np.float64)
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = len(v)
    key = d[:, 0] * n + d[:, 1]
    rev = d[:, 1] * n + d[:, 0]
    oriented = bool(np.unique(key).size == key.size and np.all(np.isin(rev, key)))
    e = edges(f)
    length = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    euler = n - len(e) + len(f)
    e0 = edges(m.faces)
    euler0 = m.n_vertices - len(e0) + m.n_faces
    out = Mesh(v, f)
    sq, _, _ = igl.point_mesh_squared_distance(v, np.array(m.vertices), np.array(m.faces))
    return {
        "faces": len(f),
        "closed+oriented": oriented,
        "euler kept": euler == euler0,
        "volume sign": int(np.sign(signed_volume(v, f))),
        "in [0.5,2]t": float(np.mean((length >= 0.5 * t) & (length <= 2 * t))),
        "min angle p5": float(np.percentile(min_angles(out), 5)),
        "small faces": small_face_share(out),
        "max dist / t": float(np.sqrt(sq.max()) / t),
    }


def run(repeats: int) -> tuple[list[dict], list[str]]:
    m = _input()
    rows, notes = [], []
    for size in SIZES:
        t = _target(m, size)
        names = [k for k in REMESHERS if _available(k) is None]
        for k in REMESHERS:
            if k not in names:
                notes.append(f"{k}: {_available(k)}")
        for name in names:  # warm up (numba's cache, imports) outside the timings
            REMESHERS[name](m, t)
        cpu = {k: [] for k in names}
        wall = {k: [] for k in names}
        result = {}
        for _ in range(repeats):  # interleaved: load hits every remesher alike
            for name in names:
                w0, c0 = time.perf_counter(), time.process_time()
                v, f = REMESHERS[name](m, t)
                cpu[name].append(time.process_time() - c0)
                wall[name].append(time.perf_counter() - w0)
                if name in result:
                    same = np.array_equal(result[name][0], v) and np.array_equal(result[name][1], f)
                    result[name] = (v, f, result[name][2] and same)
                else:
                    result[name] = (v, f, True)
        base = statistics.median(cpu["otsil.remesh"])
        for name in names:
            v, f, same = result[name]
            c = statistics.median(cpu[name])
            rows.append(
                {
                    "size": size,
                    "remesher": name,
                    "cpu": c,
                    "wall": statistics.median(wall[name]),
                    "ratio": c / base,
                    "deterministic": same,
                    **_quality(m, v, f, t),
                }
            )
        # subdivision to at least the face count: the refinement otsil has without remeshing
        levels = max(0, int(np.ceil(np.log(size / m.n_faces) / np.log(4))))
        s = m
        c0 = time.process_time()
        for _ in range(levels):
            s = subdivide(s)
        c = time.process_time() - c0
        notes.append(
            f"{size} faces: subdivide x{levels} gives {s.n_faces} faces in {c:.3f} CPU s "
            f"({c / base:.2f}x otsil.remesh); its longest edge is "
            f"{np.linalg.norm(np.diff(s.vertices[edges(s.faces)], axis=1), axis=2).max() / t:.1f}"
            " target lengths"
        )
    return rows, notes


def table(rows: list[dict], notes: list[str], repeats: int, load: float) -> str:
    cols = [
        "size",
        "remesher",
        "faces",
        "cpu",
        "wall",
        "ratio",
        "closed+oriented",
        "euler kept",
        "volume sign",
        "in [0.5,2]t",
        "min angle p5",
        "small faces",
        "max dist / t",
        "deterministic",
    ]
    head = {
        "size": "faces asked",
        "cpu": "CPU s",
        "wall": "wall s",
        "ratio": "CPU / otsil",
    }
    lines = [
        "## Isotropic remeshing (issue 17)",
        "",
        f"Input: `shapes.sphere(4)` scaled (3, 1, 0.6), 5120 faces; target length for the asked "
        f"face count, {ITERATIONS} iterations each; median of {repeats} interleaved repeats; "
        f"CPU seconds count every thread; load average {load:.1f} at the start (a shared "
        "machine: compare the ratios, not the seconds). *max dist / t*: largest distance of an "
        "output vertex from the input surface, in target lengths. Written by "
        "`benchmarks/bench_remesh.py`.",
        "",
        "| " + " | ".join(head.get(c, c) for c in cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for r in rows:
        cells = []
        for c in cols:
            x = r[c]
            if c == "max dist / t":
                cells.append(f"{x:.1e}")
            elif isinstance(x, float):
                cells.append(f"{x:.3f}")
            else:
                cells.append(str(x))
        lines.append("| " + " | ".join(cells) + " |")
    lines += [""] + [f"- {n}" for n in dict.fromkeys(notes)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows, notes = run(args.repeats)
    body = table(rows, notes, args.repeats, load)
    print(body)
    if not args.no_write:
        from _results import write_section

        write_section("bench_remesh", body)


if __name__ == "__main__":
    main()
