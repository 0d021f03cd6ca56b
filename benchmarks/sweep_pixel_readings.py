"""IoU per iteration of the paper's pixel strategy under its readings (issue 18).

Armadillo → Suzanne, front view, Large Steps defaults, evaluated at 1024²
(the setting of docs/results.md, Fig. 2 and Fig. 4). Two sweeps, one JSON line
per run on stdout (tables in docs/results.md, section "The paper's readings"):

- ``--sweep footprint``: ``PixelsW1(resolution=r, footprint=f)`` for r in
  128/256/512 and f in centre/cone;
- ``--sweep blur``: ``PixelsW1(resolution=128, plan="entropic", blur=b)`` for b
  in 0.5/1/2/4 rendering pixels;
- ``--sweep both``: the cone lift with the entropic plan at blur 2, 128².

    OTSIL_DATA_DIR=/work/shared/meshes python benchmarks/sweep_pixel_readings.py \
        --sweep footprint --iters 50
"""

from __future__ import annotations

import argparse
import json
import time

import otsil
from otsil.strategies import PixelsW1

CHECKPOINTS = (5, 10, 25, 50, 100)


def run(strategy: PixelsW1, iters: int) -> dict:
    c0 = time.process_time()
    r = otsil.morph(
        "armadillo", "suzanne", strategy=strategy, iterations=iters, resolution=1024, save=None
    )
    iou = [float(v) for v in r.iou]
    transport = sorted(h.seconds.get("transport", 0.0) for h in r.history[1:])
    return {
        "iou": {k: round(iou[k], 3) for k in CHECKPOINTS if k < len(iou)},
        "max": round(max(iou), 3),
        "cpu_per_it": round((time.process_time() - c0) / iters, 3),
        "transport_wall_median": round(transport[len(transport) // 2], 3),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweep", choices=("footprint", "blur", "both"), required=True)
    ap.add_argument("--iters", type=int, default=50)
    args = ap.parse_args()
    if args.sweep == "footprint":
        cases = [
            ({"resolution": r, "footprint": f}) for r in (128, 256, 512) for f in ("centre", "cone")
        ]
    elif args.sweep == "blur":
        cases = [{"resolution": 128, "plan": "entropic", "blur": b} for b in (0.5, 1.0, 2.0, 4.0)]
    else:
        cases = [{"resolution": 128, "plan": "entropic", "blur": 2.0, "footprint": "cone"}]
    for options in cases:
        print(json.dumps({**options, **run(PixelsW1(**options), args.iters)}), flush=True)


if __name__ == "__main__":
    main()
