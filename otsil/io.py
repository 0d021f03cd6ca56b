"""Reading and writing meshes and binary masks, and atomic file replacement.

Every writer here goes through :func:`atomic_path`: the file is written under a
temporary name in the destination's directory and renamed into place only once
complete, so a crash or an error never leaves a half-written file, and an
existing file is replaced only when the caller says ``overwrite=True``.
Other modules that write results (CSV, JSON, pictures) should use it too.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from otsil.errors import OutputExistsError, TooLargeError
from otsil.mesh import Mesh

__all__ = [
    "MESH_FORMATS",
    "atomic_path",
    "is_partial",
    "sha256",
    "load_mesh",
    "save_mesh",
    "read_mask",
    "write_mask",
]

#: File extensions :func:`load_mesh` and :func:`save_mesh` understand.
MESH_FORMATS = ("obj", "ply", "off", "stl", "glb")

# Formats that store one vertex per face corner (STL) or split vertices at
# attribute seams (glTF): coincident positions are merged so the mesh is
# connected the way its geometry is.
_MERGED_FORMATS = ("stl", "glb")

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


# --------------------------------------------------------------------------- atomic writes


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write to; on success move it onto ``path`` atomically.

    The temporary file lives in the destination's directory (so the final
    rename never crosses file systems) and keeps the destination's extension
    (so writers that pick a format by extension still work). It is created
    empty with the usual permissions (``0o666`` less the umask). If the body
    raises, the temporary file is removed and ``path`` is untouched.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file. Its directory must exist.
    overwrite : bool, default False
        Replace ``path`` if it exists. When False an existing file is an error,
        checked before the body runs and again, race-free, at the final rename.

    Yields
    ------
    pathlib.Path
        The temporary file to write.

    Raises
    ------
    OutputExistsError
        (a ``ValueError``) If ``path`` exists and ``overwrite`` is False.
    ValueError
        If ``path`` is a directory, or if its directory does not exist.
    OSError
        If the file cannot be written (permissions, a full disk); the message
        names ``path``, never the temporary file.

    Examples
    --------
    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp()) / "notes.txt"
    >>> with atomic_path(out) as tmp:
    ...     _ = tmp.write_text("done")
    >>> out.read_text()
    'done'
    """
    dest = Path(path)
    if dest.is_dir():
        raise ValueError(f"{dest} is a directory; give a file name to write to")
    if not dest.parent.is_dir():
        raise ValueError(f"cannot write {dest}: directory {dest.parent} does not exist; create it")
    if dest.exists() and not overwrite:
        raise OutputExistsError(dest)
    tmp = dest.with_name(f".{dest.name}.{secrets.token_hex(6)}.part{dest.suffix}")
    try:
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
    except OSError as err:
        raise _named(err, dest) from None
    try:
        try:
            yield tmp
        except (OSError, ValueError) as err:  # a writer's message names the temporary file
            if str(tmp) in str(err) or getattr(err, "filename", None) == str(tmp):
                raise _named(err, dest, tmp) from err
            raise
        try:
            with open(tmp, "rb+") as fh:  # flush to disk before the rename makes it visible
                os.fsync(fh.fileno())
            if overwrite:
                os.replace(tmp, dest)
            else:
                try:
                    os.link(tmp, dest)  # fails if dest appeared meanwhile, unlike a rename
                except FileExistsError:
                    raise OutputExistsError(dest) from None
                except OSError:  # file system without hard links
                    if dest.exists():
                        raise OutputExistsError(dest) from None
                    os.replace(tmp, dest)
        except OutputExistsError:
            raise
        except OSError as err:
            raise _named(err, dest) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def _named(err: OSError | ValueError, dest: Path, tmp: Path | None = None) -> Exception:
    """The same error about ``dest``, without the temporary file's name."""
    if isinstance(err, OSError) and err.errno is not None:
        reason = err.strerror or str(err)
        fix = _OS_FIXES.get(err.errno, "check the folder and try again")
        return type(err)(err.errno, f"cannot write {dest}: {reason}; {fix}")
    text = str(err) if tmp is None else str(err).replace(str(tmp), str(dest))
    return ValueError(text if str(dest) in text else f"cannot write {dest}: {text}")


