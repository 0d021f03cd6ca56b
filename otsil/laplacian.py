"""Mesh Laplacians (libigl style): sparse, symmetric, positive semi-definite.

Both operators here follow the sign convention of the Large Steps reference
implementation (Nicolet et al. 2021): ``L`` is positive semi-definite, its rows
sum to zero, and ``x.T @ L @ x`` is a (weighted) sum of squared edge
differences. libigl's own ``igl.cotmatrix`` is the *negative* semi-definite
stiffness matrix with half-cotangent weights; :func:`cotangent_laplacian`
returns ``-2 * igl.cotmatrix`` so that a λ tuned for one Laplacian transfers to
the reference implementation's option of the same name.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np

from otsil.mesh import vertex_adjacency

if TYPE_CHECKING:  # scipy.sparse is imported where used, so the CLI starts without it
    import scipy.sparse as sp

__all__ = [
    "LAPLACIANS",
    "cotangent_laplacian",
    "degenerate_faces",
    "dirichlet_energy",
    "laplacian",
    "uniform_laplacian",
]

LAPLACIANS = ("uniform", "cotangent")

#: A face whose doubled area is at most this times its longest squared edge is degenerate.
DEGENERATE_RTOL = 1e-12


def uniform_laplacian(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """Combinatorial graph Laplacian ``D - A`` of the mesh's edge graph.

    ``A`` has a 1 for every (undirected) mesh edge, ``D`` the vertex degrees on
    its diagonal; there is no mass matrix. This is the default Laplacian of the
    Large Steps reference implementation. A vertex no face refers to has an
    all-zero row; an edge shared by several faces counts once.

    Parameters
    ----------
    faces : array_like, shape (F, 3)
        Triangle vertex indices in ``[0, n_vertices)``.
    n_vertices : int
        Number of vertices V (may exceed the largest index in ``faces``).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (V, V)
        Symmetric positive semi-definite, float64, rows summing to zero.

    Examples
    --------
    >>> L = uniform_laplacian(np.array([[0, 1, 2]]), 4)
    >>> L.toarray()[0].tolist(), L.toarray()[3].tolist()
    ([2.0, -1.0, -1.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    """
    import scipy.sparse as sp

    f = _check_faces(faces, n_vertices)
    adj = vertex_adjacency(f, n_vertices)
    degree = np.asarray(adj.sum(axis=1)).ravel()
    return (sp.diags(degree) - adj).tocsr()


def degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mask of faces whose cotangent weights are undefined or numerically meaningless.

    A face is degenerate when it repeats a vertex index or its doubled area is
    at most ``DEGENERATE_RTOL`` (1e-12) times its longest squared edge
    (collinear or coincident corners). The test is scale-invariant.

    Returns
    -------
    numpy.ndarray of bool, shape (F,)
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    double_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest2 = np.max(
        np.stack([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)]), axis=0
    )
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    return repeated | (double_area <= DEGENERATE_RTOL * longest2)


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Positive semi-definite cotangent Laplacian ``-2 * igl.cotmatrix(V, F)``.

    Off the diagonal, ``L[i, j] = -(cot α_ij + cot β_ij)`` with α, β the angles
    opposite edge ij; the diagonal makes every row sum to zero. Then
    ``x.T @ L @ x = 2 ∫ |∇x|²`` for the piecewise-linear function x.

    Degenerate faces (see :func:`degenerate_faces`) are dropped before calling
    libigl: their cotangents are infinite or NaN and would poison every
    solve. A vertex left without faces gets an all-zero row.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3)

    Returns
    -------
    scipy.sparse.csr_matrix, shape (V, V)
        Symmetric positive semi-definite, float64.

    Examples
    --------
    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> L = cotangent_laplacian(v, np.array([[0, 1, 2]]))
    >>> np.round(L.toarray()[0], 6).tolist()  # cot 45° on edges 01 and 02
    [2.0, -1.0, -1.0]
    """
    import igl
    import scipy.sparse as sp

    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices contain NaN or infinite coordinates; clean the mesh first")
    f = _check_faces(faces, len(v))
    f = f[~degenerate_faces(v, f)]
    n = len(v)
    if len(f) == 0:
        return sp.csr_matrix((n, n))
    # libigl's nanobind bindings want float64 and int64, C-contiguous.
    cot = igl.cotmatrix(np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int64))
    lap = (-2.0 * sp.csr_matrix(cot)).tocsr()
    if lap.shape != (n, n):  # libigl sizes by V, but guard against a binding change
        lap.resize((n, n))
    if not np.all(np.isfinite(lap.data)):
        raise ValueError("cotangent weights are not finite even after dropping degenerate faces")
    lap = 0.5 * (lap + lap.T)  # exact symmetry, so M is symmetric to the last bit
    return lap.tocsr()


def laplacian(
    vertices: np.ndarray,
    faces: np.ndarray,
    kind: Literal["uniform", "cotangent"] = "uniform",
) -> sp.csr_matrix:
    """Dispatch to :func:`uniform_laplacian` or :func:`cotangent_laplacian` by name."""
    if kind == "uniform":
        return uniform_laplacian(faces, len(vertices))
    if kind == "cotangent":
        return cotangent_laplacian(vertices, faces)
    raise ValueError(f"unknown laplacian {kind!r}; choose one of {', '.join(LAPLACIANS)}")


def dirichlet_energy(
    vertices: np.ndarray,
    faces: np.ndarray,
    laplacian: Literal["uniform", "cotangent"] = "uniform",
    reference: np.ndarray | None = None,
) -> float:
    """Dirichlet energy of the vertex positions, summed over x, y and z.

    - ``"uniform"``: ``½ Σ_edges |x_i − x_j|²  =  ½ tr(Xᵀ L X)``.
    - ``"cotangent"``: the textbook ``½ ∫ |∇x|² dA = ¼ tr(Xᵀ L X)`` with
      ``L = −2·igl.cotmatrix``. For the embedding itself this equals the
      surface area (per triangle, the coordinate gradients sum to the
      tangent-plane projector, of trace 2).

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        The function whose energy is measured (usually positions).
    faces : array_like, shape (F, 3)
    laplacian : {"uniform", "cotangent"}
    reference : array_like, shape (V, 3), optional
        Positions defining the cotangent weights; defaults to ``vertices``.
        Ignored for ``"uniform"``.

    Examples
    --------
    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> round(dirichlet_energy(v, np.array([[0, 1, 2]]), "cotangent"), 12)
    0.5
    """
    x = np.asarray(vertices, dtype=np.float64)
    if laplacian == "uniform":
        lap, scale = uniform_laplacian(faces, len(x)), 0.5
    elif laplacian == "cotangent":
        ref = x if reference is None else np.asarray(reference, dtype=np.float64)
        lap, scale = cotangent_laplacian(ref, faces), 0.25
    else:
        raise ValueError(f"unknown laplacian {laplacian!r}; choose one of {', '.join(LAPLACIANS)}")
    return float(scale * np.sum(x * (lap @ x)))


def _check_faces(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3) (triangles only), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise TypeError(f"faces must hold integer vertex indices, got dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError(
            f"face indices must lie in [0, {n_vertices}), found range [{f.min()}, {f.max()}]"
        )
    return f
