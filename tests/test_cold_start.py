"""``import otsil`` loads no heavy dependency; the lazy names all resolve.

Each check runs in a fresh interpreter (``sys.modules`` of the test process
already holds everything). Timings are not tested here: see
``benchmarks/bench_cold_start.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import types

import pytest

import otsil

HEAVY = ("ot", "numba", "trimesh", "matplotlib", "skimage", "scipy")


def _fresh(code: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _loaded_after(code: str) -> set[str]:
    out = _fresh(
        code + f"\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    )
    return set(json.loads(out.splitlines()[-1]))


def test_import_otsil_loads_no_heavy_dependency():
    assert _loaded_after("import otsil") == set()


def _loaded_after_cli(argv: list[str]) -> set[str]:
    """The modules of ``HEAVY`` (and numpy) loaded after ``otsil.cli.main(argv)`` printed."""
    code = (
        "import contextlib, io, sys\n"
        "from otsil.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        f"        main({argv!r})\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print('numpy' in sys.modules)\n"
    )
    out = _fresh(
        code + f"import json\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    )
    numpy, heavy = out.splitlines()[-2:]
    return set(json.loads(heavy)) | ({"numpy"} if numpy == "True" else set())


def test_cli_help_loads_no_heavy_dependency():
    # the sub-commands' options (and the registries they list) are built on first use
    assert _loaded_after_cli(["--help"]) == set()
    # morph lists the strategies and integrators: numpy, but not scipy.sparse, POT or numba
    assert _loaded_after_cli(["morph", "--help"]) == {"numpy"}
    assert _loaded_after_cli(["animate", "--help"]) == {"numpy"}


def test_a_lazy_name_loads_only_what_it_needs():
    # a camera needs numpy only, not the transport solvers
    assert _loaded_after("import otsil\notsil.Camera.default(8)") == set()
    assert {"numba", "scipy"} <= _loaded_after("import otsil\notsil.transport")
    # POT (slow to import) only for the solvers that call its network simplex
    two = "import numpy as np, otsil\nx = np.random.default_rng(0).uniform(0, 9, (50, 2))\n"
    multiscale = two + "otsil.transport(x, None, x + 1, None, solver='multiscale')"
    assert "ot" not in _loaded_after(multiscale)
    assert "ot" in _loaded_after(two + "otsil.transport(x, None, x + 1, None, solver='exact')")


def test_every_public_name_resolves_and_dir_is_complete():
    for name in otsil.__all__:
        assert getattr(otsil, name) is not None
    assert set(otsil.__all__) <= set(dir(otsil))
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        _ = otsil.not_a_name


def test_the_registry_lists_every_strategy_in_a_fresh_process():
    """The baseline registers itself in its own module; the lazy registry still lists it."""
    out = _fresh("import otsil\nprint(sorted(otsil.STRATEGIES))")
    names = set(eval(out))  # a printed list of strings
    assert {"centroids", "vertices", "pixels", "pixels-w1", "pixels-w2", "diffrast"} <= names
    out = _fresh("import otsil\nprint(type(otsil.make_strategy('diffrast')).__name__)")
    assert out.strip() == "DiffRast"


def test_submodules_are_reachable_as_attributes():
    out = _fresh("import otsil\nprint(otsil.render.shade.__name__, otsil.mesh.Mesh.__name__)")
    assert out.split() == ["shade", "Mesh"]


def test_functions_named_like_their_modules_stay_functions():
    """``otsil.morph`` and ``otsil.transport`` are functions even after their modules load."""
    code = (
        "import otsil\n"
        "from otsil.morph import MorphResult\n"
        "import importlib\n"
        "importlib.import_module(otsil._EXPORTS['transport'])  # the module that defines it\n"
        "print(callable(otsil.morph) and not isinstance(otsil.morph, type(otsil)),"
        " otsil.transport.__name__, otsil.data.__name__)"
    )
    assert _fresh(code).split() == ["True", "transport", "otsil.data"]


def test_first_estimate_makes_a_cold_estimate_again_and_times_it_as_start_up():
    from otsil.morph import first_estimate

    calls = []

    def loading(mesh, views, warm):  # imports a module on its first call, like a cold solver
        calls.append(1)
        if len(calls) == 1:
            sys.modules["otsil_test_loaded_on_first_use"] = types.ModuleType("loaded")
        return len(calls)

    try:
        est, startup = first_estimate(loading, None, (), [])
    finally:
        sys.modules.pop("otsil_test_loaded_on_first_use", None)
    assert (est, len(calls)) == (2, 2) and startup > 0.0
    calls.clear()
    assert first_estimate(lambda *_: calls.append(1) or "warm", None, (), []) == ("warm", 0.0)
    assert len(calls) == 1


def test_a_cold_run_records_its_start_up_and_gives_the_warm_runs_result():
    """In a fresh process the first morph loads the solvers' modules and kernels (start-up
    outside the history); a second identical morph loads nothing and ends identical."""
    code = (
        "import numpy as np, otsil\n"
        "def run():\n"
        "    return otsil.morph(otsil.shapes.sphere(2), 'blob', resolution=96, iterations=3,\n"
        "                       strategy='centroids', integrator='gd')\n"
        "cold, warm = run(), run()\n"
        "print(cold.startup > 0, warm.startup == 0.0,\n"
        "      np.array_equal(cold.mesh.vertices, warm.mesh.vertices),\n"
        "      [r.iou for r in cold.history] == [r.iou for r in warm.history])\n"
    )
    assert _fresh(code).split() == ["True"] * 4


WARM_UP_CHILD = r"""
import json
import numpy as np
import otsil.ot
from otsil.ot import _loops

otsil.ot.warm_up()
ALL = _loops.KERNELS + _loops.OPTIONAL_KERNELS
loaded = {k.__name__ for k in ALL if k.signatures}
r = np.arange(128) + 0.5
X, Y = np.meshgrid(r, r)
def disc(cx, cy):
    inside = (X - cx) ** 2 + (Y - cy) ** 2 < 30.0**2
    return np.column_stack([X[inside], Y[inside]])
res = otsil.ot.transport(disc(56.0, 60.0), None, disc(72.0, 66.0), None, p=2)
otsil.ot.transport(disc(56.0, 60.0), None, disc(72.0, 66.0), None, p=2, source_cell=2.0)
after = {k.__name__ for k in ALL if k.signatures}
print(json.dumps({"solver": res.solver, "new": sorted(after - loaded), "loaded": len(loaded)}))
"""


def test_warm_up_loads_every_kernel_a_real_transport_calls():
    # a kernel first called by the real problem would be loaded (or compiled) inside it,
    # which is what warm_up exists to take out of the first transport
    got = json.loads(_fresh(WARM_UP_CHILD).splitlines()[-1])
    assert got["solver"] == "multiscale"
    assert got["loaded"] > 0
    assert got["new"] == []