_OS_FIXES = {
    errno.EACCES: "choose a folder you can write to",
    errno.EPERM: "choose a folder you can write to",
    errno.EROFS: "the file system is read-only; choose another folder",
    errno.ENOSPC: "the disk is full; free some space or choose another folder",
    errno.ENAMETOOLONG: "choose a shorter name",
}


def is_partial(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a temporary file :func:`atomic_path` left behind (a killed write).

    Such files are hidden (``.NAME.XXXXXXXXXXXX.partEXT``) and never complete;
    they can be deleted, and an output folder holding nothing else is empty.
    """
    return _PARTIAL.fullmatch(Path(path).name) is not None


_PARTIAL = re.compile(r"\..+\.[0-9a-f]{12}\.part(\.[^.]*)?")


def sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, as hex (read in 1 MiB blocks)."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --------------------------------------------------------------------------- meshes


def _extension(path: Path) -> str:
    ext = path.suffix.lower().lstrip(".")
    if ext not in MESH_FORMATS:
        shown = path.suffix or "no extension"
        raise ValueError(
            f"{path}: unknown mesh format ({shown}); use one of "
            + ", ".join("." + e for e in MESH_FORMATS)
        )
    return ext


def _merge_coincident(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly equal vertex positions, keeping first-occurrence order."""
    v = vertices + 0.0  # -0.0 -> 0.0 so signed zeros merge
    _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # unique rows in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return v[first[order]], rank[inverse.ravel()][faces]


def _ply_header(path: Path) -> tuple[str, list[tuple[str, int, list[list[str]]]], int] | None:
    """Parse a PLY header: (format, [(element, count, [property tokens])], data offset)."""
    with open(path, "rb") as fh:
        if fh.read(4) not in (b"ply\n", b"ply\r"):
            return None
        fh.seek(0)
        lines = []
        while True:
            line = fh.readline()
            if not line or len(lines) > 10_000:
                return None
            text = line.decode("ascii", errors="replace").strip()
            lines.append(text)
            if text == "end_header":
                break
        offset = fh.tell()
    fmt = ""
    elements: list[tuple[str, int, list[list[str]]]] = []
    for text in lines[1:]:
        tok = text.split()
        if not tok:
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements:
            elements[-1][2].append(tok[1:])
    return fmt, elements, offset


def _check_strip_ply(path: Path, fmt: str, elements, offset: int) -> None:
    """Check a strip PLY before libigl reads it: binary, whole, with a triangle's worth of strips.

    libigl reads a truncated file on silently and crashes the process (a
    segmentation fault) on strip lists of fewer than two indices, so the data
    is walked here first: fixed-size elements are skipped by size, list
    elements by their counts.
    """
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise ValueError(
            f"{path}: PLY triangle strips are supported in binary files only, this one is "
            f"{fmt or 'of unknown format'}; convert it to a PLY with a face element"
        )
    order = "<" if fmt == "binary_little_endian" else ">"
    raw = path.read_bytes()
    pos, n_strip_indices = offset, 0
    short = ValueError(f"{path}: PLY data ends early (truncated file); re-download it")
    for name, count, props in elements:
        try:
            if not any(p[0] == "list" for p in props):
                pos += count * sum(np.dtype(_PLY_TYPES[p[0]]).itemsize for p in props)
                continue
            count_t = np.dtype(order + _PLY_TYPES[props[0][1]])
            item_size = np.dtype(_PLY_TYPES[props[0][2]]).itemsize
        except (KeyError, IndexError) as err:
            raise ValueError(f"{path}: bad PLY property {err}; file is corrupt") from None
        if len(props) != 1 or name != "tristrips":
            raise ValueError(
                f"{path}: PLY element '{name}' has list properties besides the strips; "
                "only vertex and tristrips elements are supported in strip files"
            )
        for _ in range(count):
            if pos + count_t.itemsize > len(raw):
                raise short
            n = int(np.frombuffer(raw, dtype=count_t, count=1, offset=pos)[0])
            if n < 0:
                raise ValueError(f"{path}: negative PLY list length; file is corrupt")
            pos += count_t.itemsize + n * item_size
            n_strip_indices += n
    if pos > len(raw):
        raise short
    if n_strip_indices < 3:
        raise ValueError(f"{path} holds no triangle faces (strips of {n_strip_indices} indices)")


def _load_ply_tristrips(path: Path, fmt: str, elements, offset: int) -> tuple[np.ndarray, ...]:
    """Vertices and triangles of a binary PLY whose faces are a ``tristrips`` element, by libigl.

    libigl's reader splits the strips at -1 and flips every other triangle back
    to its strip's winding. It keeps the degenerate triangles (a repeated
    index) that join strips, which are dropped here.
    """
    import igl

    _check_strip_ply(path, fmt, elements, offset)
    vertices, faces = igl.read_triangle_mesh(str(path))[:2]
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    a, b, c = faces.T
    return np.asarray(vertices, dtype=np.float64), faces[(a != b) & (b != c) & (c != a)]


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read a triangle mesh from an OBJ, PLY, OFF, STL or GLB file.

    Files go through trimesh without processing, so vertices keep the file's
    order (OBJ vertices are the file's ``v`` lines, whatever its texture
    coordinates; polygons are split into triangles). STL and GLB files,
    which repeat a vertex per corner or per attribute seam, have exactly
    coincident vertices merged (kept in order of first use). GLB scenes are
    flattened: every geometry, placed by its node transform, in one mesh.
    PLY files whose faces are a ``tristrips`` element (e.g. Igea) are read by
    libigl, since trimesh reads them as point clouds: strips are split at -1,
    every other triangle of a strip is flipped back to the strip's winding and
    degenerate triangles are dropped.

    Parameters
    ----------
    path : str or os.PathLike
        The file; the format is taken from its extension.

    Returns
    -------
    Mesh
        With ``path`` set to the file, so :func:`save_mesh` will not clobber it.

    Raises
    ------
    ValueError
        If the file is missing, has an unknown extension, cannot be parsed, or
        holds no triangles (a point cloud).

    Examples
    --------
    >>> import tempfile
    >>> from otsil.shapes import box
    >>> out = Path(tempfile.mkdtemp()) / "box.ply"
    >>> save_mesh(box(), out)
    >>> load_mesh(out).n_faces
    12
    """
    import trimesh

    p = Path(path)
    ext = _extension(p)
    if not p.exists():
        raise ValueError(f"mesh file {p} does not exist; check the path")
    if not p.is_file():
        raise ValueError(f"{p} is not a file; give the path of a mesh file")

    try:
        header = _ply_header(p) if ext == "ply" else None
        if header is not None and any(name == "tristrips" for name, _, _ in header[1]):
            vertices, faces = _load_ply_tristrips(p, *header)
        else:
            with open(p, "rb") as fh:
                loaded = trimesh.load_mesh(fh, file_type=ext, process=False, maintain_order=True)
            vertices = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64)
            faces = np.asarray(getattr(loaded, "faces", np.empty((0, 3))), dtype=np.int64)
    except ValueError as err:
        if str(err).startswith(str(p)):
            raise
        raise ValueError(
            f"could not read {p} as {ext.upper()}: {err}; is the file corrupt?"
        ) from err
    except Exception as err:  # trimesh raises many types on malformed files
        msg = f"{type(err).__name__}: {err}"
        raise ValueError(
            f"could not read {p} as {ext.upper()} ({msg}); is the file corrupt?"
        ) from err

    faces = faces.reshape(-1, 3) if faces.size else np.empty((0, 3), dtype=np.int64)
    _check_complete(p, ext, header, len(vertices), len(faces))
    if len(faces) == 0:
        raise ValueError(
            f"{p} holds no triangle faces ({len(vertices)} vertices): it is a point cloud, "
            f"empty, or not a valid {ext.upper()} file; give a triangle mesh"
        )
    if ext in _MERGED_FORMATS:
        vertices, faces = _merge_coincident(vertices, faces)
    try:
        return Mesh(vertices, faces, path=p.resolve())
    except (ValueError, TypeError) as err:
        raise ValueError(f"{p} is not a valid mesh: {err}") from err


_OBJ_ZERO_INDEX = re.compile(rb"^[ \t]*f[ \t][^\n]*?(?<=[ \t])[-+]?0+(?=[/ \t\r\n]|$)", re.M)


def _check_complete(p: Path, ext: str, ply_header, n_vertices: int, n_faces: int) -> None:
    """Refuse what trimesh reads silently wrong: OBJ index 0 and truncated OFF/PLY bodies."""
    if ext == "obj":
        with open(p, "rb") as fh:
            raw = fh.read()
        hit = _OBJ_ZERO_INDEX.search(raw)
        if hit:
            end = raw.find(b"\n", hit.start())
            line = raw[hit.start() : None if end < 0 else end].decode("ascii", "replace").strip()
            raise ValueError(
                f"{p}: face {line!r} uses vertex index 0, but OBJ counts vertices from 1; "
                "the file is corrupt or 0-based: add 1 to every face index"
            )
        return
    counts = None
    if ext == "off":
        counts = _off_counts(p)
    elif ext == "ply" and ply_header is not None:
        found = {name: count for name, count, _ in ply_header[1]}
        counts = (found.get("vertex"), found.get("face"))
    if counts is None or not counts[1]:  # no faces announced: a point cloud, said below
        return
    want_v, want_f = counts
    if (want_v is not None and n_vertices < want_v) or (want_f is not None and n_faces < want_f):
        raise ValueError(
            f"{p}: the {ext.upper()} header announces {want_v} vertices and {want_f} faces but "
            f"the file holds {n_vertices} and {n_faces} (truncated file?); re-export or "
            "re-download it"
        )


def _off_counts(p: Path) -> tuple[int, int] | None:
    """Vertex and face counts from an OFF header, or None if it cannot be read."""
    with open(p, "rb") as fh:
        tokens: list[str] = []
        for raw in fh:
            line = raw.split(b"#", 1)[0].decode("ascii", "replace").split()
            tokens += line
            if len(tokens) >= 3 and tokens[0].upper().endswith("OFF"):
                break
            if len(tokens) > 8:
                return None
    if len(tokens) < 3 or not tokens[0].upper().endswith("OFF"):
        return None
    try:
        return int(tokens[1]), int(tokens[2])
    except ValueError:
        return None


def save_mesh(mesh: Mesh, path: str | os.PathLike, overwrite: bool = False) -> None:
    """Write a mesh atomically to an OBJ, PLY, OFF, STL or GLB file.

    An existing file is never replaced unless ``overwrite=True``; the message
    says so specially when it is the file the mesh was loaded from
    (``mesh.path``). OBJ and OFF are written with 17 significant digits and PLY
    (binary) in float64, so they read back bit for bit; STL and GLB store
    float32.

    Parameters
    ----------
    mesh : Mesh
        The mesh.
    path : str or os.PathLike
        Destination; its extension picks the format.
    overwrite : bool, default False
        Replace an existing file, including the mesh's own source file.

    Raises
    ------
    ValueError
        On an unknown extension, an existing destination without
        ``overwrite=True``, or a missing directory.
    TypeError
        If ``mesh`` is not a :class:`Mesh`.
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"save_mesh expects an otsil.Mesh, got {type(mesh).__name__}")
    dest = Path(path)
    ext = _extension(dest)
    if not overwrite and mesh.path is not None and dest.exists():
        with contextlib.suppress(OSError):
            if os.path.samefile(dest, mesh.path):
                raise ValueError(
                    f"{dest} is the file this mesh was loaded from; save elsewhere or pass "
                    "overwrite=True to replace it"
                )
    raw = _encode(mesh, ext)
    with atomic_path(dest, overwrite=overwrite) as tmp:
        tmp.write_bytes(raw)


