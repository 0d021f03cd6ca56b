"""Named meshes: built-in procedural shapes and the pinned benchmark models.

Built-ins (``sphere``, ``torus``, ``box``, ``puppet``, ``blob``) are generated
at call time by :mod:`otsil.shapes`. The benchmark models (``armadillo``,
``lucy``, ``suzanne``, ``spot``, ``igea``) are files pinned by URL (at a fixed
upstream commit) and SHA-256. A model file is looked up

1. in the folder named by the environment variable ``OTSIL_DATA_DIR``, if set
   (CI and tests point it at a folder holding the files; no download happens
   when the file is there), then
2. in the user cache, ``pooch.os_cache("otsil")``, downloading it there with
   pooch when missing.

Either way its SHA-256 is checked on every call, so a truncated or different
file is reported, never loaded. Sources and terms of use of the models (some
are for research and teaching use only, with credit) are in ``data/README.md``
of the repository.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

from otsil import shapes
from otsil.io import load_mesh
from otsil.io import sha256 as _sha256
from otsil.mesh import Mesh

__all__ = ["ENV_VAR", "MODELS", "BUILTINS", "Model", "names", "path", "load", "resolve_mesh"]

#: Environment variable naming a local folder of model files, read before the cache.
ENV_VAR = "OTSIL_DATA_DIR"


class Model(NamedTuple):
    """A pinned model file: its name on disk, immutable URL and SHA-256."""

    filename: str
    url: str
    sha256: str
    source: str


_GH = "https://raw.githubusercontent.com/"
_CR = _GH + "Profactor/continuous-remeshing/2e556421a6096701519c4f106d4af1f0588e19dd/data/"
_CTM = _GH + "alecjacobson/common-3d-test-models/8a4f8642acaf43f9cd7b67858a1502e1055ef202/data/"

#: The benchmark models, pinned.
MODELS: Mapping[str, Model] = MappingProxyType(
    {
        "armadillo": Model(
            "armadillo.obj",
            _CR + "armadillo.obj",
            "fd25edd020bef63a5999073774ef4f0775d6ce96b7b17370e69019585f953508",
            "Stanford 3D Scanning Repository (research/teaching use, with credit)",
        ),
        "lucy": Model(
            "lucy.obj",
            _CR + "lucy.obj",
            "f906abd50e4fdfa81edf0f26f4613a9170713133f345d889a0edf1e258f11946",
            "Stanford 3D Scanning Repository (research/teaching use, with credit)",
        ),
        "suzanne": Model(
            "suzanne.obj",
            _CTM + "suzanne.obj",
            "d8684326f9bd8cfc24d3d302c1042fa16f63d2e66e49ed56b413fa20bed271e6",
            "Blender",
        ),
        "spot": Model(
            "spot.obj",
            _CTM + "spot.obj",
            "0738b5e8608fed74e5e8c7aa8dd0af97b4b74f9f6cbf7aac84cd7e40b2e44a75",
            "Keenan Crane (CC0)",
        ),
        "igea": Model(
            "igea.ply",
            _CTM + "igea.ply",
            "75f065f8fefbb468363718a5df39cc73c89e97c2ce3fa8a3b0086a08bb466222",
            "Cyberware (research/teaching use, with credit)",
        ),
    }
)

#: The built-in procedural shapes, generated with their default parameters.
BUILTINS: Mapping[str, Callable[[], Mesh]] = MappingProxyType(
    {
        "sphere": shapes.sphere,
        "torus": shapes.torus,
        "box": shapes.box,
        "puppet": shapes.puppet,
        "blob": shapes.blob,
    }
)


def names() -> list[str]:
    """All names :func:`load` accepts: built-ins first, then the benchmark models.

    Examples
    --------
    >>> names()[:3]
    ['sphere', 'torus', 'box']
    """
    return [*BUILTINS, *MODELS]


def _cache_dir() -> Path:
    import pooch

    return Path(pooch.os_cache("otsil"))


def _unknown(name: object) -> ValueError:
    return ValueError(f"unknown mesh name {name!r}; known names: {', '.join(names())}")


def path(name: str) -> Path:
    """Local path of a benchmark model's file, verified by SHA-256; downloads if needed.

    Parameters
    ----------
    name : str
        One of the benchmark models (``armadillo``, ``lucy``, ``suzanne``,
        ``spot``, ``igea``).

    Returns
    -------
    pathlib.Path
        The file in ``$OTSIL_DATA_DIR`` if there, else in the user cache.

    Raises
    ------
    ValueError
        If the name is not a model file (built-ins have no file), if
        ``OTSIL_DATA_DIR`` is set but not a folder, if the local file's
        SHA-256 differs from the pinned one, or if the file is not local and
        cannot be downloaded (the message says how to get it).
    """
    if name in BUILTINS:
        raise ValueError(f"{name!r} is a built-in shape generated in memory; it has no file")
    if name not in MODELS:
        raise _unknown(name)
    model = MODELS[name]
    folder = os.environ.get(ENV_VAR)
    if folder:
        root = Path(folder).expanduser()
        if not root.is_dir():
            raise ValueError(
                f"{ENV_VAR}={folder} is not a folder; point it at the folder holding "
                f"{model.filename} or unset it"
            )
        local = root / model.filename
        if local.is_file():
            found = _sha256(local)
            if found != model.sha256:
                raise ValueError(
                    f"{local} has SHA-256 {found[:12]}…, expected {model.sha256[:12]}…: it is "
                    f"damaged or another version; replace it with {model.url}"
                )
            return local
    return _fetch(name, model, folder)


def _fetch(name: str, model: Model, folder: str | None) -> Path:
    import pooch

    cache = _cache_dir()
    where = f"is not in {ENV_VAR}={folder}" if folder else f"is not local ({ENV_VAR} is not set)"
    try:
        fetched = pooch.retrieve(
            model.url,
            known_hash=f"sha256:{model.sha256}",
            fname=model.filename,
            path=cache,
            downloader=pooch.HTTPDownloader(timeout=60),
            progressbar=False,
        )
    except Exception as err:  # network errors, HTTP errors, hash mismatch, disk errors
        raise ValueError(
            f"cannot get model {name!r}: {model.filename} {where} and downloading {model.url} "
            f"into {cache} failed ({type(err).__name__}: {str(err)[:200]}); connect to the "
            f"internet, or download it yourself and set {ENV_VAR} to its folder"
        ) from err
    return Path(fetched)


def load(name: str) -> Mesh:
    """A named mesh: a built-in shape or a benchmark model.

    Models are returned as stored (their own scale and centre, which differ
    wildly between models); pass them through :func:`otsil.normalize` before
    comparing. All names have +y up and face +z.

    Parameters
    ----------
    name : str
        One of :func:`names`.

    Returns
    -------
    Mesh
        For models, ``path`` is the file read.

    Raises
    ------
    ValueError
        On an unknown name, or a model file that is neither local nor
        downloadable (see :func:`path`).

    Examples
    --------
    >>> load("torus").n_faces
    4096
    """
    if not isinstance(name, str):
        raise TypeError(f"mesh name must be a string, got {type(name).__name__}")
    if name in BUILTINS:
        return BUILTINS[name]()
    return load_mesh(path(name))


def resolve_mesh(spec) -> Mesh:
    """Load a mesh named on the command line (a registry name, else a file path), or coerce one.

    Names have no extension and mesh files need one, so the two cannot clash:
    a string in :func:`names` is always the registry's (write ``./torus.obj``
    for a file).

    Parameters
    ----------
    spec : str, os.PathLike, Mesh or mesh-like
        One of :func:`names`, or a path to a mesh file in any format of
        :func:`otsil.load_mesh`; or an object :meth:`Mesh.coerce` accepts (a
        ``trimesh.Trimesh``, a ``(vertices, faces)`` pair, …).

    Returns
    -------
    Mesh

    Raises
    ------
    ValueError
        If ``spec`` is neither a known name nor an existing file (the message
        lists the names), or if loading fails.
    TypeError
        If ``spec`` is an object :meth:`Mesh.coerce` does not accept.

    Examples
    --------
    >>> resolve_mesh("box").n_faces
    12
    """
    if isinstance(spec, Mesh):
        return spec
    if not isinstance(spec, str | os.PathLike):
        return Mesh.coerce(spec)  # trimesh objects, (V, F) pairs, anything with .vertices/.faces
    if isinstance(spec, str) and spec in names():
        return load(spec)
    p = Path(spec)
    if p.exists():
        return load_mesh(p)
    raise ValueError(
        f"{str(spec)!r} is neither a known name nor an existing file; give a path to an "
        f"OBJ/PLY/OFF/STL/GLB file or one of: {', '.join(names())}"
    )
