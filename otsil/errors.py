"""Named errors that callers (the command line above all) tell apart from other ``ValueError``.

Each is a subclass of the built-in exception the API already raised in its
place, so ``except ValueError`` keeps working.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["OutputExistsError", "TooLargeError"]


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
