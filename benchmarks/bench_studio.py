"""otsil studio, issue 23's acceptance: raise the puppet's arm 45° and let the mesh follow.

Drives the studio's HTTP API the way its page does (``otsil/studio/static/studio.js``),
with no number typed. The acceptance edit: the user drags a box around the arm on
the image's right (the page then asks ``/api/pivot`` for the pivot where the box's
part joins the rest: the shoulder), drags the rotation handle by 45°, and presses
Follow with the page's defaults (``/api/session``'s ``defaults``, ``otsil animate``'s
settings, :mod:`otsil.animation`). The same is done for other edits, so the
defaults are not judged on one edit alone: the other arm turned, the head dragged
by one outline handle (moving least squares, the other handles pinned), a leg bent
at the knee, and two more (the other leg, a hand dragged) that were not looked at
when the defaults were chosen. Measured per edit and setting:

- wall and CPU seconds from pressing Follow to the first frame on the event
  stream (iteration 0, the start) and to the first frame of a morphed mesh,
  after a warm-up run has loaded the compiled loops;
- the IoU to the edit and the IoU *inside the edited region* (the pixels where
  the edited and the original masks differ, dilated by 5 px), recomputed here
  from the downloaded OBJ and mask, independently of the server's own figures;
- against the obvious alternatives in the same process: the same strategy at
  the library's step (0.3) and the former page default (the paper's W1 pixel
  strategy at step 0.01) through the page, and the
  library's own default, which remeshes (``otsil.morph`` with ``refine="auto"``,
  not offered by the page), on the same edited mask.

Run: ``python benchmarks/bench_studio.py`` (about 15 minutes on 2 busy cores);
``--edits arm-right-45`` for the acceptance edit alone.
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

RES = 256
ANGLE = 45.0  # the acceptance edit's turn
ITERATIONS = 100  # the page's default, checked in main()
FORMER_DEFAULT = {"strategy": "pixels-w1", "lr": 0.01}  # the page's default until this run
LIBRARY_STEP = {"strategy": "hybrid", "lr": 0.3}  # the library's Large Steps step


# ---------------------------------------------------------------------- the user's gestures
# Each returns the edit the page sends, from the masks and the server's proposals alone.


def arm_box(mask: np.ndarray) -> list[float]:
    """The acceptance edit's drag: a box around the arm on the image's right."""
    return right_arm_box(mask, pad=3.0)


def _turn(client, box, angle):
    pivot = client.ok("POST", "/api/pivot", {"box": box})["pivot"]  # what the page proposes
    return {"kind": "rotate", "box": box, "pivot": pivot, "angle": angle}


def _left_arm_box(mask):
    x0, y0, x1, y1 = right_arm_box(mask[:, ::-1], pad=3.0)
    return [mask.shape[1] - x1, y0, mask.shape[1] - x0, y1]


def _lower_leg_box(mask, side: str):
    """The box dragged around one lower leg: from the knee (the middle of the legs) down."""
    rows = np.flatnonzero(mask.any(axis=1))
    top, bottom = rows.min(), rows.max() + 1
    knee = bottom - 0.2 * (bottom - top)  # the legs are the silhouette's lowest 40%
    xs = np.nonzero(mask)[1]
    cx = xs.mean()
    if side == "right":
        return [float(cx + 2), float(knee), float(xs.max() + 3), float(bottom + 3)]
    return [float(xs.min() - 3), float(knee), float(cx - 2), float(bottom + 3)]


def _drag_handle(client, pick, by):
    """Drag the page's outline handle chosen by ``pick`` (a key on (x, y)) by ``by`` pixels."""
    handles = client.ok("GET", "/api/handles", n=16)["handles"]  # what the page shows
    k = max(range(len(handles)), key=lambda i: pick(handles[i]))
    dst = [list(p) for p in handles]
    dst[k] = [handles[k][0] + by[0], handles[k][1] + by[1]]
    return {"kind": "warp", "src": handles, "dst": dst, "method": "mls-rigid"}


