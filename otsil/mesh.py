"""Triangle meshes: the validated container and the geometry helpers the loop needs."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # scipy.sparse is imported where used, so the CLI starts without it
    import scipy.sparse as sp

__all__ = [
    "Mesh",
    "normalize",
    "subdivide",
    "decimate",
    "face_normals",
    "face_areas",
    "vertex_face_adjacency",
    "vertex_adjacency",
    "edges",
]


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: vertex positions and faces, validated on construction.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Finite vertex positions; stored as read-only float64.
    faces : array_like, shape (F, 3)
        Vertex indices of each triangle, in ``[0, V)``; stored as read-only int64.
        At least one face is required.
    path : pathlib.Path, optional
        The file the mesh was read from, if any. :func:`otsil.save_mesh` refuses
        to overwrite it unless asked.

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite coordinate, a face index out of range or
        an empty face list.
    TypeError
        If faces are not integers.

    Notes
    -----
    ``vertices`` and ``faces`` are read-only views of the mesh's own buffers:
    numpy refuses writes through them, but a library that takes the raw buffer
    pointer (VTK through pyvista's ``PolyData.from_regular_faces``, for one)
    ignores the flag and would change the mesh in place. Give such libraries
    :meth:`to_arrays` or :meth:`to_trimesh`, which copy. Construction copies
    too, so a mesh never shares memory with the arrays it was built from.

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> m.n_vertices, m.n_faces
    (3, 1)
    """

    vertices: np.ndarray
    faces: np.ndarray
    path: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices)
        f = np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
        if not np.issubdtype(v.dtype, np.number) or np.iscomplexobj(v):
            raise TypeError(f"vertices must be real numbers, got dtype {v.dtype}")
        v = v.astype(np.float64)
        if not np.all(np.isfinite(v)):
            bad = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
            raise ValueError(
                f"{bad.size} vertices have NaN or infinite coordinates (first: vertex {bad[0]}); "
                "clean the mesh before use"
            )
        if f.size == 0:
            raise ValueError("mesh has no faces; a silhouette needs at least one triangle")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (F, 3) (triangles only), got {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            if np.issubdtype(f.dtype, np.floating) and np.all(f == np.round(f)):
                f = f.astype(np.int64)
            else:
                raise TypeError(f"faces must hold integer vertex indices, got dtype {f.dtype}")
        f = f.astype(np.int64)
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(
                f"face indices must lie in [0, {len(v)}) for {len(v)} vertices, "
                f"found range [{f.min()}, {f.max()}]"
            )
        object.__setattr__(self, "vertices", _readonly(v))
        object.__setattr__(self, "faces", _readonly(f))
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        """Number of triangles F."""
        return len(self.faces)

    @classmethod
    def coerce(cls, obj: Any) -> Mesh:
        """A mesh from another library's object, or from a ``(vertices, faces)`` pair.

        Accepted: a :class:`Mesh` (returned as it is); anything with
        ``.vertices`` and ``.faces`` arrays (``trimesh.Trimesh``, Open3D's
        ``TriangleMesh`` after ``np.asarray`` of each, a namedtuple…); anything
        with ``.points`` and ``.regular_faces`` (a triangulated
        ``pyvista.PolyData``); a pair ``(V, F)`` of array-likes. The arrays are
        copied and validated as by the constructor. File paths and registry
        names are :func:`otsil.data.resolve_mesh`'s business.

        Parameters
        ----------
        obj : Mesh, mesh-like object or (V, F) pair

        Returns
        -------
        Mesh

        Raises
        ------
        TypeError
            For any other object (a ``trimesh.Scene`` included: it holds
            several meshes; pass ``scene.to_geometry()``).
        ValueError
            If the arrays do not make a valid mesh.

        Examples
        --------
        >>> Mesh.coerce(([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])).n_faces
        1
        """
        if isinstance(obj, Mesh):
            return obj
        if hasattr(obj, "vertices") and hasattr(obj, "faces"):
            return cls(np.asarray(obj.vertices), np.asarray(obj.faces))
        if hasattr(obj, "points") and hasattr(obj, "regular_faces"):
            return cls(np.asarray(obj.points), np.asarray(obj.regular_faces))
        if hasattr(obj, "geometry") and hasattr(obj, "graph"):
            raise TypeError(
                "a trimesh.Scene holds several meshes; pass one mesh, "
                "e.g. scene.to_geometry() (all of them merged)"
            )
        if isinstance(obj, tuple | list) and len(obj) == 2:
            return cls(obj[0], obj[1])
        raise TypeError(
            f"cannot make a mesh from a {type(obj).__name__}; give an otsil.Mesh, a "
            "trimesh.Trimesh (or anything with .vertices and .faces), a (vertices, faces) "
            "pair, a mesh file path or a registry name"
        )

    @classmethod
    def from_trimesh(cls, tm: Any) -> Mesh:
        """The mesh of a ``trimesh.Trimesh`` (copied; trimesh's own processing is kept).

        Equivalent to :meth:`coerce` for a Trimesh; named for discoverability.
        """
        return cls.coerce(tm)

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` with copies of the vertices and faces (``process=False``).

        trimesh is imported here, not when otsil is: it is a dependency, but
        not a cheap import.
        """
        import trimesh

        vertices, faces = self.to_arrays()
        return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Writable copies ``(vertices, faces)``, float64 (V, 3) and int64 (F, 3).

        What to hand another library: writing into them leaves the mesh as it is.

        Examples
        --------
        >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        >>> v, f = m.to_arrays()
        >>> v[0, 0] = 5.0
        >>> float(m.vertices[0, 0])
        0.0
        """
        return self.vertices.copy(), self.faces.copy()

    def with_vertices(self, vertices: np.ndarray) -> Mesh:
        """Same connectivity, new positions (the result has no source path)."""
        return Mesh(vertices, self.faces)

    def __repr__(self) -> str:
        src = f", path={str(self.path)!r}" if self.path else ""
        return f"Mesh(n_vertices={self.n_vertices}, n_faces={self.n_faces}{src})"


def face_normals(vertices: np.ndarray, faces: np.ndarray, unit: bool = True) -> np.ndarray:
    """Per-face normals (right-hand rule on the face's vertex order), shape (F, 3).

    With ``unit=False`` the normals' lengths are twice the face areas.
    """
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    n = np.cross(b - a, c - a)
    if unit:
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return n


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each face, shape (F,)."""
    return 0.5 * np.linalg.norm(face_normals(vertices, faces, unit=False), axis=1)


def edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(E, 2)`` with ``e[:, 0] < e[:, 1]``, sorted."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    n = int(f.max()) + 1
    key = np.unique(e[:, 0] * n + e[:, 1])  # one integer per edge: far faster than unique rows
    return np.column_stack([key // n, key % n])


def vertex_face_adjacency(faces: np.ndarray, n_vertices: int | None = None) -> sp.csr_matrix:
    """Sparse (V, F) incidence: entry (v, f) is 1 when vertex v is a corner of face f."""
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    n_vertices = int(f.max()) + 1 if n_vertices is None else n_vertices
    rows = f.ravel()
    cols = np.repeat(np.arange(len(f)), 3)
    adj = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vertices, len(f)))
    adj.data[:] = 1.0  # a degenerate face listing a vertex twice still counts once
    return adj


def vertex_adjacency(faces: np.ndarray, n_vertices: int | None = None) -> sp.csr_matrix:
    """Sparse symmetric (V, V) 0/1 matrix with a 1 for every mesh edge."""
    import scipy.sparse as sp

    e = edges(faces)
    n_vertices = int(np.max(faces)) + 1 if n_vertices is None else n_vertices
    e = e[e[:, 0] != e[:, 1]]
    data = np.ones(2 * len(e))
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    return sp.csr_matrix((data, (rows, cols)), shape=(n_vertices, n_vertices))


def normalize(mesh: Mesh) -> Mesh:
    """Centre the bounding box at the origin and scale to a unit bounding sphere.

    The bounding sphere here is the sphere about the box centre through the
    farthest vertex, so every vertex ends within distance 1 of the origin and
    at least one lies at distance 1.

    Examples
    --------
    >>> m = normalize(Mesh([[0, 0, 0], [4, 0, 0], [0, 2, 0]], [[0, 1, 2]]))
    >>> round(float(np.linalg.norm(m.vertices, axis=1).max()), 12)
    1.0
    """
    v = mesh.vertices
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    radius = np.linalg.norm(v - centre, axis=1).max()
    if radius == 0:
        raise ValueError("cannot normalize a mesh whose vertices all coincide")
    return mesh.with_vertices((v - centre) / radius)


def subdivide(mesh: Mesh) -> Mesh:
    """One level of 1-to-4 midpoint tessellation (positions unchanged, no smoothing).

    Each edge gains its midpoint (shared by the two faces of an interior edge,
    so a watertight mesh stays watertight) and each face splits into four.
    """
    f = mesh.faces
    v = mesh.vertices
    half = np.concatenate([f[:, [1, 2]], f[:, [2, 0]], f[:, [0, 1]]])  # opposite corners 0, 1, 2
    key = np.sort(half, axis=1)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    mid = len(v) + inverse.reshape(3, -1).T  # (F, 3): midpoint opposite each corner
    new_v = np.concatenate([v, 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])])
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ma, mb, mc = mid[:, 0], mid[:, 1], mid[:, 2]  # ma on edge bc, mb on ca, mc on ab
    new_f = np.concatenate(
        [
            np.stack([a, mc, mb], 1),
            np.stack([mc, b, ma], 1),
            np.stack([mb, ma, c], 1),
            np.stack([ma, mb, mc], 1),
        ]
    )
    return Mesh(new_v, new_f)


def decimate(mesh: Mesh, max_faces: int) -> Mesh:
    """Reduce to at most ``max_faces`` faces by libigl's edge collapse.

    Returns the mesh unchanged when it already fits the budget.
    """
    import igl

    if max_faces < 4:
        raise ValueError(f"max_faces must be at least 4, got {max_faces}")
    if mesh.n_faces <= max_faces:
        return mesh
    v = np.asfortranarray(mesh.vertices, dtype=np.float64)
    f = np.asfortranarray(mesh.faces, dtype=np.int32)
    v2, f2 = igl.decimate(v, f, int(max_faces))[:2]
    if len(f2) == 0:
        raise ValueError("libigl could not decimate this mesh; it needs a manifold mesh")
    used = np.unique(f2)
    remap = np.full(len(v2), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Mesh(np.asarray(v2)[used], remap[np.asarray(f2)])
