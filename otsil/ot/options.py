"""Solver options from keyword arguments, names checked strictly."""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["make_options", "option_names"]


def option_names(cls: type) -> set[str]:
    """The option names of an options dataclass."""
    return {f.name for f in dataclasses.fields(cls)}


def make_options(cls: type, options: dict[str, Any], solver: str):
    """``cls(**options)``, with a ``TypeError`` naming the valid options for a name ``cls``
    does not have (``solver`` names the solver in the message); values are checked by
    ``cls`` itself (``ValueError``)."""
    unknown = sorted(set(options) - option_names(cls))
    if unknown:
        valid = ", ".join(sorted(option_names(cls) | {"warm_start"}))
        raise TypeError(
            f"solver={solver!r} takes no option {', '.join(map(repr, unknown))}; "
            f"its options are: {valid}"
        )
    return cls(**options)
