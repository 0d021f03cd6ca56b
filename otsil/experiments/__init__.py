"""Experiments: each is a module with ``run(out, quick=False) -> dict`` writing its figures and
tables into ``out``; ``otsil experiment NAME --out DIR [--quick]`` calls it.

An experiment's command-line name is its module's name with ``-`` for ``_``
(``shape_from_silhouettes.py`` is ``shape-from-silhouettes``), so adding an
experiment is adding a module; modules starting with ``_`` are helpers.
"""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

__all__ = ["EXPERIMENTS", "run_experiment"]

#: name on the command line -> module under otsil.experiments
EXPERIMENTS = {
    info.name.replace("_", "-"): info.name
    for info in pkgutil.iter_modules([str(Path(__file__).parent)])
    if not info.name.startswith("_")
}


def run_experiment(name: str, out, quick: bool = False) -> dict:
    """Run the experiment ``name``, writing into ``out``; returns its summary table."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(EXPERIMENTS)}")
    module = importlib.import_module(f"otsil.experiments.{EXPERIMENTS[name]}")
    return module.run(out, quick=quick)
