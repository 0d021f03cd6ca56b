"""The ``otsil`` command line.

Every user mistake (a missing file, a bad option value, an empty mask) ends
in one line on stderr and exit status 2; tracebacks are for bugs only.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from otsil.errors import OutputExistsError

__all__ = ["main"]

USER_ERRORS = (ValueError, TypeError, OSError)
#: Built-in cameras of Camera.default, for --view.
VIEWS = ("front", "back", "left", "right", "top", "bottom")
#: Evaluation resolution of ``otsil morph`` when the target is a mesh (the paper's).
MORPH_RES = 1024


class _Parser(argparse.ArgumentParser):
    """Errors in one line; ``build(parser)``, when given, adds the options on first use.

    A sub-command's options name registries (strategies, integrators) whose
    modules import numpy; deferring them keeps ``otsil --help`` and the other
    sub-commands from paying for what they do not list.
    """

    def __init__(
        self, *args, build: Callable[[argparse.ArgumentParser], None] | None = None, **kwargs
    ):
        super().__init__(*args, **kwargs)
        self._build = build

    def _complete(self) -> None:
        if self._build is not None:
            build, self._build = self._build, None
            build(self)

    def parse_known_args(self, args=None, namespace=None):
        self._complete()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._complete()
        return super().format_usage()

    def format_help(self) -> str:
        self._complete()
        return super().format_help()

    def error(self, message: str):  # one line, exit 2, like every other user mistake
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none to show (None, a flag off)
    or the help text says it already."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False) or "default" in text:
            return text
        return super()._get_help_string(action)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _int_in(low: int, high: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected {low} to {high}, got {value}")
        return value

    return parse


def _float_above(low: float, high: float, what: str) -> Callable[[str], float]:
    """Parser of a finite number in (low, high]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and low < value <= high):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


_positive_float = _float_above(0.0, math.inf, "a positive number")
_fraction = _float_above(0.0, 1.0, "an IoU in (0, 1]")


def _check_size(side: int, option: str, bytes_per_pixel: int | None = None, extra: float = 0):
    """Refuse an image side outside otsil's limits or beyond the memory available."""
    from otsil.limits import (
        BASE_BYTES,
        MAX_SIDE,
        MIN_SIDE,
        MORPH_BYTES_PER_PIXEL,
        check_memory,
        check_side,
    )

    fix = f"give {option} between {MIN_SIDE} and {MAX_SIDE}"
    check_side(side, side, f"{option} {side}", fix)
    per_pixel = MORPH_BYTES_PER_PIXEL if bytes_per_pixel is None else bytes_per_pixel
    check_memory(
        BASE_BYTES + per_pixel * side * side + extra, f"{option} {side}", f"lower {option}"
    )


def _file_inputs(pairs) -> list[tuple[str, Path]]:
    """The (role, path) pairs of inputs that are files (registry names are not)."""
    from otsil.data import names

    return [
        (role, Path(spec))
        for role, spec in pairs
        if spec is not None and not (isinstance(spec, str) and spec in names())
        and Path(spec).is_file()
    ]  # fmt: skip


def _options_of(obj) -> dict:
    """The options of a strategy (dataclass fields) or an integrator class (keyword defaults)."""
    import dataclasses
    import inspect

    if dataclasses.is_dataclass(obj):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    try:
        params = inspect.signature(obj).parameters.values()
    except (TypeError, ValueError):
        return {}
    return {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}


