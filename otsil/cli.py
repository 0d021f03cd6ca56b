"""The ``otsil`` command line.

Every user mistake (a missing file, a bad option value, an empty mask) ends
in one line on stderr and exit status 2; tracebacks are for bugs only.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["main"]

USER_ERRORS = (ValueError, TypeError, OSError)
#: Large Steps step size of ``otsil animate``: an edit moves a part a little, and the library
#: default (0.3, for metamorphoses) makes the pixel strategies overshoot (docs/results.md,
#: animation, for W1; W2 at 256² likewise: best IoU 0.971 at 0.01, never above the start at 0.3).
ANIMATE_LR = 0.01


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, like every other user mistake
        self.exit(2, f"{self.prog}: error: {message}\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _load_source(spec: str, normalize: bool):
    from otsil.data import resolve_mesh
    from otsil.mesh import normalize as normalize_mesh

    mesh = resolve_mesh(spec)
    return normalize_mesh(mesh) if normalize else mesh


def cmd_render(args: argparse.Namespace) -> int:
    from otsil.camera import Camera
    from otsil.io import write_mask
    from otsil.raster import rasterize_mask

    mesh = _load_source(args.mesh, not args.no_normalize)
    camera = Camera.default(args.res, view=args.view)
    mask = rasterize_mask(mesh, camera)
    write_mask(args.out, mask, overwrite=args.force)
    print(f"wrote {args.out} ({args.res}x{args.res}, {int(mask.sum())} foreground pixels)")
    return 0


def cmd_morph(args: argparse.Namespace) -> int:
    from otsil.morph import morph
    from otsil.report import snapshot_name, write_outputs

    if (args.target is None) == (args.views is None):
        raise ValueError("give either a TARGET or --views FILE (not both)")
    if args.views:
        from otsil.multiview import load_views

        target, name = load_views(args.views), Path(args.views).stem
    else:
        target, name = args.target, Path(args.target).stem
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.force:
        raise ValueError(f"output folder {out} exists and is not empty; pass --force or pick --out")
    out.mkdir(parents=True, exist_ok=True)

    def save_snapshot(record, mesh):  # written as we go, so an interruption keeps them
        from otsil.io import save_mesh

        if record.iteration % args.save_every == 0:
            save_mesh(mesh, out / snapshot_name(record.iteration), overwrite=True)

    result = morph(
        args.source,
        target,
        strategy=args.strategy,
        integrator=args.integrator,
        iterations=args.iters,
        resolution=args.res,
        normalize=not args.no_normalize,
        target_iou=args.target_iou,
        save=args.save_every,
        callback=save_snapshot,
        progress=not args.quiet,
        combine=args.combine,
        dump=args.dump,
    )
    write_outputs(result, out, label=f"{Path(args.source).stem} -> {name}")
    first, last = result.history[0], result.history[-1]
    print(
        f"IoU {first.iou:.4f} -> {last.iou:.4f} after {last.iteration} iterations "
        f"({result.stopped}); outputs in {out}"
    )
    return _exit_status(result)


def cmd_experiment(args: argparse.Namespace) -> int:
    from otsil.executor import open_executor, require_distributed
    from otsil.experiments import run_experiment, sweeps

    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.force:
        raise ValueError(f"output folder {out} exists and is not empty; pass --force or pick --out")
    spread = args.workers is not None or args.scheduler is not None
    if spread and args.name not in sweeps():
        raise ValueError(f"{args.name} runs one morph at a time; --workers and --scheduler "
                         f"apply to {', '.join(sweeps())}")  # fmt: skip
    try:
        if spread:
            require_distributed()
    except ImportError as err:  # no dask: say how to install it
        raise ValueError(str(err)) from None
    with open_executor(args.workers, args.scheduler) as ex:
        run_experiment(args.name, out, quick=args.quick, executor=ex if spread else None)
    print(f"{args.name}: outputs in {out}")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from otsil import batch
    from otsil.executor import require_distributed

    try:
        require_distributed()
    except ImportError as err:
        raise ValueError(str(err)) from None
    jobs = batch.read_jobs(args.jobs)  # a bad table is refused before a cluster starts
    say = None if args.quiet else lambda line: print(line, flush=True)
    records = batch.run(jobs, args.out, workers=args.workers, scheduler=args.scheduler,
                        force=args.force, max_jobs=args.max_jobs, progress=say)  # fmt: skip
    counts = {s: sum(r["status"] == s for r in records) for s in ("done", "failed", "pending")}
    print(f"{counts['done']} done, {counts['failed']} failed, {counts['pending']} pending; "
          f"summary in {Path(args.out) / 'summary.csv'}")  # fmt: skip
    return 1 if counts["failed"] else 0


def _numbers(text: str, count: tuple[int, ...], what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in count or not all(map(math.isfinite, values)):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return values


def _rotate_spec(text: str) -> list[float]:
    return _numbers(text, (4, 5), "PX,PY,ANGLE,RADIUS[,FALLOFF] (pixels, degrees)")


def _warp_spec(text: str) -> tuple[list[list[float]], list[list[float]]]:
    src, dst = [], []
    for pair in filter(None, (p.strip() for p in text.split(";"))):
        if pair.count(":") != 1:
            raise argparse.ArgumentTypeError(
                f"expected 'x1,y1:x2,y2;...' (source:destination pairs), got {pair!r}"
            )
        a, b = pair.split(":")
        src.append(_numbers(a, (2,), "a point x,y"))
        dst.append(_numbers(b, (2,), "a point x,y"))
    if not src:
        raise argparse.ArgumentTypeError("--warp needs at least one pair 'x1,y1:x2,y2'")
    return src, dst


def _box_spec(text: str) -> list[float]:
    box = _numbers(text, (4,), "X0,Y0,X1,Y1 (pixels)")
    if not (box[0] < box[2] and box[1] < box[3]):
        raise argparse.ArgumentTypeError(f"expected X0 < X1 and Y0 < Y1, got {text!r}")
    return box


def _box_region(shape, box):
    import numpy as np

    x0, y0, x1, y1 = box
    x, y = np.arange(shape[1]) + 0.5, np.arange(shape[0]) + 0.5  # pixel centres
    return ((y0 <= y) & (y <= y1))[:, None] & ((x0 <= x) & (x <= x1))[None, :]


def cmd_edit_mask(args: argparse.Namespace) -> int:
    from otsil.edit import rotate_region, warp_points
    from otsil.io import read_mask, write_mask

    if Path(args.out).resolve() == Path(args.input).resolve():
        raise ValueError("--out is the input image; write the edit to a new file")
    if Path(args.out).exists() and not args.force:
        raise ValueError(f"{args.out} already exists; pass --force to replace it")
    mask = read_mask(args.input)
    if args.box is not None and args.rotate is None:
        raise ValueError("--box selects the part that --rotate turns; give --rotate too")
    if args.rotate is not None:
        px, py, angle, radius, *rest = args.rotate
        region = None if args.box is None else _box_region(mask.shape, args.box)
        falloff = rest[0] if rest else None
        edited = rotate_region(mask, (px, py), angle, radius, falloff, region=region)
    else:
        edited = warp_points(mask, *args.warp, method=args.method)
    write_mask(args.out, edited, overwrite=args.force)
    changed = int((edited ^ mask).sum())
    print(f"wrote {args.out} ({changed} pixels changed, {int(edited.sum())} foreground)")
    return 0


def _animation_frame(mesh, camera, target, resolution: int):
    """Shaded mesh with the edited silhouette's outline in red, (H, W, 3) uint8."""
    import numpy as np
    from skimage.transform import resize

    from otsil.render import overlay_outline, shade

    cam = camera.with_resolution(resolution)
    img = shade(mesh, cam)
    outline = resize(target.astype(float), img.shape[:2], order=1, anti_aliasing=True) > 0.5
    img = overlay_outline(img, outline, width=max(1, resolution // 256))
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def cmd_animate(args: argparse.Namespace) -> int:
    import imageio.v3 as iio

    from otsil.camera import Camera
    from otsil.integrators import INTEGRATORS
    from otsil.io import atomic_path, read_mask, save_mesh
    from otsil.metrics import check_mask
    from otsil.morph import morph
    from otsil.report import write_history
    from otsil.strategies import Pixels, make_strategy

    target = check_mask(read_mask(args.edited), "edited mask")
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.force:
        raise ValueError(f"output folder {out} exists and is not empty; pass --force or pick --out")
    source = _load_source(args.mesh, not args.no_normalize)
    # refuse a bad name before anything is written; --pixel-res goes to every pixel strategy
    pixels = isinstance(make_strategy(args.strategy), Pixels)
    if args.integrator not in INTEGRATORS:
        raise ValueError(
            f"unknown integrator {args.integrator!r}; choose one of {', '.join(INTEGRATORS)}"
        )
    (out / "frames").mkdir(parents=True, exist_ok=True)
    h, w = target.shape
    camera = Camera.default((w, h), view=args.view)
    frames: list = []

    def write_frame(iteration: int, mesh) -> None:  # as we go: an interruption keeps them
        if iteration % args.save_every == 0:
            frames.append(_animation_frame(mesh, camera, target, args.frame_res))
            with atomic_path(out / "frames" / f"frame_{iteration:04d}.png", True) as tmp:
                iio.imwrite(tmp, frames[-1])

    write_frame(0, source)
    lr = args.lr if args.lr is not None or args.integrator != "largesteps" else ANIMATE_LR
    result = morph(
        source,
        target,
        camera,
        strategy=args.strategy,
        integrator=args.integrator,
        iterations=args.iters,
        normalize=False,
        save=args.save_every,
        integrator_options=None if lr is None else {"lr": lr},
        strategy_options={"resolution": args.pixel_res} if pixels else None,
        callback=lambda record, mesh: write_frame(record.iteration, mesh),
        progress=not args.quiet,
    )
    save_mesh(result.mesh, out / "final.obj", overwrite=True)
    write_history(result, out)
    with atomic_path(out / "animation.gif", overwrite=True) as tmp:
        iio.imwrite(tmp, frames, extension=".gif", duration=1000 / args.fps, loop=0)
    first, last = result.history[0], result.history[-1]
    print(
        f"IoU to the edit {first.iou:.4f} -> {last.iou:.4f} after {last.iteration} iterations "
        f"({result.stopped}); {len(frames)} frames and animation.gif in {out}"
    )
    return _exit_status(result)


def cmd_studio(args: argparse.Namespace) -> int:
    from otsil.studio import make_server, serve

    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port must be 0 (any free port) to 65535, got {args.port}")
    mesh = _load_source(args.mesh, not args.no_normalize)
    server = make_server(mesh, args.res, host=args.host, port=args.port, name=Path(args.mesh).stem)
    serve(server)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from otsil.demo import run_demo

    return run_demo(Path(args.out), force=args.force, quiet=args.quiet)


def build_parser() -> argparse.ArgumentParser:
    from otsil.strategies import STRATEGIES, strategy_help  # the registry names every choice

    parser = _Parser(
        prog="otsil",
        description="Deform a mesh until its silhouette matches a target, by optimal transport.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("render", help="render a mesh's binary silhouette to an image")
    p.add_argument("mesh", help="mesh file (obj, ply, off, stl, glb) or a registry name")
    p.add_argument("--res", type=_positive_int, default=512, help="image size in pixels")
    p.add_argument(
        "--view",
        default="front",
        choices=["front", "back", "left", "right", "top", "bottom"],
        help="default camera direction (front looks along -z)",
    )
    p.add_argument("--out", required=True, help="output image (PNG)")
    p.add_argument("--no-normalize", action="store_true", help="render the mesh as stored")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(run=cmd_render)

    p = sub.add_parser("morph", help="deform SOURCE until its silhouette matches TARGET")
    p.add_argument("source", help="source mesh: a file or a registry name (otsil.data.names())")
    p.add_argument(
        "target",
        nargs="?",
        help="target: a mesh file, a registry name, a mask image, or a hard target "
        "(star, comb, quadruped, ...: otsil.targets)",
    )
    p.add_argument(
        "--views", help="JSON file of several views (cameras and mask images), instead of TARGET"
    )
    p.add_argument("--combine", default="rim", help="how views combine: rim, facing or mean")
    p.add_argument(
        "--strategy",
        default="hybrid",
        choices=sorted(STRATEGIES),
        metavar="NAME",
        help=strategy_help("hybrid"),
    )
    p.add_argument("--integrator", default="largesteps", help="largesteps, adam or gd")
    p.add_argument("--iters", type=_positive_int, default=100, help="maximum iterations")
    p.add_argument(
        "--res", type=_positive_int, default=1024, help="evaluation resolution (mesh targets)"
    )
    p.add_argument("--target-iou", type=float, default=None, help="stop at this IoU")
    p.add_argument("--save-every", type=_positive_int, default=10, help="save a mesh every k")
    p.add_argument("--out", default="otsil-out", help="output folder (default: otsil-out)")
    p.add_argument("--no-normalize", action="store_true", help="keep meshes as stored")
    p.add_argument("--force", action="store_true", help="write into an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--dump", metavar="DIR", help="write one .npz per iteration into DIR (oracle dumps)"
    )
    p.set_defaults(run=cmd_morph)

    from otsil.experiments import EXPERIMENTS

    p = sub.add_parser("experiment", help="reproduce an experiment: figures and tables")
    p.add_argument("name", choices=sorted(EXPERIMENTS), help="which experiment")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="a reduced version (about a minute)")
    p.add_argument("--force", action="store_true", help="write into an existing output folder")
    p.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="run the experiment's independent morphs on a local Dask cluster of N processes "
        "(same results as the serial run; needs otsil[batch])",
    )
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="or on the Dask cluster at tcp://HOST:PORT"
    )
    p.set_defaults(run=cmd_experiment)

    p = sub.add_parser(
        "batch",
        help="run a table of morph jobs on a Dask cluster, resumably",
        description="Run the morph jobs of JOBS (CSV or JSON; columns name, source, target or "
        "views, strategy, integrator, options as a JSON object, iterations, resolution) on "
        "Dask: each job writes otsil morph's outputs into OUT/NAME/, and OUT/summary.csv is "
        "updated as jobs finish. A rerun skips the jobs already complete. With --scheduler, "
        "the workers must have otsil installed and see JOBS' inputs and --out at the same "
        "paths (a shared file system). Needs otsil[batch].",
    )
    p.add_argument("jobs", help="the job table (.csv or .json)")
    p.add_argument("--out", required=True, help="the batch folder (shared with the workers)")
    p.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask cluster (tcp://HOST:8786) instead of a local one",
    )
    p.add_argument("--force", action="store_true", help="redo every job, even complete ones")
    p.add_argument(
        "--max-jobs",
        type=_positive_int,
        metavar="K",
        help="run at most K of the jobs still to do (in table order); a rerun does the rest",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(run=cmd_batch)

    p = sub.add_parser("edit-mask", help="edit a silhouette image: rotate a region or warp points")
    p.add_argument("input", help="the silhouette to edit (PNG, e.g. from otsil render)")
    p.add_argument("--out", required=True, help="the edited silhouette (PNG)")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument(
        "--rotate",
        type=_rotate_spec,
        metavar="PX,PY,ANGLE,RADIUS[,FALLOFF]",
        help="rotate what lies within RADIUS pixels of (PX, PY) by ANGLE degrees "
        "(counter-clockwise on screen), fading to no rotation over FALLOFF more pixels "
        "(default RADIUS/2); x right, y down, pixel units",
    )
    how.add_argument(
        "--warp",
        type=_warp_spec,
        metavar="'x1,y1:x2,y2;...'",
        help="move each source point to its destination; a pair with equal points pins the image",
    )
    p.add_argument(
        "--box",
        type=_box_spec,
        metavar="X0,Y0,X1,Y1",
        help="with --rotate: turn only the part inside this box (a limb), keep the rest",
    )
    p.add_argument(
        "--method",
        default="mls-rigid",
        help="warp method: mls-rigid, mls-similarity, mls-affine or piecewise-affine",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(run=cmd_edit_mask)

    p = sub.add_parser("animate", help="morph MESH to an edited silhouette: frames and a GIF")
    p.add_argument("mesh", help="the mesh whose silhouette was edited (file or registry name)")
    p.add_argument("edited", help="the edited silhouette (PNG; its size sets the resolution)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--iters", type=_positive_int, default=100, help="iterations")
    p.add_argument(
        "--strategy",
        default="pixels-w1",
        choices=sorted(STRATEGIES),
        metavar="NAME",
        help=strategy_help("pixels-w1") + " (pixels-w1 moves only the mass that has to move: "
        "4x less drift outside an arm edit than W2)",
    )
    p.add_argument("--integrator", default="largesteps", help="largesteps, adam or gd")
    p.add_argument(
        "--lr",
        type=float,
        default=None,
        help=f"step size (default {ANIMATE_LR} for largesteps, the integrator's own otherwise)",
    )
    p.add_argument(
        "--view",
        default="front",
        choices=["front", "back", "left", "right", "top", "bottom"],
        help="the camera the silhouette was rendered with (otsil render --view)",
    )
    p.add_argument(
        "--pixel-res",
        type=_positive_int,
        default=None,
        help="pixel strategies: render the mesh at this size (default: the edited image's; "
        "coarser renders pool the target, which makes small edits drift)",
    )
    p.add_argument("--save-every", type=_positive_int, default=2, help="a frame every k iterations")
    p.add_argument("--fps", type=_positive_int, default=12, help="GIF frames per second")
    p.add_argument("--frame-res", type=_positive_int, default=256, help="frame size in pixels")
    p.add_argument("--no-normalize", action="store_true", help="use the mesh as stored")
    p.add_argument("--force", action="store_true", help="write into an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_animate)

    p = sub.add_parser("studio", help="edit a silhouette in the browser and watch the mesh follow")
    p.add_argument("mesh", help="the mesh to animate (file or registry name)")
    p.add_argument("--port", type=int, default=8765, help="port to listen on (0: any free one)")
    p.add_argument("--res", type=_positive_int, default=256, help="silhouette size in pixels")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1: this machine only)",
    )
    p.add_argument("--no-normalize", action="store_true", help="use the mesh as stored")
    p.set_defaults(run=cmd_studio)

    p = sub.add_parser("demo", help="run the main job on built-in shapes, offline")
    p.add_argument("--out", default="otsil-demo", help="output folder (default: otsil-demo)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    # an application may choose for itself: POT need not import torch (seconds) for numpy work
    os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except USER_ERRORS as exc:
        print(f"otsil: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("otsil: interrupted", file=sys.stderr)
        return 130


def _exit_status(result) -> int:
    """0, or 1 after a NaN (the last good mesh is saved), or 130 after Ctrl-C."""
    if result.stopped == "nan":
        print(f"otsil: error: {result.message}; the last good mesh is saved", file=sys.stderr)
        return 1
    return 130 if result.stopped == "interrupted" else 0


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{text}: {exc.filename}"
    return " ".join(text.split())
