"""``otsil demo``: the main job on built-in shapes, offline, in about a minute."""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["run_demo", "DEMO"]

#: The demo's settings: the puppet (body, head, four limbs) into a blob its
#: arms and legs stick out of, so part of the source starts outside the target.
DEMO = dict(
    source="puppet",
    target="blob",
    strategy="hybrid",
    integrator="largesteps",
    iterations=100,
    resolution=512,
    save=10,
)


def run_demo(out: Path, force: bool = False, quiet: bool = False, **overrides) -> int:
    """Run the demo morph and write its outputs into ``out``; returns an exit status."""
    from otsil.morph import morph
    from otsil.report import write_outputs

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise ValueError(f"output folder {out} exists and is not empty; pass --force or pick --out")
    settings = {**DEMO, **overrides}
    t0 = time.perf_counter()
    result = morph(progress=not quiet, **settings)
    paths = write_outputs(result, out, label=f"{settings['source']} -> {settings['target']}")
    print(
        f"{settings['source']} -> {settings['target']}: IoU {result.history[0].iou:.3f} -> "
        f"{result.history[-1].iou:.3f} in {result.history[-1].iteration} iterations "
        f"({time.perf_counter() - t0:.0f} s, {result.stopped})"
    )
    print(f"outputs in {out.resolve()}: " + ", ".join(p.name for p in paths.values()))
    return 0