#: name -> (description, gesture(client, original mask) -> edit, held out)
EDITS = {
    "arm-right-45": (
        "the arm on the image's right turned 45° up about the shoulder (the acceptance edit)",
        lambda c, m: _turn(c, arm_box(m), ANGLE),
        False,
    ),
    "arm-left-30": (
        "the other arm turned 30° up about its shoulder",
        lambda c, m: _turn(c, _left_arm_box(m), -30.0),
        False,
    ),
    "head-drag": (
        "the top handle of the head dragged 12 px right, 2 px down (MLS, the rest pinned)",
        lambda c, m: _drag_handle(c, lambda p: -p[1], (12.0, 2.0)),
        False,
    ),
    "leg-right-30": (
        "the right lower leg bent 30° outwards at the knee",
        lambda c, m: _turn(c, _lower_leg_box(m, "right"), 30.0),
        False,
    ),
    "leg-left-25": (
        "the left lower leg bent 25° outwards at the knee",
        lambda c, m: _turn(c, _lower_leg_box(m, "left"), -25.0),
        True,
    ),
    "hand-drag": (
        "the right hand's handle dragged 15 px up, 2 px in (MLS, the rest pinned)",
        lambda c, m: _drag_handle(c, lambda p: p[0], (-2.0, -15.0)),
        True,
    ),
}


# ---------------------------------------------------------------------- measuring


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


def scores(mask, original, edited) -> dict:
    from otsil.metrics import iou
    from otsil.studio.session import edit_region, region_iou

    region = edit_region(original, edited)
    return {"region_iou": region_iou(mask, edited, region), "iou": iou(mask, edited)}


def edit_through_page(server, gesture) -> tuple:
    """A new page session with the gesture's edit applied: (client, edit, original, edited)."""
    from otsil.studio.client import Client

    client = Client(server.server_address[1])
    client.start()
    original = client.mask("original")
    edit = gesture(client, original)
    client.ok("POST", "/api/edit", edit)
    return client, edit, original, client.mask()


def measure(server, gesture, options: dict) -> dict:
    """Edit on a fresh page, press Follow with ``options``; figures from the downloaded OBJ."""
    from otsil.io import load_mesh
    from otsil.raster import rasterize_mask
    from otsil.studio.session import edit_region

    client, edit, original, edited = edit_through_page(server, gesture)
    run = follow(client, options)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "final.obj"
        path.write_bytes(client.ok("GET", "/api/download/final.obj"))
        final = load_mesh(path)
    camera = server.sessions[client.session].camera
    run.update(scores(rasterize_mask(final, camera), original, edited))
    start = scores(original, original, edited)
    run.update(
        edit=edit, changed=int((edited ^ original).sum()),
        region_px=int(edit_region(original, edited).sum()),
        start_region=start["region_iou"], start_iou=start["iou"],
    )  # fmt: skip
    best = int(np.argmax(run["server_region"]))
    run["best_region"] = (run["server_region"][best], best)
    return run


def library_default(mesh, server, gesture) -> dict:
    """``otsil.morph``'s own defaults (hybrid, Large Steps 0.3, remeshing) on the same edit."""
    from otsil.morph import morph
    from otsil.raster import rasterize_mask

    client, _, original, edited = edit_through_page(server, gesture)
    camera = server.sessions[client.session].camera
    c0 = time.process_time()
    result = morph(mesh, edited, camera, iterations=ITERATIONS, normalize=False, save=None)
    run = scores(rasterize_mask(result.mesh, camera), original, edited)
    run.update(cpu=time.process_time() - c0, n=result.history[-1].iteration,
               vertices=(len(mesh.vertices), len(result.mesh.vertices)))  # fmt: skip
    return run


