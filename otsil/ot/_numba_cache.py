"""Where numba caches the compiled transport kernels, set before numba is first imported.

numba caches a compiled function next to its source (``__pycache__`` of the
package) or, when that is read-only, in the user's cache folder
(``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``); with neither writable,
``cache=True`` fails. :func:`ensure_cache_dir` then points ``NUMBA_CACHE_DIR``
at a per-user folder of the temporary directory. It only ever sets that one
environment variable, and only when it is unset. :func:`announce_compile`
says, in one line on stderr, when the kernels have no cache entry yet.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["announce_compile", "cache_dir_fallback", "ensure_cache_dir", "uncached_folder"]


def _writable(path: Path) -> bool:
    """Whether ``path`` could be written: it, or its nearest existing parent, is writable."""
    while not path.exists():
        if path.parent == path:
            return False
        path = path.parent
    return os.access(path, os.W_OK | os.X_OK)


def cache_dir_fallback(package_dir: Path, environ) -> str | None:
    """The ``NUMBA_CACHE_DIR`` to set for kernels in ``package_dir``, or None to leave numba alone.

    None when ``NUMBA_CACHE_DIR`` is already set, or when the package's
    ``__pycache__`` or the user's numba cache folder is writable.
    """
    if environ.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(package_dir / "__pycache__"):
        return None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(environ.get("HOME", "/"), ".cache")
    if environ.get("HOME") or environ.get("XDG_CACHE_HOME"):
        if _writable(Path(base) / "numba"):
            return None
    user = getattr(os, "getuid", lambda: "user")()
    return os.path.join(tempfile.gettempdir(), f"otsil-numba-cache-{user}")


def ensure_cache_dir(package_dir: Path) -> None:
    """Set ``NUMBA_CACHE_DIR`` to a writable temporary folder when numba could not cache."""
    fallback = cache_dir_fallback(package_dir, os.environ)
    if fallback is not None:
        os.environ["NUMBA_CACHE_DIR"] = fallback


def uncached_folder(kernels) -> str | None:
    """The cache folder of ``kernels`` (numba dispatchers) when one of them has no cache
    entry yet, so it will compile on first use; None when all are cached (or numba's
    cache layout is not the one this reads)."""
    try:
        missing = [k for k in kernels if not os.path.exists(k._cache._cache_file._index_path)]
        return str(kernels[0]._cache.cache_path) if missing else None
    except AttributeError:
        return None


def announce_compile(kernels, seconds: float, stream) -> bool:
    """Write one line to ``stream`` when ``kernels`` will compile on first use; returns
    whether it did."""
    folder = uncached_folder(kernels)
    if folder is None:
        return False
    print(
        f"otsil: compiling the transport kernels on first use, about {seconds:.0f} s; "
        f"cached in {folder}",
        file=stream,
    )
    return True
