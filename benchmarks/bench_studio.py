"""otsil studio, issue 23's acceptance: raise the puppet's arm 45° and let the mesh follow.

Drives the studio's HTTP API the way its page does (``otsil/studio/static/studio.js``),
with no number typed: the user drags a box around the arm on the image's right
(the page then asks ``/api/pivot`` for the pivot where the box's part joins the
rest: the shoulder), drags the rotation handle by 45°, and presses Follow with
the page's defaults (``/api/session``'s ``defaults``, ``otsil animate``'s
settings). Measured:

- wall and CPU seconds from pressing Follow to the first frame on the event
  stream (iteration 0, the start) and to the first frame of a morphed mesh,
  after a warm-up run has loaded the compiled loops;
- the IoU to the edit and the IoU *inside the edited region* (the pixels where
  the edited and the original masks differ, dilated by 5 px), recomputed here
  from the downloaded OBJ and mask, independently of the server's own figures;
- the same for the page's other pixel strategy (W2, ``pixels``) at the same step
  size, the obvious alternative, in the same process.

Run: ``python benchmarks/bench_studio.py`` (about 4 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks"), str(ROOT / "tests")]
from _results import write_section  # noqa: E402
from test_studio import right_arm_box  # noqa: E402  (the user's drag around the arm)


def arm_box(mask: np.ndarray) -> list[float]:
    return right_arm_box(mask, pad=3.0)


ANGLE = 45.0
RES = 256


def follow(client, options: dict) -> dict:
    """Press Follow with ``options``; time the event stream; the figures of the run."""
    t0, c0 = time.perf_counter(), time.process_time()
    client.ok("POST", "/api/follow", options)
    seen: dict = {}

    def on_event(name, data):
        now = time.perf_counter() - t0, time.process_time() - c0
        if name == "frame" and "first_frame" not in seen:
            seen["first_frame"] = now
        elif name == "frame" and data["iteration"] > 0 and "first_step_frame" not in seen:
            seen["first_step_frame"] = (*now, data["iteration"])
        if name in ("frame", "progress"):
            seen.setdefault("server_region", []).append(data["region_iou"])

    events = client.events(on_event)
    seen["total"] = time.perf_counter() - t0, time.process_time() - c0
    seen["done"] = events[-1][1] if events[-1][0] == "done" else {"failed": events[-1][1]}
    return seen


def measure(server, options: dict) -> dict:
    from otsil.io import load_mesh
    from otsil.metrics import iou
    from otsil.raster import rasterize_mask
    from otsil.studio.client import Client
    from otsil.studio.session import edit_region, region_iou

    client = Client(server.server_address[1])
    client.start()
    original = client.mask("original")
    box = arm_box(original)  # the drag
    pivot = client.ok("POST", "/api/pivot", {"box": box})["pivot"]  # what the page shows
    client.ok("POST", "/api/edit", {"kind": "rotate", "box": box, "pivot": pivot, "angle": ANGLE})
    edited = client.mask()
    run = follow(client, options)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "final.obj"
        path.write_bytes(client.ok("GET", "/api/download/final.obj"))
        final = load_mesh(path)
    session = server.sessions[client.session]
    mask = rasterize_mask(final, session.camera)
    region = edit_region(original, edited)
    run.update(
        box=box, pivot=pivot, changed=int((edited ^ original).sum()), region_px=int(region.sum()),
        start_region=region_iou(original, edited, region), start_iou=iou(original, edited),
        region_iou=region_iou(mask, edited, region), iou=iou(mask, edited),
    )  # fmt: skip
    best = int(np.argmax(run["server_region"]))
    run["best_region"] = (run["server_region"][best], best)
    return run


def rigid_arm_bound(mesh, run: dict) -> tuple[float, float]:
    """IoUs (edited region, overall) of the arm turned rigidly in 3D: what a morph could reach."""
    from scipy.optimize import least_squares

    from otsil.camera import Camera
    from otsil.edit import rotate_region
    from otsil.metrics import iou
    from otsil.raster import rasterize_mask
    from otsil.studio.session import edit_region, region_iou

    camera = Camera.default(RES)
    original = rasterize_mask(mesh, camera)
    x0, y0, x1, y1 = run["box"]
    pivot = np.asarray(run["pivot"])
    radius = float(
        np.max(np.hypot(*(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) - pivot).T))
    )
    i, j = np.mgrid[0:RES, 0:RES] + 0.5
    box = (x0 <= j) & (j <= x1) & (y0 <= i) & (i <= y1)
    edited = rotate_region(original, pivot, ANGLE, radius + 1.0, 0.0, region=box)
    region = edit_region(original, edited)
    centre = least_squares(  # the point on z = 0 that projects onto the pivot
        lambda q: camera.project(np.array([[q[0], q[1], 0.0]]))[0][0] - pivot, [0.0, 0.0]
    ).x
    uv, _ = camera.project(mesh.vertices)
    arm = (x0 <= uv[:, 0]) & (uv[:, 0] <= x1) & (y0 <= uv[:, 1]) & (uv[:, 1] <= y1)
    t = np.deg2rad(ANGLE)  # counter-clockwise on screen is counter-clockwise in x right, y up
    v = mesh.vertices.copy()
    d = v[arm, :2] - centre
    v[arm, 0] = centre[0] + d[:, 0] * np.cos(t) - d[:, 1] * np.sin(t)
    v[arm, 1] = centre[1] + d[:, 0] * np.sin(t) + d[:, 1] * np.cos(t)
    turned = rasterize_mask(mesh.with_vertices(v), camera)
    return region_iou(turned, edited, region), iou(turned, edited)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="print, do not touch RESULTS.md")
    args = parser.parse_args()
    os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")

    from otsil import data, normalize
    from otsil.studio import FollowOptions, make_server
    from otsil.studio.client import Client, running

    mesh = normalize(data.load("puppet"))
    defaults = FollowOptions().to_json()
    page = {k: defaults[k] for k in ("strategy", "lr", "iterations")}  # what the page sends
    rows, results = [], {}
    with running(make_server(mesh, RES, name="puppet")) as server:
        warm = Client(server.server_address[1])  # load the compiled loops once
        warm.start()
        box = arm_box(warm.mask("original"))
        pivot = warm.ok("POST", "/api/pivot", {"box": box})["pivot"]
        warm.ok("POST", "/api/edit", {"kind": "rotate", "box": box, "pivot": pivot, "angle": 10})
        for strategy in ("pixels-w1", "pixels"):
            follow(warm, {**page, "strategy": strategy, "iterations": 2})
        for label, options in (
            ("page defaults", page),
            ("W2 (`pixels`), same step", {**page, "strategy": "pixels"}),
            ("centroids, same step", {**page, "strategy": "centroids"}),
            ("vertices, same step", {**page, "strategy": "vertices"}),
        ):
            r = measure(server, options)
            results[label] = r
            print(label, {k: v for k, v in r.items() if k != "server_region"}, flush=True)
            ff, fs, total, done = r["first_frame"], r["first_step_frame"], r["total"], r["done"]
            n = done["iteration"]
            rows.append(
                f"| {label}: {options['strategy']}, lr {options['lr']:g}, "
                f"{options['iterations']} it "
                f"| {ff[0]:.2f} ({ff[1]:.2f}) | {fs[0]:.2f} ({fs[1]:.2f}), it {fs[2]} "
                f"| {total[0] / n:.2f} ({total[1] / n:.2f}) "
                f"| {r['start_iou']:.3f} → {r['iou']:.3f} "
                f"| {r['start_region']:.3f} → **{r['region_iou']:.3f}** "
                f"| {r['best_region'][0]:.3f} at it {r['best_region'][1]} "
                f"| {'✓' if r['region_iou'] >= 0.9 else '✗'} |"
            )
    first = next(iter(results.values()))
    bound = rigid_arm_bound(mesh, first)
    load = os.getloadavg()[0]
    body = "\n".join([
        "## otsil studio: the puppet's arm raised 45° (`bench_studio`, issue 23)",
        "",
        f"The studio's HTTP API driven as its page does, {RES}² silhouette, nothing typed: a "
        f"box dragged around the arm on the image's right ({first['box']}), the pivot the page "
        f"proposes where the box's part joins the rest ({[round(v, 1) for v in first['pivot']]}, "
        f"the shoulder), the rotation handle dragged by {ANGLE:g}° ({first['changed']} pixels "
        f"changed), then Follow with the page's defaults ({page}, `otsil animate`'s) and, in the "
        "same process, the page's other strategies at the same step. Times in seconds from "
        "pressing Follow, wall (CPU of the whole process, server included, in brackets), after a "
        "warm-up run that loaded the compiled loops; *first frame* is iteration 0 (the start, "
        "shaded, with the edit's outline), *first step frame* the first morphed one (iteration "
        "1; then a frame every 2 iterations). IoUs are recomputed from the downloaded OBJ and "
        "mask; the *edited region* is the pixels where the edited and original masks differ, "
        f"dilated by 5 px ({first['region_px']} pixels); *best* is the server's per-iteration "
        "figure.",
        "",
        "| run | first frame | first step frame | s / iteration | IoU | IoU in edited region "
        "| best in region | ≥ 0.9 |",
        "|---|---:|---:|---:|---:|---:|---:|:-:|",
        *rows,
        "",
        "Reference, not a morph: the mesh's vertices whose projections fall in the box "
        f"turned rigidly by {ANGLE:g}° in 3D about the view axis through the pivot (on z = 0) "
        f"reach IoU {bound[0]:.3f} in the edited region ({bound[1]:.3f} overall), so the edit "
        "is one a mesh can match; the morphs stop short of it.",
        "",
        "Targets (issue 23): first frame within 2 s once the compiled loops are loaded; IoU ≥ 0.9 "
        "inside the edited region with the page's defaults.",
        "",
        f"Load average at the end of the run: {load:.2f} on {os.cpu_count()} cores.",
    ])  # fmt: skip
    print(body)
    if not args.no_write:
        write_section("bench_studio", body)


if __name__ == "__main__":
    main()
