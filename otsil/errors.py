"""Named errors that callers (the command line above all) tell apart from other ``ValueError``.

Each is a subclass of the built-in exception the API already raised in its
place, so ``except ValueError`` keeps working.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "OutputExistsError",
    "TooLargeError",
    "IterationError",
    "BehindCameraError",
    "SolverError",
    "DivergedError",
    "solver_failures",
]


class OutputExistsError(ValueError):
    """A destination file exists and the caller did not allow replacing it.

    The message names the API's way out (``overwrite=True``); the command line
    names its own (``--force``) from :attr:`path`.
    """

    def __init__(self, path: str | Path, message: str | None = None):
        self.path = Path(path)
        super().__init__(message or f"{self.path}: file exists; pass overwrite=True to replace it")


class TooLargeError(ValueError):
    """An input or a requested size would need more memory than allowed or available.

    Raised before anything is allocated; the message gives the size that would
    be needed and the limit.
    """


class IterationError(Exception):
    """A failure of one iteration of a run that started well (the step, not the input).

    :func:`otsil.morph` stops on these, keeping the last good mesh and the
    history (``stopped="error"``, or ``"diverged"`` for :class:`DivergedError`);
    any other exception propagates.
    """


class BehindCameraError(IterationError, ValueError):
    """Points lie at or behind a perspective camera (depth at or below its ``near``).

    Before a run this is a bad camera or an unnormalised mesh; during one, a
    step that threw vertices past the camera (a step size too large).
    """


class SolverError(IterationError, RuntimeError):
    """A transport solver or an integrator's linear solve failed (no convergence, singular)."""


class DivergedError(IterationError, FloatingPointError):
    """The vertices became non-finite or their bounding box grew far beyond the start's."""


@contextlib.contextmanager
def solver_failures(what: str) -> Iterator[None]:
    """Re-raise what solvers report on failure as :class:`SolverError`.

    That is ``RuntimeError`` (no convergence), ``numpy.linalg.LinAlgError``
    and ``FloatingPointError``; ``NotImplementedError`` and ``RecursionError``
    (bugs) pass unchanged.
    """
    from numpy.linalg import LinAlgError

    try:
        yield
    except IterationError:
        raise
    except (NotImplementedError, RecursionError):
        raise
    except (RuntimeError, LinAlgError, FloatingPointError) as err:
        raise SolverError(f"{what} failed ({type(err).__name__}: {err})") from err