def rigid_arm_bound(mesh, run: dict, angle: float) -> tuple[float, float]:
    """IoUs (edited region, overall) of the arm turned rigidly in 3D: what a morph could reach."""
    from scipy.optimize import least_squares

    from otsil.camera import Camera
    from otsil.edit import rotate_region
    from otsil.raster import rasterize_mask

    camera = Camera.default(RES)
    original = rasterize_mask(mesh, camera)
    x0, y0, x1, y1 = run["edit"]["box"]
    pivot = np.asarray(run["edit"]["pivot"])
    radius = float(
        np.max(np.hypot(*(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) - pivot).T))
    )
    i, j = np.mgrid[0:RES, 0:RES] + 0.5
    box = (x0 <= j) & (j <= x1) & (y0 <= i) & (i <= y1)
    edited = rotate_region(original, pivot, angle, radius + 1.0, 0.0, region=box)
    centre = least_squares(  # the point on z = 0 that projects onto the pivot
        lambda q: camera.project(np.array([[q[0], q[1], 0.0]]))[0][0] - pivot, [0.0, 0.0]
    ).x
    uv, _ = camera.project(mesh.vertices)
    arm = (x0 <= uv[:, 0]) & (uv[:, 0] <= x1) & (y0 <= uv[:, 1]) & (uv[:, 1] <= y1)
    t = np.deg2rad(angle)  # counter-clockwise on screen is counter-clockwise in x right, y up
    v = mesh.vertices.copy()
    d = v[arm, :2] - centre
    v[arm, 0] = centre[0] + d[:, 0] * np.cos(t) - d[:, 1] * np.sin(t)
    v[arm, 1] = centre[1] + d[:, 0] * np.sin(t) + d[:, 1] * np.cos(t)
    s = scores(rasterize_mask(mesh.with_vertices(v), camera), original, edited)
    return s["region_iou"], s["iou"]