@contextlib.contextmanager
def _checked_target():
    """Around ``morph``: the command checked its target file already, warning with its name,
    and says itself how a run that diverged ended."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="target mask: .*inverted")
        warnings.filterwarnings("ignore", message=".*keeping the last good mesh")
        yield


def _load_source(spec: str, normalize: bool):
    from otsil.data import resolve_mesh
    from otsil.mesh import normalize as normalize_mesh

    mesh = resolve_mesh(spec)
    return normalize_mesh(mesh) if normalize else mesh


def cmd_render(args: argparse.Namespace) -> int:
    from otsil.camera import Camera
    from otsil.io import write_mask
    from otsil.raster import rasterize_mask

    _check_size(args.res, "--res")
    if Path(args.out).suffix.lower() != ".png":
        raise ValueError(f"--out {args.out}: masks are written as PNG; give a name ending in .png")
    mesh = _load_source(args.mesh, not args.no_normalize)
    camera = Camera.default(args.res, view=args.view)
    mask = rasterize_mask(mesh, camera)
    if not mask.any():
        raise ValueError(
            f"the render of {args.mesh} from the {args.view} is empty (no foreground pixels): "
            "the mesh lies outside the camera's view; drop --no-normalize or pick another --view"
        )
    write_mask(args.out, mask, overwrite=args.force)
    print(f"wrote {args.out} ({args.res}x{args.res}, {int(mask.sum())} foreground pixels)")
    return 0


def cmd_morph(args: argparse.Namespace) -> int:
    from otsil.camera import Camera
    from otsil.data import resolve_mesh
    from otsil.integrators import INTEGRATORS
    from otsil.io import read_mask, save_mesh
    from otsil.metrics import check_target_mask
    from otsil.morph import IMAGE_SUFFIXES, morph
    from otsil.report import (
        BestMesh,
        RunRecord,
        describe_input,
        prepare_out_folder,
        snapshot_name,
        stop_reason,
        write_outputs,
    )
    from otsil.strategies import make_strategy

    if (args.target is None) == (args.views is None):
        raise ValueError("give either a TARGET or --views FILE (not both)")
    if args.views and args.view is not None:
        raise ValueError(
            "--view picks the camera of a TARGET; the cameras of --views are in its file "
            "(each view's 'eye'); drop --view"
        )
    view = args.view or "front"
    res = MORPH_RES if args.res is None else args.res
    out = Path(args.out)
    roles = [("SOURCE", args.source), ("TARGET", args.target), ("--views", args.views)]
    roles += _views_masks(args.views) if args.views else []
    prepare_out_folder(out, args.force, _file_inputs(roles), clear=False)
    strategy = make_strategy(args.strategy)  # a bad name is refused before anything is written
    source = resolve_mesh(args.source)
    if args.views:
        from otsil.multiview import load_views

        target, name, camera = load_views(args.views), Path(args.views).stem, None
        ignored = "each view's mask sets its resolution"
    elif Path(args.target).suffix.lower() in IMAGE_SUFFIXES:
        target = check_target_mask(read_mask(args.target), f"TARGET {args.target}")
        h, w = target.shape
        name, camera = Path(args.target).stem, Camera.default((w, h), view=view)
        ignored = f"the target mask {args.target} sets the resolution ({w}x{h})"
    else:
        _check_size(res, "--res")
        target, name = resolve_mesh(args.target), Path(args.target).stem
        camera, ignored = Camera.default(res, view=view), None
    if ignored and args.res is not None:
        warnings.warn(f"--res {args.res} is ignored: {ignored}", UserWarning, stacklevel=1)

    prepare_out_folder(out, args.force, _file_inputs(roles))
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    lr_option = {} if args.lr is None else {"lr": args.lr}
    settings = {
        "strategy": {"name": args.strategy, "options": _options_of(strategy)},
        "integrator": {
            "name": args.integrator,
            "options": {**_options_of(INTEGRATORS[args.integrator]), **lr_option},
        },
        "resolution": list(camera.resolution) if camera is not None else None,
        "view": None if args.views else view,
        "combine": args.combine,
        "iterations": args.iters,
        "target_iou": args.target_iou,
        "save_every": args.save_every,
        "normalize": not args.no_normalize,
    }
    inputs = [describe_input(role, spec) for role, spec in roles if spec is not None]
    record = RunRecord(out, ["otsil", *args.argv], inputs, settings)

    def save_snapshot(rec, mesh):  # written as we go, so an interruption keeps them
        if rec.iteration % args.save_every == 0:
            path = out / snapshot_name(rec.iteration)
            save_mesh(mesh, path, overwrite=True)
            record.wrote(path)

    best = BestMesh(then=save_snapshot)
    try:
        with _checked_target():
            result = morph(
                source,
                target,
                camera,
                strategy=strategy,
                integrator=args.integrator,
                integrator_options=lr_option or None,
                iterations=args.iters,
                resolution=res,
                normalize=not args.no_normalize,
                target_iou=args.target_iou,
                save=args.save_every,
                callback=best,
                progress=not args.quiet,
                combine=args.combine,
                dump=args.dump,
            )
    except USER_ERRORS:
        if not record.doc["files"]:  # refused before the first step: leave no trace
            (out / "run.json").unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):
                    out.rmdir()
        raise
    except Exception as err:  # a bug: save the finished work, then let it show
        _save_finished(best, out, record, err)
        raise
    label = f"{Path(args.source).stem} -> {name}"
    res_text = "x".join(map(str, result.camera.resolution))
    subtitle = f"{args.strategy} strategy, {args.integrator}, {res_text}"
    write_outputs(result, out, label=label, subtitle=subtitle, best=best, record=record)
    first, last = result.history[0], result.history[-1]
    best_it = best.of(result)[0]
    print(
        f"IoU {first.iou:.4f} -> {last.iou:.4f} after {last.iteration} iterations (best "
        f"{max(result.iou):.4f} at iteration {best_it}); outputs in {out}"
    )
    print(f"stopped: {stop_reason(result, terminated=bool(args.terminated))}")
    return _exit_status(result, out)


def _save_finished(best, out: Path, record, err: BaseException) -> None:
    """After an unexpected error: the last and the best mesh the run reached, and its record."""
    from otsil.io import save_mesh

    if best.last is not None:
        save_mesh(best.last[1], out / "final.obj", overwrite=True)
        save_mesh(best.mesh, out / "best.obj", overwrite=True)
        record.wrote(out / "final.obj")
        record.wrote(out / "best.obj")
    record.finish(
        status="crashed",
        message=f"{type(err).__name__}: {err}",
        iterations=None if best.last is None else best.last[0],
        best_iou=None if best.last is None else best.iou,
        best_iteration=best.iteration,
    )


def _views_masks(views_file) -> list[tuple[str, Path]]:
    """The mask files a views file names, as (role, path) inputs; none if it cannot be read
    (:func:`otsil.multiview.load_views` then says why)."""
    import json

    try:
        entries = json.loads(Path(views_file).read_text())["views"]
        folder = Path(views_file).parent
        return [(f"--views mask {k}", folder / e["mask"]) for k, e in enumerate(entries)]
    except (TypeError, ValueError, OSError, KeyError, UnicodeDecodeError):
        return []


def cmd_experiment(args: argparse.Namespace) -> int:
    from otsil.executor import open_executor, require_distributed
    from otsil.experiments import run_experiment, sweeps
    from otsil.report import prepare_out_folder

    out = Path(args.out)
    prepare_out_folder(out, args.force, writes=lambda name: False)  # experiments keep no record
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
    if Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a folder; give the name of a .png file")
    if Path(args.out).suffix.lower() != ".png":
        raise ValueError(f"--out {args.out}: masks are written as PNG; give a name ending in .png")
    if Path(args.out).exists() and not args.force:
        raise ValueError(f"{args.out}: file exists; pass --force to replace it")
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

    from otsil.animation import follow, step_size, uses_pixels
    from otsil.camera import Camera
    from otsil.integrators import INTEGRATORS
    from otsil.io import atomic_path, read_mask, save_mesh
    from otsil.limits import FRAME_BYTES_PER_PIXEL, MORPH_BYTES_PER_PIXEL
    from otsil.metrics import check_target_mask
    from otsil.report import (
        BestMesh,
        RunRecord,
        describe_input,
        prepare_out_folder,
        stop_reason,
        write_history,
    )
    from otsil.strategies import make_strategy

    out = Path(args.out)
    frame = re.compile(r"frames/frame_\d{4,}\.png")
    names = ("final.obj", "best.obj", "history.csv", "history.json", "animation.gif", "run.json")

    def writes(name: str) -> bool:
        return name in names or frame.fullmatch(name) is not None

    roles = [("MESH", args.mesh), ("EDITED", args.edited)]
    prepare_out_folder(out, args.force, _file_inputs(roles), writes=writes, clear=False)
    target = check_target_mask(read_mask(args.edited), f"EDITED {args.edited}")
    h, w = target.shape
    n_frames = args.iters // args.save_every + 2
    # the frames are kept for the GIF: 3 bytes a pixel each, besides one frame's render
    _check_size(
        args.frame_res, "--frame-res", FRAME_BYTES_PER_PIXEL, 3 * args.frame_res**2 * n_frames
    )
    if args.pixel_res is not None:
        _check_size(args.pixel_res, "--pixel-res")
    _check_size(max(w, h), f"EDITED {args.edited}: side", MORPH_BYTES_PER_PIXEL)
    source = _load_source(args.mesh, not args.no_normalize)
    # refuse a bad name before anything is written; --pixel-res goes to every pixel strategy
    pixels = uses_pixels(args.strategy)
    strategy_options = {"resolution": args.pixel_res} if pixels else {}
    strategy = make_strategy(args.strategy, **strategy_options)  # for the record
    prepare_out_folder(out, args.force, _file_inputs(roles), writes=writes)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    camera = Camera.default((w, h), view=args.view)
    lr = args.lr if args.lr is not None else step_size(args.strategy, args.integrator)
    settings = {
        "strategy": {"name": args.strategy, "options": _options_of(strategy)},
        "integrator": {
            "name": args.integrator,
            "options": {**_options_of(INTEGRATORS[args.integrator]), **({"lr": lr} if lr else {})},
        },
        "resolution": [w, h],
        "pixel_res": args.pixel_res,
        "view": args.view,
        "iterations": args.iters,
        "save_every": args.save_every,
        "frame_res": args.frame_res,
        "fps": args.fps,
        "normalize": not args.no_normalize,
        "remesh": False,
    }
    inputs = [describe_input(role, spec) for role, spec in roles]
    record = RunRecord(out, ["otsil", *args.argv], inputs, settings)
    frames: list = []

    def write_frame(iteration: int, mesh) -> None:  # as we go: an interruption keeps them
        if iteration % args.save_every == 0:
            frames.append(_animation_frame(mesh, camera, target, args.frame_res))
            path = out / "frames" / f"frame_{iteration:04d}.png"
            with atomic_path(path, True) as tmp:
                iio.imwrite(tmp, frames[-1])
            record.wrote(path)

    write_frame(0, source)
    best = BestMesh(then=lambda rec, mesh: write_frame(rec.iteration, mesh))
    with _checked_target():
        result = follow(
            source,
            target,
            camera,
            args.strategy,
            integrator=args.integrator,
            lr=lr,
            iterations=args.iters,
            pixel_resolution=args.pixel_res,
            save=args.save_every,
            callback=best,
            progress=not args.quiet,
        )
    save_mesh(result.mesh, out / "final.obj", overwrite=True)
    record.wrote(out / "final.obj")
    best_it, best_mesh = best.of(result)
    save_mesh(best_mesh, out / "best.obj", overwrite=True)
    record.wrote(out / "best.obj")
    for path in write_history(result, out):
        record.wrote(path)
    with atomic_path(out / "animation.gif", overwrite=True) as tmp:
        iio.imwrite(tmp, frames, extension=".gif", duration=1000 / args.fps, loop=0)
    record.wrote(out / "animation.gif")
    first, last = result.history[0], result.history[-1]
    record.finish(
        status=result.stopped, message=result.message, iterations=last.iteration,
        first_iou=first.iou, final_iou=last.iou, best_iou=float(max(result.iou)),
        best_iteration=best_it, startup_seconds=result.startup,
    )  # fmt: skip
    print(
        f"IoU to the edit {first.iou:.4f} -> {last.iou:.4f} after {last.iteration} iterations "
        f"(best {max(result.iou):.4f} at iteration {best_it}); {len(frames)} frames and "
        f"animation.gif in {out}"
    )
    print(f"stopped: {stop_reason(result, terminated=bool(args.terminated))}")
    return _exit_status(result, out)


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

    return run_demo(
        Path(args.out), force=args.force, quiet=args.quiet, command=["otsil", *args.argv]
    )


def _add_lr(p: argparse.ArgumentParser, text: str) -> None:
    p.add_argument("--lr", type=_positive_float, default=None, help=text)


def build_parser() -> argparse.ArgumentParser:
    """The ``otsil`` parser. A sub-command's options are added when that sub-command is
    parsed (:class:`_Parser`), so ``otsil --help`` imports no registry and ``otsil
    render`` not the strategies."""
    from otsil import __version__

    common = dict(formatter_class=_HelpFormatter, allow_abbrev=False)
    parser = _Parser(
        prog="otsil",
        description="Deform a mesh until its silhouette matches a target, by optimal transport.",
        **common,
    )
    parser.add_argument("--version", action="version", version=f"otsil {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (text, options) in _COMMANDS.items():
        sub.add_parser(name, help=text, build=options, **common)
    return parser


def _sizes() -> tuple[Callable[[str], int], str]:
    """The type of a pixel-size option and the range its help names."""
    from otsil.limits import MAX_SIDE, MIN_SIDE

    # any positive size parses: limits and memory are checked by each command, saying what
    # it needs
    return _positive_int, f"{MIN_SIDE} to {MAX_SIDE}"


def _render_options(p: argparse.ArgumentParser) -> None:
    size, sizes = _sizes()
    p.add_argument("mesh", help="mesh file (obj, ply, off, stl, glb) or a registry name")
    p.add_argument("--res", type=size, default=512, help=f"image size in pixels, {sizes}")
    p.add_argument(
        "--view",
        default="front",
        choices=VIEWS,
        help="built-in camera direction (front looks along -z)",
    )
    p.add_argument("--out", required=True, help="output image (PNG)")
    p.add_argument("--no-normalize", action="store_true", help="render the mesh as stored")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(run=cmd_render)


def _morph_options(p: argparse.ArgumentParser) -> None:
    from otsil.integrators import INTEGRATORS
    from otsil.multiview import COMBINE_RULES
    from otsil.strategies import STRATEGIES, strategy_help  # the registry names every choice

    size, sizes = _sizes()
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
    p.add_argument(
        "--view",
        default=None,
        choices=VIEWS,
        help="built-in camera of TARGET, as in otsil render --view (default: front)",
    )
    p.add_argument(
        "--combine", default="rim", choices=COMBINE_RULES, help="how several views combine"
    )
    p.add_argument(
        "--strategy",
        default="hybrid",
        choices=sorted(STRATEGIES),
        metavar="NAME",
        help=strategy_help("hybrid"),
    )
    p.add_argument(
        "--integrator", default="largesteps", choices=sorted(INTEGRATORS), help="integrator"
    )
    _add_lr(p, "the integrator's step size (default: its own; lower it if a run diverges)")
    p.add_argument("--iters", type=_positive_int, default=100, help="maximum iterations")
    p.add_argument(
        "--res",
        type=size,
        default=None,
        help=f"evaluation resolution for a mesh TARGET, {sizes} (default: {MORPH_RES}; a "
        "mask TARGET sets its own)",
    )
    p.add_argument("--target-iou", type=_fraction, default=None, help="stop at this IoU")
    p.add_argument("--save-every", type=_positive_int, default=10, help="save a mesh every k")
    p.add_argument("--out", default="otsil-out", help="output folder")
    p.add_argument("--no-normalize", action="store_true", help="keep meshes as stored")
    p.add_argument(
        "--force",
        action="store_true",
        help="reuse an existing output folder: the previous run's files (listed in its "
        "run.json) are removed first",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--dump", metavar="DIR", help="write one .npz per iteration into DIR (oracle dumps)"
    )
    p.set_defaults(run=cmd_morph)


def _experiment_options(p: argparse.ArgumentParser) -> None:
    from otsil.experiments import EXPERIMENTS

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


def _batch_options(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Run the morph jobs of JOBS (CSV or JSON; columns name, source, target or "
        "views, strategy, integrator, options as a JSON object, iterations, resolution) on "
        "Dask: each job writes otsil morph's outputs into OUT/NAME/, and OUT/summary.csv is "
        "updated as jobs finish. A rerun skips the jobs already complete. With --scheduler, "
        "the workers must have otsil installed and see JOBS' inputs and --out at the same "
        "paths (a shared file system). Needs otsil[batch]."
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


def _edit_mask_options(p: argparse.ArgumentParser) -> None:
    from otsil.edit import WARP_METHODS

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
    p.add_argument("--method", default="mls-rigid", choices=WARP_METHODS, help="warp method")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(run=cmd_edit_mask)


def _animate_options(p: argparse.ArgumentParser) -> None:
    from otsil import animation
    from otsil.integrators import INTEGRATORS
    from otsil.strategies import STRATEGIES, strategy_help

    size, sizes = _sizes()
    p.add_argument("mesh", help="the mesh whose silhouette was edited (file or registry name)")
    p.add_argument("edited", help="the edited silhouette (PNG; its size sets the resolution)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--iters", type=_positive_int, default=100, help="iterations")
    p.add_argument(
        "--strategy",
        default=animation.STRATEGY,
        choices=sorted(STRATEGIES),
        metavar="NAME",
        help=strategy_help(animation.STRATEGY) + "; the mesh is never remeshed: every frame "
        "keeps its faces",
    )
    p.add_argument(
        "--integrator",
        default=animation.INTEGRATOR,
        choices=sorted(INTEGRATORS),
        help="integrator",
    )
    _add_lr(
        p,
        f"step size (default for largesteps: {animation.PIXEL_LR} with a pixel strategy, "
        f"{animation.EDIT_LR} with any other; the integrator's own otherwise)",
    )
    p.add_argument(
        "--view",
        default="front",
        choices=VIEWS,
        help="the camera the silhouette was rendered with (otsil render --view)",
    )
    p.add_argument(
        "--pixel-res",
        type=size,
        default=None,
        help=f"pixel strategies: render the mesh at this size, {sizes} (default: the edited "
        "image's; coarser renders pool the target, which makes small edits drift)",
    )
    p.add_argument("--save-every", type=_positive_int, default=2, help="a frame every k iterations")
    p.add_argument("--fps", type=_int_in(1, 50), default=12, help="GIF frames per second")
    p.add_argument("--frame-res", type=size, default=256, help=f"frame size in pixels, {sizes}")
    p.add_argument("--no-normalize", action="store_true", help="use the mesh as stored")
    p.add_argument("--force", action="store_true", help="write into an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_animate)


def _studio_options(p: argparse.ArgumentParser) -> None:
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


def _demo_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="otsil-demo", help="output folder")
    p.add_argument(
        "--force", action="store_true", help="replace the previous demo in the output folder"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_demo)


#: Sub-command -> (its line in ``otsil --help``, the function adding its options).
_COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None]]] = {
    "render": ("render a mesh's binary silhouette to an image", _render_options),
    "morph": ("deform SOURCE until its silhouette matches TARGET", _morph_options),
    "experiment": ("reproduce an experiment: figures and tables", _experiment_options),
    "batch": ("run a table of morph jobs on a Dask cluster, resumably", _batch_options),
    "edit-mask": ("edit a silhouette image: rotate a region or warp points", _edit_mask_options),
    "animate": ("morph MESH to an edited silhouette: frames and a GIF", _animate_options),
    "studio": ("edit a silhouette in the browser and watch the mesh follow", _studio_options),
    "demo": ("run the main job on built-in shapes, offline", _demo_options),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    User mistakes end in one line on stderr and status 2; warnings are one
    line each. Ctrl-C (SIGINT) and, in the main thread, SIGTERM stop a run
    with its finished work saved: status 130 and 143.
    """
    # an application may choose for itself: POT need not import torch (seconds) for numpy work
    os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv, args.terminated = argv, []
    run: Callable[[argparse.Namespace], int] = args.run

    def on_sigterm(signum, frame):  # like Ctrl-C: the loop stops and the outputs are written
        args.terminated.append(signum)
        raise KeyboardInterrupt

    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, on_sigterm) if in_main else None
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            for category in (UserWarning, RuntimeWarning):
                warnings.simplefilter("default", category)
            code = run(args)
    except OutputExistsError as exc:
        print(f"otsil: error: {exc.path}: file exists; pass --force to replace it", file=sys.stderr)
        return 2
    except USER_ERRORS as exc:
        print(f"otsil: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError as exc:
        print(
            f"otsil: error: out of memory ({_one_line(exc)}); lower --res or --frame-res",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("otsil: " + ("terminated" if args.terminated else "interrupted"), file=sys.stderr)
        code = 130
    finally:
        if in_main and previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 143 if code == 130 and args.terminated else code


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"otsil: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _exit_status(result, out: Path | None = None) -> int:
    """0; 1 after a diverged or failed step (the outputs are written by then); 130 after Ctrl-C."""
    if result.stopped in ("diverged", "error"):
        where = "" if out is None else f" in {out}"
        what = result.message.replace("the integrator's lr", "--lr")
        print(
            f"otsil: error: {what}; the last "
            f"good mesh (iteration {result.history[-1].iteration}) and the history are saved"
            f"{where}",
            file=sys.stderr,
        )
        return 1
    return 130 if result.stopped == "interrupted" else 0


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{text}: {exc.filename}"
    return " ".join(text.split())