def _text_rows(prefix: str, rows: np.ndarray, fmt: str) -> str:
    if len(rows) == 0:
        return ""
    line = prefix + " ".join([fmt] * rows.shape[1]) + "\n"
    return (line * len(rows)) % tuple(rows.ravel().tolist())


def _encode(mesh: Mesh, ext: str) -> bytes:
    """File contents; '%.17g' and float64 PLY round-trip every double exactly."""
    v, f = mesh.vertices, mesh.faces
    if ext == "obj":
        return (
            "# written by otsil\n" + _text_rows("v ", v, "%.17g") + _text_rows("f ", f + 1, "%d")
        ).encode("ascii")
    if ext == "off":
        text = f"OFF\n{len(v)} {len(f)} 0\n" + _text_rows("", v, "%.17g")
        return (text + _text_rows("3 ", f, "%d")).encode("ascii")
    if ext == "ply":
        header = (
            f"ply\nformat binary_little_endian 1.0\ncomment written by otsil\n"
            f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
        )
        face_rows = np.zeros(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
        face_rows["n"] = 3
        face_rows["idx"] = f
        return header.encode("ascii") + v.astype("<f8").tobytes() + face_rows.tobytes()
    import trimesh

    tm = trimesh.Trimesh(v, f, process=False, validate=False)
    return tm.export(file_type=ext)


# --------------------------------------------------------------------------- masks


#: Share of an image's pixels that may be mid-grey (between a quarter and three quarters
#: of full scale) away from the outline before :func:`read_mask` warns: antialiased
#: edges and JPEG noise stay below it, photos and soft masks do not.
GREY_WARNING = 0.01


def _open_image(p: Path):
    from PIL import Image, ImageOps, UnidentifiedImageError

    from otsil.limits import MAX_SIDE, check_side

    if not p.exists():
        raise ValueError(f"mask file {p} does not exist; check the path")
    if not p.is_file():
        raise ValueError(f"{p} is not a file; give the path of a PNG, JPEG or TIFF mask")
    try:
        with warnings.catch_warnings():
            # the size is checked against otsil's own limit below, before decoding
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(p) as img:
                check_side(*img.size, f"mask {p}", f"save it at most {MAX_SIDE} pixels a side", 1)
                img.load()
                fmt = img.format
                img = ImageOps.exif_transpose(img)  # the orientation viewers show
                return img, fmt
    except Image.DecompressionBombError as err:  # not an OSError; Pillow's own, larger limit
        found = re.search(r"\((\d+) pixels\)", str(err))
        size = f"{int(found.group(1)):,} pixels" if found else "too many pixels"
        raise TooLargeError(
            f"mask {p} has {size}, far above the limit of {MAX_SIDE} pixels a side; save it "
            f"at most {MAX_SIDE} pixels a side"
        ) from None
    except UnidentifiedImageError:
        raise ValueError(f"{p} is not an image Pillow can read; give a PNG, JPEG or TIFF") from None
    except (OSError, SyntaxError, ValueError) as err:
        if isinstance(err, ValueError) and str(err).startswith("mask "):
            raise
        raise ValueError(f"could not read image {p} ({err}); is the file corrupt?") from err


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """Read a binary mask from an image: alpha if it carries one, else luminance.

    Supported: PNG, JPEG, TIFF (anything Pillow opens) in 1-bit, grey (L),
    grey + alpha (LA), RGB, RGBA and palette modes, at 8 or 16 bits per
    channel. A pixel is inside when its value is above half the range
    (``> 127.5`` at 8 bits, ``> 32767.5`` at 16 bits, set in 1-bit images).
    The value is the alpha channel when the image has one that is not
    opaque everywhere; otherwise (no alpha, or a fully opaque one, as many
    tools write) it is the luminance ``0.299 R + 0.587 G + 0.114 B``
    (ITU-R 601, as Pillow's grey conversion). So white or opaque means
    inside, matching what :func:`write_mask` writes. EXIF orientation is
    applied. 32-bit integer and floating-point images are refused.

    The image size is read from the header and checked against
    :data:`otsil.limits.MAX_SIDE` before the pixels are decoded (targets
    must also be at least :data:`otsil.limits.MIN_SIDE` a side, which
    :func:`otsil.morph` checks). A ``UserWarning`` says when more than
    :data:`GREY_WARNING` of the pixels are mid-grey (a quarter to three
    quarters of full scale) more than two pixels from the thresholded
    outline: a photo or a soft mask, whose threshold at half scale may not be
    the silhouette meant.

    Parameters
    ----------
    path : str or os.PathLike
        The image file.

    Returns
    -------
    numpy.ndarray of bool, shape (H, W)
        Row i, column j is pixel (i, j), top row first.

    Raises
    ------
    ValueError
        If the file is missing, not an image, corrupt, of an unsupported
        pixel type.
    TooLargeError
        (a ``ValueError``) If it is larger than 8192 pixels a side.

    Examples
    --------
    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp()) / "m.png"
    >>> write_mask(out, np.eye(3, dtype=bool))
    >>> int(read_mask(out).sum())
    3
    """
    p = Path(path)
    img, fmt = _open_image(p)
    mode = img.mode
    if mode == "1":
        return np.array(img, dtype=bool)
    if mode.startswith("I;16") or (mode == "I" and fmt == "PNG"):  # 16-bit grey
        value, full = np.asarray(img), 65535
    elif mode in ("I", "F") or mode.startswith(("I;32", "F;")):
        raise ValueError(
            f"{p} has 32-bit or floating-point pixels (mode {mode}); save the mask as 8- or "
            "16-bit grey"
        )
    else:
        value, full = _value_8bit(img)
    value = value.astype(np.int64 if full > 255 else np.int32)  # no uint8 overflow below
    mask = 2 * value > full
    _warn_if_grey(p, value, full, mask)
    return mask


def _value_8bit(img) -> tuple[np.ndarray, int]:
    """Alpha or luminance of an 8-bit image as integers, and their full scale."""
    if img.mode == "P":
        img = img.convert("RGBA" if "transparency" in img.info else "RGB")
    elif img.mode not in ("L", "LA", "RGB", "RGBA"):
        img = img.convert("RGBA" if "A" in img.getbands() else "RGB")
    a = np.asarray(img)
    if a.ndim == 2:
        return a, 255
    if img.mode in ("LA", "RGBA") and np.any(a[..., -1] < 255):
        return a[..., -1], 255
    if a.shape[-1] >= 3:
        # 1000 × (0.299 R + 0.587 G + 0.114 B) in integers: the same threshold, a quarter
        # of float64's memory on large images
        r, g, b = (a[..., k].astype(np.uint32) for k in range(3))
        return 299 * r + 587 * g + 114 * b, 255_000
    return a[..., 0], 255


def _warn_if_grey(p: Path, value: np.ndarray, full: int, mask: np.ndarray) -> None:
    grey = (4 * value > full) & (4 * value < 3 * full)
    if grey.mean() <= GREY_WARNING:
        return
    from scipy.ndimage import binary_dilation, binary_erosion

    edge = binary_dilation(mask) & ~binary_erosion(mask)
    near = binary_dilation(edge, iterations=2)  # antialiasing and JPEG ringing live here
    share = float((grey & ~near).mean())
    if share > GREY_WARNING:
        warnings.warn(
            f"{p}: {share:.1%} of its pixels are mid-grey (25-75% of full scale) away from the "
            f"outline, more than the {GREY_WARNING:.0%} a binary mask has: is it a photo or a "
            "soft mask? It is thresholded at half scale; save a black-and-white mask to be sure",
            UserWarning,
            stacklevel=3,
        )


def write_mask(path: str | os.PathLike, mask: np.ndarray, overwrite: bool = False) -> None:
    """Write a boolean mask atomically as an 8-bit grey PNG (inside 255, outside 0).

    Parameters
    ----------
    path : str or os.PathLike
        Destination; must end in ``.png`` (masks must be stored losslessly).
    mask : numpy.ndarray of bool, shape (H, W)
        The mask; row 0 is the top row of the picture.
    overwrite : bool, default False
        Replace an existing file.

    Raises
    ------
    ValueError
        On a wrong extension or shape, an empty mask, or an existing file
        without ``overwrite=True``.
    TypeError
        If ``mask`` is not boolean.
    """
    from PIL import Image

    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ValueError(f"{p}: masks are written as PNG; give a file name ending in .png")
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise TypeError(f"mask must be a boolean array, got dtype {m.dtype}; pass e.g. mask > 0")
    if m.ndim != 2 or 0 in m.shape:
        raise ValueError(f"mask must be a non-empty 2D (H, W) array, got shape {m.shape}")
    img = Image.fromarray(np.where(m, 255, 0).astype(np.uint8))  # 2D uint8: mode L
    with atomic_path(p, overwrite=overwrite) as tmp:
        img.save(tmp, format="PNG")