def row(edit: str, label: str, options: dict, r: dict) -> str:
    ff, fs, total, n = r["first_frame"], r["first_step_frame"], r["total"], r["done"]["iteration"]
    return (
        f"| {edit} | {label}: {options['strategy']}, lr {options['lr']:g} "
        f"| {ff[0]:.2f} ({ff[1]:.2f}) | {fs[0]:.2f} ({fs[1]:.2f}) "
        f"| {total[0] / n:.2f} ({total[1] / n:.2f}) "
        f"| {r['start_iou']:.3f} → {r['iou']:.3f} "
        f"| {r['start_region']:.3f} → **{r['region_iou']:.3f}** "
        f"| {r['best_region'][0]:.3f} at it {r['best_region'][1]} "
        f"| {'✓' if r['region_iou'] >= 0.9 else '✗'} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="print, do not touch RESULTS.md")
    parser.add_argument(
        "--edits", default=",".join(EDITS), help=f"comma-separated, of {', '.join(EDITS)}"
    )
    parser.add_argument("--no-alternatives", action="store_true", help="the page's defaults only")
    args = parser.parse_args()
    names = args.edits.split(",")
    unknown = sorted(set(names) - set(EDITS))
    if unknown:
        parser.error(f"unknown edits {unknown}; choose from {', '.join(EDITS)}")
    os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")

    from otsil import data, normalize
    from otsil.studio import FollowOptions, make_server
    from otsil.studio.client import Client, running

    mesh = normalize(data.load("puppet"))
    defaults = FollowOptions().to_json()
    assert defaults["iterations"] == ITERATIONS
    page = {k: defaults[k] for k in ("strategy", "lr", "iterations")}  # what the page sends
    settings = [("page defaults", page)]
    if not args.no_alternatives:
        settings.append(("library's step", {**page, **LIBRARY_STEP}))
        settings.append(("former page default", {**page, **FORMER_DEFAULT}))
    rows, lib_rows, results = [], [], {}
    with running(make_server(mesh, RES, name="puppet")) as server:
        warm = Client(server.server_address[1])  # load the compiled loops once
        warm.start()
        warm.ok("POST", "/api/edit", _turn(warm, right_arm_box(warm.mask("original")), 10.0))
        for _, options in settings:
            follow(warm, {**options, "iterations": 2})
        for name in names:
            text, gesture, held_out = EDITS[name]
            label = f"{name}{' (held out)' if held_out else ''}"
            for setting, options in settings:
                r = measure(server, gesture, options)
                results[name, setting] = r
                print(name, setting, {k: v for k, v in r.items() if k != "server_region"},
                      flush=True)  # fmt: skip
                rows.append(row(label, setting, options, r))
            if not args.no_alternatives:
                lib = library_default(mesh, server, gesture)
                print(name, "library default", lib, flush=True)
                lib_rows.append(
                    f"| {label} | {lib['iou']:.3f} | **{lib['region_iou']:.3f}** "
                    f"| {lib['vertices'][0]} → {lib['vertices'][1]} "
                    f"| {lib['cpu'] / lib['n']:.2f} |"
                )
    load = os.getloadavg()[0]
    described = [f"- `{n}`: {EDITS[n][0]}; {results[n, 'page defaults']['changed']} pixels "
                 f"changed, edited region {results[n, 'page defaults']['region_px']} pixels"
                 f"{' (held out)' if EDITS[n][2] else ''}." for n in names]  # fmt: skip
    body = [
        "## otsil studio: the puppet's arm raised 45°, and other edits (`bench_studio`, issue 23)",
        "",
        f"The studio's HTTP API driven as its page does, {RES}² silhouette of the puppet, "
        "nothing typed: each edit is a gesture (a box dragged around a limb and turned about "
        "the pivot the page proposes where the part joins the rest, or one outline handle "
        f"dragged), then Follow with the page's defaults ({page}: `otsil animate`'s, "
        "`otsil.animation`; no remeshing) and, in the same process, the same strategy at the "
        f"library's Large Steps step ({LIBRARY_STEP}) and the former page default "
        f"({FORMER_DEFAULT}). Each run is on a fresh page. Times in seconds from pressing "
        "Follow, wall (CPU of the whole process, server included, in brackets), after a "
        "warm-up run that loaded the compiled loops; *first frame* is iteration 0 (the start, "
        "shaded, with the edit's outline), *first step frame* the first morphed one "
        "(iteration 1; then a frame every 2 iterations). IoUs are recomputed from the "
        "downloaded OBJ and mask; the *edited region* is the pixels where the edited and "
        "original masks differ, dilated by 5 px; *best* is the server's per-iteration figure. "
        "The edits (*held out*: not looked at when the defaults were chosen):",
        "",
        *described,
        "",
        "| edit | run | first frame | first step frame | s / iteration | IoU "
        "| IoU in edited region | best in region | ≥ 0.9 |",
        "|---|---|---:|---:|---:|---:|---:|---:|:-:|",
        *rows,
    ]
    if lib_rows:
        body += [
            "",
            f"The library's own default on the same edited masks (`otsil.morph(mesh, edited, "
            f"camera, iterations={ITERATIONS}, normalize=False)`: hybrid, Large Steps at its "
            "own step size, remeshing every 10 iterations to 3 px edges), which the page does "
            "not offer (an animation keeps the mesh's faces):",
            "",
            "| edit | IoU | IoU in edited region | vertices | CPU s / iteration |",
            "|---|---:|---:|---:|---:|",
            *lib_rows,
        ]
    if "arm-right-45" in names:
        bound = rigid_arm_bound(mesh, results["arm-right-45", "page defaults"], ANGLE)
        body += [
            "",
            "Reference, not a morph: the mesh's vertices whose projections fall in the "
            "acceptance edit's box turned rigidly by 45° in 3D about the view axis through "
            f"the pivot (on z = 0) reach IoU {bound[0]:.3f} in the edited region "
            f"({bound[1]:.3f} overall).",
        ]
    body += [
        "",
        "Targets (issue 23): first frame within 2 s once the compiled loops are loaded; "
        "IoU ≥ 0.9 inside the edited region with the page's defaults, for the arm turned 45°.",
        "",
        f"Load average at the end of the run: {load:.2f} on {os.cpu_count()} cores.",
    ]
    text = "\n".join(body)
    print(text)
    if not args.no_write:
        write_section("bench_studio", text)


if __name__ == "__main__":
    main()
