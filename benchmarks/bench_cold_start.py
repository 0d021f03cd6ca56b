"""Cold start: ``import otsil``, ``otsil --help``, the first transport and the first
iteration of a morph, in a fresh process each.

This tree and a baseline (``--baseline``, default the commit before the cold-start
work of issue 20's last round; ``--baseline 7910a7b`` is the last package that
imported every submodule eagerly), extracted with ``git archive`` into a temporary
folder, are run alternately in the same session, so machine load hits both alike.
Wall and CPU seconds are both reported: CPU seconds (the child's user + system
time) are the figure to trust under load.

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
#: The commit before this round's cold-start work (lazy scipy and POT, lazy sub-commands,
#: the run's start-up apart from iteration 1).
BEFORE = "3813efb"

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

#: The same first transport after ``otsil.ot.warm_up()`` (which loads the compiled loops
#: ahead; absent in trees older than it, then nothing is measured).
WARM_CHILD = TRANSPORT_CHILD.replace(
    "t1, c1 = time.perf_counter(), time.process_time()\n",
    "t1, c1 = time.perf_counter(), time.process_time()\n"
    "import otsil.ot\n"
    "if not hasattr(otsil.ot, 'warm_up'):\n"
    "    print(json.dumps(None)); sys.exit()\n"
    "w0, wc0 = time.perf_counter(), time.process_time()\n"
    "otsil.ot.warm_up()\n"
    "w1, wc1 = time.perf_counter(), time.process_time()\n",
).replace('"n": len(x)}', '"n": len(x), "warm_up": [w1 - w0, wc1 - wc0]}')

#: numba's share of the first transport: importing the compiled loops' module (and
#: with it the package otsil.ot), then the first call of one cached kernel (numba sets
#: up its typing and target contexts), then the first call of another.
KERNEL_CHILD = r"""
import json, time
import numpy as np
c0 = time.process_time()
from otsil.ot import _loops
c1 = time.process_time()
_loops.group_by(np.zeros(10, np.int64), 1)
c2 = time.process_time()
_loops._row_of_entries(np.array([0, 1, 2], np.int64))
c3 = time.process_time()
print(json.dumps([c1 - c0, c2 - c1, c3 - c2]))
"""

#: The first iterations of a morph in a fresh process, with the defaults (hybrid strategy,
#: Large Steps): the start-up (``MorphResult.startup``, absent before it existed) and the
#: sum of each iteration's recorded stage seconds (wall).
MORPH_CHILD = r"""
import json
import otsil
r = otsil.morph("sphere", "blob", resolution=256, iterations=3)
its = [sum(h.seconds.values()) for h in r.history[1:]]
print(json.dumps({"startup": getattr(r, "startup", None), "iterations": its}))
"""


def _child(args: list[str], cwd: Path) -> tuple[float, float, str]:
    """Run one fresh interpreter; (wall s, child CPU s, stdout)."""
    env = {**os.environ, "POT_BACKEND_DISABLE_PYTORCH": "1"}
    # an installed package has its bytecode: let the trees write theirs (any value of
    # PYTHONDONTWRITEBYTECODE, "0" included, stops that)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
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
    """One round on one tree: import, --help, transports, numba's share, a morph's start."""
    imp = _child(["-c", "import otsil"], tree)
    helped = _child(["-m", "otsil", "--help"], tree)
    morph_helped = _child(["-m", "otsil", "morph", "--help"], tree)
    _, _, out = _child(["-c", TRANSPORT_CHILD], tree)
    t = json.loads(out.splitlines()[-1])
    _, _, out = _child(["-c", WARM_CHILD], tree)
    w = json.loads(out.splitlines()[-1])
    _, _, out = _child(["-c", KERNEL_CHILD], tree)
    k = json.loads(out.splitlines()[-1])
    _, _, out = _child(["-c", MORPH_CHILD], tree)
    m = json.loads(out.splitlines()[-1])
    nan = float("nan")
    return {
        "import otsil (process)": imp[:2],
        "otsil --help (process)": helped[:2],
        "otsil morph --help (process)": morph_helped[:2],
        "import numpy + otsil (in process)": tuple(t["import"]),
        "first transport": tuple(t["first"][:2]),
        "second transport": tuple(t["second"][:2]),
        # what a script pays before its first result: the import and the first call together
        "import + first transport": tuple(
            a + b for a, b in zip(t["import"], t["first"][:2], strict=True)
        ),
        "otsil.ot.warm_up()": (nan, nan) if w is None else tuple(w["warm_up"]),
        "first transport after warm_up()": (nan, nan) if w is None else tuple(w["first"][:2]),
        "of which: import otsil.ot (CPU)": (nan, k[0]),
        "of which: numba's set-up, first cached kernel (CPU)": (nan, k[1]),
        "of which: another cached kernel (CPU)": (nan, k[2]),
        "morph: start-up (wall)": (nan if m["startup"] is None else m["startup"], nan),
        "morph: iteration 1, recorded (wall)": (m["iterations"][0], nan),
        "morph: iteration 2, recorded (wall)": (m["iterations"][1], nan),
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
    parser.add_argument("--baseline", default=BEFORE, help="git revision to compare with")
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        # both trees are fresh copies, so the warm-up of each compiles numba's cache anew
        this_tree = Path(tmp, "this")
        shutil.copytree(
            ROOT / "otsil", this_tree / "otsil", ignore=shutil.ignore_patterns("__pycache__")
        )
        base_tree = Path(tmp, "baseline")
        base_tree.mkdir()
        trees = {
            "this tree": this_tree,
            f"baseline ({args.baseline})": _extract(args.baseline, base_tree),
        }
        warm = {name: _child(["-c", TRANSPORT_CHILD], tree)[:2] for name, tree in trees.items()}
        for tree in trees.values():  # the other loops the rounds use, compiled before timing
            _child(["-c", KERNEL_CHILD], tree)
            _child(["-c", MORPH_CHILD], tree)
        rounds: dict[str, list[dict]] = {name: [] for name in trees}
        for _ in range(args.reps):
            for name, tree in trees.items():  # interleaved: load hits both alike
                rounds[name].append(_measure(tree))
    keys = [k for k in rounds[next(iter(rounds))][0] if k not in ("solver", "n")]
    this, base = trees
    med = {
        name: {k: tuple(statistics.median(r[k][i] for r in rs) for i in (0, 1)) for k in keys}
        for name, rs in rounds.items()
    }
    load = os.getloadavg()[0]
    lines = [
        "## Cold start (`bench_cold_start`)",
        "",
        f"Medians of {args.reps} interleaved fresh interpreters per tree, wall s / CPU s "
        "(CPU: the child's user + system time; – where not measured). *baseline* is the "
        f"package at `{args.baseline}`. The transport is W2 between two "
        f"{rounds[this][0]['n']:,}-pixel discs, solver `{rounds[this][0]['solver']}`; "
        "*first transport* is the first call of a process (importing the solvers' "
        "modules and loading the cached compiled loops), *second* the same call again; "
        "the *of which* rows split the first transport's fixed part in another process. "
        "The morph is `otsil.morph('sphere', 'blob', resolution=256, iterations=3)` "
        "(defaults: hybrid, Large Steps): its start-up (what the first estimate loads, "
        "kept out of the history) and the sum of the stage seconds recorded for "
        "iterations 1 and 2. Targets: `import otsil` and `--help` ≤ 0.5 s; the first "
        "transport ≤ 0.3 s once the compiled loops are loaded (`otsil.ot.warm_up()`, "
        "which `otsil.morph` does by itself as its start-up); compiling and loading not "
        "counted in iteration 1.",
        "",
        f"| | {this} | {base} | baseline / this |",
        "|---|---:|---:|---:|",
    ]

    def cell(v: tuple[float, float]) -> str:
        return " / ".join("–" if x != x else f"{x:.3f}" for x in v)

    for k in keys:
        a, b = med[this][k], med[base][k]
        i = 1 if a[1] == a[1] else 0  # the ratio of CPU seconds where measured, else wall
        ratio = f"{b[i] / a[i]:.2f}" if a[i] > 0 and b[i] == b[i] else "–"
        lines.append(f"| {k} | {cell(a)} | {cell(b)} | {ratio} |")
    lines += [
        "",
        "First run after extracting a tree (numba compiles and caches the loops), "
        "whole process, wall / CPU s: "
        + ", ".join(f"{n} {w:.2f} / {c:.2f}" for n, (w, c) in warm.items())
        + f". Load average (1 min) at the start {load_start:.1f}, at the end {load:.1f}.",
    ]
    write_section("bench_cold_start", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
