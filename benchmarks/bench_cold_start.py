"""Cold start: ``import otsil``, ``otsil --help`` and the first transport of a process.

Each measurement is a fresh interpreter. The lazy package (this tree) and the
eager one (``--baseline``, default the last eager commit, extracted with ``git
archive`` into a temporary folder) are run alternately in the same session, so
machine load hits both alike. Wall and CPU seconds are both reported: CPU
seconds (the child's user + system time) are the figure to trust under load.

The first run of each tree is a warm-up that fills numba's on-disk cache (the
compiled transport loops live in ``__pycache__`` beside the sources); its
time is reported separately as the first run after an install.

Usage: ``python benchmarks/bench_cold_start.py [--reps 7] [--baseline REV]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: The last commit whose ``otsil/__init__.py`` imported every submodule eagerly.
EAGER = "7910a7b"

#: The child program of the first-transport measurement: two 64×64-pixel
#: discs, offset, with W2 on the pixel grid; N·M is above the exact solver's
#: limit, so ``solver="auto"`` takes the multiscale solver and its compiled loops.
TRANSPORT_CHILD = r"""
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
import numpy as np
import otsil
t1, c1 = time.perf_counter(), time.process_time()
r = np.arange(128) + 0.5
X, Y = np.meshgrid(r, r)
def disc(cx, cy):
    inside = (X - cx) ** 2 + (Y - cy) ** 2 < 30.0**2
    return np.column_stack([X[inside], Y[inside]])
x, y = disc(56.0, 60.0), disc(72.0, 66.0)
out = []
for _ in range(2):
    t2, c2 = time.perf_counter(), time.process_time()
    res = otsil.transport(x, None, y, None, p=2)
    out.append((time.perf_counter() - t2, time.process_time() - c2, res.solver))
print(json.dumps({"import": [t1 - t0, c1 - c0], "first": out[0], "second": out[1], "n": len(x)}))
"""


def _child(args: list[str], cwd: Path) -> tuple[float, float, str]:
    """Run one fresh interpreter; (wall s, child CPU s, stdout)."""
    env = {**os.environ, "POT_BACKEND_DISABLE_PYTORCH": "1", "PYTHONDONTWRITEBYTECODE": "0"}
    env.pop("PYTHONPATH", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, check=False
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f"{args} in {cwd} failed:\n{proc.stderr[-2000:]}")
    return wall, cpu, proc.stdout


def _measure(tree: Path) -> dict[str, tuple[float, float]]:
    """One round on one tree: import, --help, first and second transport."""
    imp = _child(["-c", "import otsil"], tree)
    helped = _child(["-m", "otsil", "--help"], tree)
    _, _, out = _child(["-c", TRANSPORT_CHILD], tree)
    t = json.loads(out.splitlines()[-1])
    return {
        "import otsil (process)": imp[:2],
        "otsil --help (process)": helped[:2],
        "import numpy + otsil (in process)": tuple(t["import"]),
        "first transport": tuple(t["first"][:2]),
        "second transport": tuple(t["second"][:2]),
        # what a script pays before its first result: the import and the first call together
        "import + first transport": tuple(
            a + b for a, b in zip(t["import"], t["first"][:2], strict=True)
        ),
        "solver": t["first"][2],
        "n": t["n"],
    }


def _extract(rev: str, into: Path) -> Path:
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "otsil"], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=7)
    parser.add_argument("--baseline", default=EAGER, help="git revision of the eager package")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # both trees are fresh copies, so the warm-up of each compiles numba's cache anew
        lazy_tree = Path(tmp, "lazy")
        shutil.copytree(
            ROOT / "otsil", lazy_tree / "otsil", ignore=shutil.ignore_patterns("__pycache__")
        )
        eager_tree = Path(tmp, "eager")
        eager_tree.mkdir()
        trees = {
            "lazy (this tree)": lazy_tree,
            f"eager ({args.baseline})": _extract(args.baseline, eager_tree),
        }
        warm = {name: _child(["-c", TRANSPORT_CHILD], tree)[:2] for name, tree in trees.items()}
        rounds: dict[str, list[dict]] = {name: [] for name in trees}
        for _ in range(args.reps):
            for name, tree in trees.items():  # interleaved: load hits both alike
                rounds[name].append(_measure(tree))
    keys = [k for k in rounds[next(iter(rounds))][0] if k not in ("solver", "n")]
    lazy, eager = trees
    med = {
        name: {k: tuple(statistics.median(r[k][i] for r in rs) for i in (0, 1)) for k in keys}
        for name, rs in rounds.items()
    }
    load = os.getloadavg()[0]
    lines = [
        "## Cold start (`bench_cold_start`)",
        "",
        f"Medians of {args.reps} interleaved fresh interpreters per tree, wall s / CPU s "
        "(CPU: the child's user + system time). *lazy* is this tree's PEP 562 package, "
        f"*eager* the package at `{args.baseline}`, which imported every submodule (POT, "
        "numba, trimesh, scipy) on `import otsil`. The transport is W2 between two "
        f"{rounds[lazy][0]['n']:,}-pixel discs, solver `{rounds[lazy][0]['solver']}`; "
        "*first transport* is the first call of a process (loading POT, scipy and the "
        "cached compiled loops, which the lazy package has not imported yet), *second* the "
        "same call again. Targets: `import otsil` and "
        "`--help` ≤ 0.5 s.",
        "",
        f"| | {lazy} | {eager} | eager / lazy (CPU) |",
        "|---|---:|---:|---:|",
    ]
    for k in keys:
        a, b = med[lazy][k], med[eager][k]
        ratio = b[1] / a[1] if a[1] > 0 else float("nan")
        lines.append(f"| {k} | {a[0]:.3f} / {a[1]:.3f} | {b[0]:.3f} / {b[1]:.3f} | {ratio:.1f} |")
    lines += [
        "",
        "First run after extracting a tree (numba compiles and caches the loops), "
        "whole process, wall / CPU s: "
        + ", ".join(f"{n} {w:.2f} / {c:.2f}" for n, (w, c) in warm.items())
        + f". Load average at the end: {load:.1f}.",
    ]
    write_section("bench_cold_start", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
