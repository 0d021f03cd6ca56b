"""Experiments: each is a module with ``run(out, quick=False) -> dict`` writing its figures and
tables into ``out``; ``otsil experiment NAME --out DIR [--quick]`` calls it.

An experiment that sweeps (runs independent morphs) also takes ``executor=``
(:mod:`otsil.executor`) and sends its morphs through ``executor.map``, so
``--workers N`` / ``--scheduler`` run them on Dask with the serial run's results.

An experiment's command-line name is its module's name with ``-`` for ``_``
(``shape_from_silhouettes.py`` is ``shape-from-silhouettes``), so adding an
experiment is adding a module; modules starting with ``_`` are helpers.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from pathlib import Path

__all__ = ["EXPERIMENTS", "run_experiment", "sweeps"]

#: name on the command line -> module under otsil.experiments
EXPERIMENTS = {
    info.name.replace("_", "-"): info.name
    for info in pkgutil.iter_modules([str(Path(__file__).parent)])
    if not info.name.startswith("_")
}


def run_experiment(name: str, out, quick: bool = False, executor=None) -> dict:
    """Run the experiment ``name``, writing into ``out``; returns its summary table.

    ``executor`` (:func:`otsil.executor.open_executor`) runs the morphs of an
    experiment that sweeps (:func:`sweeps`); None runs them here, in order.
    """
    module = _module(name)
    if executor is None:
        return module.run(out, quick=quick)
    if name not in sweeps():
        raise ValueError(f"{name} takes no executor; the experiments that sweep are "
                         f"{', '.join(sweeps())}")  # fmt: skip
    return module.run(out, quick=quick, executor=executor)


def sweeps() -> list[str]:
    """The experiments whose ``run`` takes an ``executor`` (independent morphs)."""
    return sorted(
        n for n in EXPERIMENTS if "executor" in inspect.signature(_module(n).run).parameters
    )


def _module(name: str):
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(EXPERIMENTS)}")
    return importlib.import_module(f"otsil.experiments.{EXPERIMENTS[name]}")
