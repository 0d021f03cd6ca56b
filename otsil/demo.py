"""``otsil demo``: the main job on built-in shapes, offline, in seconds."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

__all__ = ["run_demo", "DEMO"]

#: The demo's settings: the puppet (body, head, four limbs) into a blob its
#: arms and legs stick out of, so part of the source starts outside the target.
#: It stops once the IoU reaches ``target_iou`` (``otsil morph --target-iou``), or
#: once the best IoU has not risen by more than ``min_delta`` for ``patience``
#: iterations (:class:`otsil.morph.StopRule`), at most after ``iterations``.
DEMO = dict(
    source="puppet",
    target="blob",
    strategy="hybrid",
    integrator="largesteps",
    iterations=100,
    resolution=256,
    save=5,
    target_iou=0.99,
    patience=15,
    min_delta=1e-3,
)


def run_demo(
    out: Path, force: bool = False, quiet: bool = False, command=("otsil", "demo"), **overrides
) -> int:
    """Run the demo morph and write its outputs into ``out``; returns an exit status.

    ``out`` is checked and, with ``force``, cleared of the previous run's files
    as ``otsil morph`` does (:func:`otsil.report.prepare_out_folder`); the run
    is recorded in ``run.json``.
    """
    from otsil.morph import morph, prepare_target
    from otsil.report import (
        BestMesh,
        RunRecord,
        SnapshotWriter,
        describe_input,
        prepare_out_folder,
        stop_reason,
        write_outputs,
    )

    out = Path(out)
    prepare_out_folder(out, force)
    out.mkdir(parents=True, exist_ok=True)
    settings = {**DEMO, **overrides}
    inputs = [
        describe_input("SOURCE", settings["source"]),
        describe_input("TARGET", settings["target"]),
    ]
    record = RunRecord(out, list(command), inputs, settings)
    t0 = time.perf_counter()
    # the saved meshes are written and their frames rendered on another thread as the run goes
    mask, camera = prepare_target(settings["target"], None, settings["resolution"], True)
    every = settings["save"] if isinstance(settings["save"], int) else None
    writer = SnapshotWriter(out, every, camera, mask, record)
    best = BestMesh(then=writer)
    # the transport's compiled loops load on a thread while the puppet is built
    with ThreadPoolExecutor(1, "otsil-warm-up") as start:
        loading = start.submit(_warm_up)
        try:
            result = morph(progress=not quiet, callback=best, **settings)
        finally:
            writer.close()
        loading.result()
    frames = writer.frames(result)
    label = f"{settings['source']} -> {settings['target']}"
    res = settings["resolution"]
    subtitle = f"{settings['strategy']} strategy, {settings['integrator']}, {res}x{res}"
    paths = write_outputs(
        result, out, label=label, subtitle=subtitle, best=best, record=record, frames=frames
    )
    print(
        f"{label}: IoU {result.history[0].iou:.3f} -> {result.history[-1].iou:.3f} in "
        f"{result.history[-1].iteration} iterations ({time.perf_counter() - t0:.0f} s)"
    )
    print(f"outputs in {out.resolve()}: " + ", ".join(p.name for p in paths.values()))
    print(f"stopped: {stop_reason(result)}")
    return 130 if result.stopped == "interrupted" else 0


def _warm_up() -> None:
    from otsil.ot import warm_up

    warm_up()
