"""The plan-fixed gradient ∇_x W_p^p and the barycentric targets (paper Eq. 7, 10).

Every solver returns ``gradient[i]``, the derivative of the transport cost
``Σ_ij P_ij |x_i − y_j|^p`` with respect to the source position ``x_i`` with
the plan held fixed (envelope theorem):

- p = 2: ``2 (a_i x_i − Σ_j P_ij y_j)``  (:func:`gradient_p2`);
- p = 1: ``Σ_j P_ij (x_i − y_j) / |x_i − y_j|``, terms with ``x_i = y_j``
  vanish  (:func:`gradient_p1`, from the unit weights ``P_ij / |x_i − y_j|``);

and the barycentric target ``ŷ_i = Σ_j P_ij y_j / Σ_j P_ij`` (:func:`barycenter`).
Each solver gathers the row sums it needs in its own layout (dense blocks,
sparse CSR, node pairs) and applies these formulas.

**Non-unique plans.** Between pixel grids the optimal plan is generally not
unique (and for p = 1 massively so whenever the shapes overlap). The cost
W_p^p is then a non-smooth function of the source positions and the returned
gradient is the one of *the plan the solver found*: an element of the
sub-/superdifferential, not "the" gradient. Quantities that do not depend on
the chosen plan are the cost, and for p = 2 the gradient field once smoothed
at the scale of the grid (or the entropic gradient, whose plan is unique).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = [
    "barycenter",
    "cost_matrix",
    "gradient_p1",
    "gradient_p2",
    "plan_gradient",
    "unit_weights",
]


def cost_matrix(x: np.ndarray, y: np.ndarray, p: int) -> np.ndarray:
    """Dense ``|x_i − y_j|^p``.

    cdist forms differences (exact zero for coincident points), unlike the
    ``|x|² + |y|² − 2 x·y`` expansion of ``ot.dist``, which leaves tiny
    non-zero distances there.
    """
    from scipy.spatial.distance import cdist  # on first use: the multiscale path needs none

    return cdist(x, y, "sqeuclidean" if p == 2 else "euclidean")


def barycenter(x: np.ndarray, mass: np.ndarray, py: np.ndarray) -> np.ndarray:
    """``ŷ_i = py_i / mass_i`` with ``py_i = Σ_j P_ij y_j`` (``x_i`` where the row is empty)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mass[:, None] > 0, py / mass[:, None], x)


def gradient_p2(x: np.ndarray, mass: np.ndarray, py: np.ndarray) -> np.ndarray:
    """p = 2: ``2 (mass_i x_i − py_i)``, ``mass_i = Σ_j P_ij``, ``py_i = Σ_j P_ij y_j``."""
    return 2.0 * (mass[:, None] * x - py)


def unit_weights(w: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """``w / dist``, 0 where ``dist = 0`` (the p = 1 convention for coincident points)."""
    return np.divide(w, dist, out=np.zeros_like(dist), where=dist > 0)


def gradient_p1(x: np.ndarray, wsum: np.ndarray, wy: np.ndarray) -> np.ndarray:
    """p = 1: ``wsum_i x_i − wy_i`` with ``W_ij = P_ij / |x_i − y_j|`` (:func:`unit_weights`),
    ``wsum_i = Σ_j W_ij`` and ``wy_i = Σ_j W_ij y_j``."""
    return wsum[:, None] * x - wy


def plan_gradient(x, y, plan, p: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Cost, gradient and barycentric targets from a plan (dense or sparse).

    Parameters
    ----------
    x : ndarray, shape (N, 2)
        Source positions.
    y : ndarray, shape (M, 2)
        Target positions.
    plan : ndarray or scipy.sparse matrix, shape (N, M)
        Transport plan; its row sums are taken as the source masses.
    p : {1, 2}
        Cost exponent.

    Returns
    -------
    gradient : ndarray, shape (N, 2)
        ∂/∂x_i of ``Σ P_ij |x_i − y_j|^p`` with P fixed (module docstring).
    barycenter : ndarray, shape (N, 2)
        ``Σ_j P_ij y_j / Σ_j P_ij`` (``x_i`` for empty rows).
    cost : float
        ``Σ P_ij |x_i − y_j|^p``.

    Examples
    --------
    >>> import numpy as np
    >>> g, bary, c = plan_gradient(np.zeros((1, 2)), np.array([[3.0, 4.0]]), np.ones((1, 1)), 2)
    >>> g.tolist(), bary.tolist(), c
    ([[-6.0, -8.0]], [[3.0, 4.0]], 25.0)
    """
    if p not in (1, 2):
        raise ValueError(f"p must be 1 or 2, got {p}")
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if sp.issparse(plan):
        mass, py, cost, grad = _sparse_moments(x, y, sp.coo_matrix(plan), p)
    else:
        mass, py, cost, grad = _dense_moments(x, y, np.asarray(plan, dtype=np.float64), p)
    if p == 2:
        grad = gradient_p2(x, mass, py)
    return grad, barycenter(x, mass, py), cost


def _sparse_moments(x, y, coo, p):
    """Row masses, ``P y``, cost and (p = 1) gradient of a COO plan."""
    n = len(x)
    i, j, w = coo.row, coo.col, coo.data
    mass = np.bincount(i, weights=w, minlength=n)
    py = np.column_stack([np.bincount(i, weights=w * y[j, k], minlength=n) for k in range(2)])
    d = x[i] - y[j]
    r2 = np.einsum("ij,ij->i", d, d)
    if p == 2:
        return mass, py, float(np.sum(w * r2)), None
    r = np.sqrt(r2)
    unit = unit_weights(w, r)
    wsum = np.bincount(i, weights=unit, minlength=n)
    wy = np.column_stack([np.bincount(i, weights=unit * y[j, k], minlength=n) for k in range(2)])
    return mass, py, float(np.sum(w * r)), gradient_p1(x, wsum, wy)


def _dense_moments(x, y, P, p):
    """As :func:`_sparse_moments` for a dense plan, in row blocks that bound the temporaries."""
    n = len(x)
    mass, py = P.sum(axis=1), P @ y
    cost, grad = 0.0, (None if p == 2 else np.zeros_like(x))
    step = max(1, 2**21 // max(1, len(y)))
    for s in range(0, n, step):
        Pb, xb = P[s : s + step], x[s : s + step]
        r = cost_matrix(xb, y, p)
        cost += float(np.sum(Pb * r))
        if p == 1:
            W = unit_weights(Pb, r)
            grad[s : s + step] = gradient_p1(xb, W.sum(axis=1), W @ y)
    return mass, py, cost, grad
