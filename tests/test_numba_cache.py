"""The numba cache fallback of the transport kernels (otsil.ot._numba_cache)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from otsil.ot import _numba_cache


@pytest.fixture
def writable(monkeypatch):
    """Which folders count as writable (as root every folder is, so the test decides)."""
    allowed: set[str] = set()

    def fake(path: Path) -> bool:
        return any(str(path).startswith(a) for a in allowed)

    monkeypatch.setattr(_numba_cache, "_writable", fake)
    return allowed


def test_leaves_numba_alone_when_the_package_or_home_can_cache(writable):
    pkg = Path("/pkg/otsil/ot")
    env = {"HOME": "/home/u"}
    writable.add("/pkg")
    assert _numba_cache.cache_dir_fallback(pkg, env) is None
    writable.clear()
    writable.add("/home/u/.cache")
    assert _numba_cache.cache_dir_fallback(pkg, env) is None
    writable.clear()
    writable.add("/xdg")
    assert _numba_cache.cache_dir_fallback(pkg, {**env, "XDG_CACHE_HOME": "/xdg"}) is None


def test_falls_back_to_the_temporary_folder_when_nothing_is_writable(writable):
    got = _numba_cache.cache_dir_fallback(Path("/pkg/otsil/ot"), {"HOME": "/home/u"})
    assert got is not None and got.startswith(tempfile.gettempdir())
    # a cache folder the user chose is never overridden
    env = {"HOME": "/home/u", "NUMBA_CACHE_DIR": "/mine"}
    assert _numba_cache.cache_dir_fallback(Path("/pkg"), env) is None


def test_ensure_cache_dir_sets_only_numba_cache_dir(writable, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", "/home/u")
    _numba_cache.ensure_cache_dir(Path("/pkg/otsil/ot"))
    import os

    assert os.environ["NUMBA_CACHE_DIR"].startswith(tempfile.gettempdir())


def test_importing_otsil_keeps_a_users_numba_cache_dir(tmp_path):
    code = "import os, otsil; print(os.environ['NUMBA_CACHE_DIR'])"
    env = {"NUMBA_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(tmp_path)


def _kernel(index_path, folder):
    """A stand-in for a numba dispatcher: where its cache index would be."""
    from types import SimpleNamespace as NS

    return NS(_cache=NS(_cache_file=NS(_index_path=str(index_path)), cache_path=str(folder)))


def test_announces_compiling_only_when_a_kernel_has_no_cache_entry(tmp_path):
    import io

    cached = tmp_path / "k.nbi"
    cached.write_text("")
    out = io.StringIO()
    assert not _numba_cache.announce_compile([_kernel(cached, tmp_path)], 10.0, out)
    assert out.getvalue() == ""
    kernels = [_kernel(cached, tmp_path), _kernel(tmp_path / "missing.nbi", tmp_path)]
    assert _numba_cache.announce_compile(kernels, 10.0, out)
    line = out.getvalue()
    assert line.count("\n") == 1 and "about 10 s" in line and str(tmp_path) in line
    # a numba whose cache layout differs: say nothing rather than fail
    assert _numba_cache.uncached_folder([object()]) is None


def test_the_first_transport_runs_as_a_user_who_can_write_neither_package_nor_home():
    """The real case behind the fallback: numba's ``cache=True`` fails with "no locator
    available" when neither the package's ``__pycache__`` nor the user's home is
    writable. As root every folder is writable, so this switches to ``nobody``."""
    import os

    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("switching to an unprivileged user needs root (CI runs as root)")
    import pwd

    try:
        nobody = pwd.getpwnam("nobody")
    except KeyError:
        pytest.skip("no 'nobody' user on this machine")
    ids = dict(user=nobody.pw_uid, group=nobody.pw_gid, extra_groups=[])
    try:
        probe = subprocess.run(
            [sys.executable, "-c", "import otsil"], capture_output=True, cwd="/", **ids
        )
    except PermissionError:
        probe = None
    if probe is None or probe.returncode != 0:
        pytest.skip(f"'nobody' cannot run {sys.executable} with otsil importable here")
    package = Path(__file__).resolve().parents[1] / "otsil" / "ot"
    check = "import os, sys; sys.exit(os.access(sys.argv[1], os.W_OK))"
    writable = subprocess.run([sys.executable, "-c", check, str(package)], cwd="/", **ids)
    if writable.returncode:
        pytest.skip(f"{package} is writable by 'nobody', so the fallback would not be needed")
    code = (
        "import numpy as np, otsil; x = np.random.default_rng(0).uniform(0, 64, (3000, 2)); "
        "r = otsil.transport(x, None, x + 1.0, None, solver='multiscale'); print(r.cost)"
    )
    env = {"HOME": "/nonexistent", "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd="/", **ids
    )
    assert proc.returncode == 0, proc.stderr
    # a translation by (1, 1) costs 2 px²; a blurred plan costs a little more, never less
    assert 2.0 - 1e-9 <= float(proc.stdout.strip().splitlines()[-1]) < 4.0
