"""Velocity integrators: turn per-vertex velocities into new vertex positions (paper §3.3).

Sign convention, once for the whole module: ``velocity`` is the *descent
direction*, i.e. **minus** the gradient of the loss with respect to the vertex
positions. ``GradientDescent`` with ``lr = 1`` moves every vertex by exactly
its velocity; Adam and Large Steps feed ``g = −velocity`` to their textbook
updates.

Every integrator is built from the start positions ``(V, 3)`` and the faces
``(F, 3)`` (or from an :class:`otsil.Mesh` with ``from_mesh``), keeps all its
state (positions, moments, step count, factorisation) in the object, and
``step(velocity)`` returns the new positions. Use :func:`make_integrator` to
pick one by name from :data:`INTEGRATORS`. Step sizes and moment rates
(``lr``, ``betas``, ``eps``) are plain attributes and may be changed between
steps (a schedule); what M is built from (``lambda_``, ``alpha``,
``laplacian``) is read-only.

Large Steps (Nicolet, Jacobson and Jakob 2021, "Large Steps in Inverse
Rendering of Geometry") optimises the differential coordinates ``u = M x`` with
``M = I + λL`` (or ``(1 − α)I + αL``), where L is a positive semi-definite mesh
Laplacian (:mod:`otsil.laplacian`). The gradient with respect to u is
``M⁻¹ g``; u takes a *uniform Adam* step; then ``x = M⁻¹ u``. M is factored once
in float64 and reused by every step.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from otsil.laplacian import LAPLACIANS
from otsil.laplacian import laplacian as build_laplacian
from otsil.mesh import Mesh

__all__ = [
    "INTEGRATORS",
    "Adam",
    "GradientDescent",
    "Integrator",
    "LargeSteps",
    "factor_spd",
    "large_steps_matrix",
    "make_integrator",
]


class Integrator(ABC):
    """Base class: holds the positions and connectivity, validates velocities.

    Subclasses implement :meth:`_update`, which receives a validated float64
    velocity ``(V, 3)`` and returns the new positions.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Start positions (copied; validated like :class:`otsil.Mesh`).
    faces : array_like, shape (F, 3)
        Triangles; the connectivity stays fixed for the integrator's life
        (call :meth:`reset` or build a new integrator after remeshing).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self._set_mesh(vertices, faces)

    def _set_mesh(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        mesh = Mesh(vertices, faces)
        self._faces = mesh.faces
        self._x = np.array(mesh.vertices, dtype=np.float64)
        self.n_steps = 0

    @classmethod
    def from_mesh(cls, mesh: Mesh, **params: Any) -> Integrator:
        """Build from an :class:`otsil.Mesh` (same as ``cls(mesh.vertices, mesh.faces, ...)``)."""
        if not isinstance(mesh, Mesh):
            raise TypeError(f"from_mesh wants an otsil.Mesh, got {type(mesh).__name__}")
        return cls(mesh.vertices, mesh.faces, **params)

    @property
    def positions(self) -> np.ndarray:
        """Current vertex positions, shape (V, 3) (a copy)."""
        return self._x.copy()

    @property
    def faces(self) -> np.ndarray:
        """The connectivity the integrator was built for (read-only)."""
        return self._faces

    @property
    def n_vertices(self) -> int:
        return len(self._x)

    def step(self, velocity: np.ndarray) -> np.ndarray:
        """Advance one step along ``velocity`` (the descent direction, −gradient).

        Parameters
        ----------
        velocity : array_like, shape (V, 3)
            Finite per-vertex velocities.

        Returns
        -------
        numpy.ndarray, shape (V, 3)
            The new vertex positions (a copy; also in :attr:`positions`).

        Raises
        ------
        ValueError
            If ``velocity`` has the wrong shape or holds NaN or infinity.
        """
        v = self._check_velocity(velocity)
        self._x = self._update(v)
        self.n_steps += 1
        return self._x.copy()

    def reset(self, vertices: np.ndarray, faces: np.ndarray | None = None, carry=None) -> None:
        """Restart from new positions (and optionally new faces), clearing all optimiser state.

        The hyper-parameters are kept. Work that depends only on the
        connectivity (Large Steps' factorisation) is redone only when it changed.

        ``carry``, a callable taking a per-vertex array of the old mesh (V_old, 3)
        to one of the new vertices (for instance
        ``lambda a: otsil.remesh.transfer(a, old_mesh, new_mesh)``), carries the
        moments and the step count over instead of clearing them: after a
        remesh the optimiser goes on at the step size it had reached, where a
        cleared Adam-type optimiser takes its largest step.
        """
        old_faces, old_n = self._faces, self.n_vertices
        moments = {k: getattr(self, k) for k in self._moment_names} if carry else {}
        steps = self.n_steps
        self._set_mesh(vertices, old_faces if faces is None else faces)
        changed = self.n_vertices != old_n or not np.array_equal(self._faces, old_faces)
        self._reset_state(changed)
        if carry:
            for name, value in moments.items():
                moved = np.asarray(carry(value), dtype=np.float64)
                if moved.shape != self._x.shape:
                    raise ValueError(
                        f"carry returned shape {moved.shape} for {name}, expected {self._x.shape}"
                    )
                setattr(self, name, moved)
            self.n_steps = steps

    #: Attributes holding per-vertex optimiser state, carried by :meth:`reset`.
    _moment_names: tuple[str, ...] = ()

    @abstractmethod
    def _reset_state(self, connectivity_changed: bool) -> None:
        """Clear the optimiser state for the current ``self._x`` and ``self._faces``."""

    @abstractmethod
    def _update(self, velocity: np.ndarray) -> np.ndarray:
        """New positions from the validated float64 velocity (the step count is not yet bumped)."""

    @abstractmethod
    def _params(self) -> dict[str, Any]:
        """The hyper-parameters, as constructor keywords (for repr)."""

    def _check_velocity(self, velocity: np.ndarray) -> np.ndarray:
        v = np.asarray(velocity)
        if v.shape != self._x.shape:
            raise ValueError(
                f"velocity must have shape {self._x.shape} (one 3-vector per vertex), got {v.shape}"
            )
        if not np.issubdtype(v.dtype, np.number) or np.iscomplexobj(v):
            raise ValueError(f"velocity must hold real numbers, got dtype {v.dtype}")
        v = v.astype(np.float64)
        finite = np.isfinite(v).all(axis=1)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            kind = "NaN" if np.isnan(v[bad]).any() else "infinite"
            raise ValueError(
                f"velocity has {kind} entries at {bad.size} vertices (first: vertex {bad[0]}); "
                "check the velocity estimate"
            )
        return v

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self._params().items())
        return f"{type(self).__name__}(n_vertices={self.n_vertices}, {params})"


class GradientDescent(Integrator):
    """Explicit Euler / plain gradient descent: ``x ← x + lr · velocity``.

    Parameters
    ----------
    vertices, faces : see :class:`Integrator`
    lr : float
        Step length (positive). With ``lr = 1`` each vertex moves by its velocity.
        Default 0.3, chosen by ``benchmarks/sweep_integrators.py`` (centroids
        and vertices, whose velocities are displacements to the barycentric
        targets; lr = 1 overshoots and stalls lower on Armadillo → Suzanne).
        The pixel strategy's velocities are unit directions (at most 1 px), so
        it needs a larger lr.

    Examples
    --------
    >>> gd = GradientDescent([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], lr=0.5)
    >>> gd.step(np.ones((3, 3)))[0].tolist()
    [0.5, 0.5, 0.5]
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, lr: float = 0.3) -> None:
        super().__init__(vertices, faces)
        self.lr = _positive("lr", lr)

    def _reset_state(self, connectivity_changed: bool) -> None:
        pass

    def _params(self) -> dict[str, Any]:
        return {"lr": self.lr}

    def _update(self, velocity: np.ndarray) -> np.ndarray:
        return self._x + self.lr * velocity


class Adam(Integrator):
    """Per-coordinate Adam with bias correction (Kingma and Ba 2015, Algorithm 1).

    With ``g = −velocity``: ``m ← β₁m + (1−β₁)g``, ``v ← β₂v + (1−β₂)g²``,
    ``x ← x − lr · m̂ / (√v̂ + ε)`` with ``m̂ = m/(1−β₁ᵗ)``, ``v̂ = v/(1−β₂ᵗ)``.
    Each coordinate moves by about ``lr`` per step whatever the velocity's size.

    Parameters
    ----------
    vertices, faces : see :class:`Integrator`
    lr : float
        Step size α (positive), in the units of the positions. Default 1e-2,
        confirmed by ``benchmarks/sweep_integrators.py`` (3e-3 is slow, 3e-2
        roughens the mesh: 20–40 × the start's Dirichlet energy).
    betas : (float, float)
        Moment decay rates (β₁, β₂), each in [0, 1).
    eps : float
        ε added to √v̂ (positive).

    Examples
    --------
    >>> adam = Adam([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], lr=0.1)
    >>> np.round(adam.step(np.full((3, 3), 7.0))[1], 6).tolist()  # first step: lr·sign
    [1.1, 0.1, 0.1]
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        lr: float = 1e-2,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__(vertices, faces)
        self.lr = _positive("lr", lr)
        self.betas = _betas(betas)
        self.eps = _positive("eps", eps)
        self._reset_state(True)

    _moment_names = ("_m1", "_m2")

    def _reset_state(self, connectivity_changed: bool) -> None:
        self._m1 = np.zeros_like(self._x)
        self._m2 = np.zeros_like(self._x)

    def _params(self) -> dict[str, Any]:
        return {"lr": self.lr, "betas": self.betas, "eps": self.eps}

    def _update(self, velocity: np.ndarray) -> np.ndarray:
        b1, b2 = self.betas
        t = self.n_steps + 1
        g = -velocity
        self._m1 = b1 * self._m1 + (1.0 - b1) * g
        self._m2 = b2 * self._m2 + (1.0 - b2) * g * g
        m_hat = self._m1 / (1.0 - b1**t)
        v_hat = self._m2 / (1.0 - b2**t)
        return self._x - self.lr * m_hat / (np.sqrt(v_hat) + self.eps)


def large_steps_matrix(
    vertices: np.ndarray,
    faces: np.ndarray,
    lambda_: float | None = None,
    alpha: float | None = None,
    laplacian: Literal["uniform", "cotangent"] = "uniform",
) -> sp.csc_matrix:
    """The Large Steps system matrix ``M = I + λL`` or ``M = (1 − α)I + αL``.

    Nicolet et al. 2021, Eq. 6 (λ form) and §5's α form. With L positive
    semi-definite (:mod:`otsil.laplacian`), M is symmetric positive definite for
    λ ≥ 0 or α ∈ [0, 1), also on open meshes, several components and unused
    vertices (whose rows are those of the identity, scaled by 1 − α).

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Positions; they matter only for the cotangent Laplacian.
    faces : array_like, shape (F, 3)
    lambda_ : float, optional
        Smoothing weight λ ≥ 0. Default 19 (the reference implementation's)
        when ``alpha`` is not given either; see :class:`LargeSteps` for why.
    alpha : float, optional
        Weight α ∈ [0, 1) of the α form; exclusive with ``lambda_``.
    laplacian : {"uniform", "cotangent"}
        The combinatorial graph Laplacian or ``−2·igl.cotmatrix``.

    Returns
    -------
    scipy.sparse.csc_matrix, shape (V, V), float64

    Examples
    --------
    >>> M = large_steps_matrix(np.eye(3), np.array([[0, 1, 2]]), lambda_=1.0)
    >>> M.toarray()[0].tolist()
    [3.0, -1.0, -1.0]
    """
    a, b = _weights(lambda_, alpha)
    lap = build_laplacian(np.asarray(vertices, dtype=np.float64), faces, laplacian)
    n = lap.shape[0]
    return (a * sp.identity(n, format="csc") + b * lap).tocsc()


class LargeSteps(Integrator):
    """Large Steps optimiser (Nicolet, Jacobson and Jakob 2021): uniform Adam on u = M x.

    Each step, with ``g = −velocity`` (the gradient with respect to x):

    1. ``g_u = M⁻¹ g`` (M is symmetric, so this is the gradient w.r.t. u);
    2. uniform Adam on u: ``m ← β₁m + (1−β₁)g_u``, ``v ← β₂v + (1−β₂)g_u²``,
       ``u ← u − lr · m̂ / (ε + max √v̂)`` with the bias-corrected m̂, v̂ and the
       maximum taken over the whole (V, 3) array, so the step keeps the
       momentum's direction and only its overall size is normalised (on the
       first step the largest |Δu| is ``lr``, up to ε);
    3. ``x = M⁻¹ u``.

    M is built from the *start* positions and faces and factored once, in
    float64, by SuperLU in symmetric mode (minimum-degree ordering of M + Mᵀ,
    diagonal pivots: M is SPD); every step reuses the factor for its two
    solves. The cotangent M is therefore frozen at the start geometry, as in the
    reference. :meth:`reset` refactors only when the faces change (or, for the
    cotangent Laplacian, because the positions change); constructing a new
    integrator is equivalent.

    Parameters
    ----------
    vertices, faces : see :class:`Integrator`
    lambda_ : float, optional
        λ ≥ 0 of ``M = I + λL``. Default 19 when ``alpha`` is not given.
    alpha : float, optional
        α ∈ [0, 1) of ``M = (1 − α)I + αL``; exclusive with ``lambda_``.
    lr : float
        Step size in u (positive). Default 0.3. Measured by
        ``benchmarks/sweep_integrators.py`` (λ ∈ {4, 19, 49, 99} ×
        lr ∈ {1e-2, 3e-2, 1e-1, 3e-1} on two metamorphosis tasks, centroids and
        vertices): the reference implementation's lr = 3e-2 moves a
        silhouette-driven mesh too slowly (IoU 0.82 instead of 0.98 after 100
        iterations of puppet → blob at 256²); lr = 0.3 wins at every λ; lr = 1
        roughens the mesh; the cotangent Laplacian and β₂ = 0.99 change nothing
        measurable. λ = 4 scores highest on IoU, but λ = 19 reaches nearly the
        same IoU with about half the stretching (Dirichlet energy ratio 3.3 vs
        7.3 on Armadillo) and visibly smoother meshes (creases with λ = 4 on
        puppet → blob), so it is the default: Armadillo → Suzanne at 1024²,
        centroids, IoU 0.786 / 0.893 / 0.971 / 0.988 / 0.991 at iterations
        10 / 25 / 50 / 100 / 200. The α form with lr is the λ = α/(1 − α) form
        with lr/(1 − α).
    laplacian : {"uniform", "cotangent"}
        See :func:`large_steps_matrix`.
    betas : (float, float)
        Moment decay rates, each in [0, 1).
    eps : float
        ε added to the maximum of √v̂ (the reference uses 1e-8).

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(2)
    >>> ls = LargeSteps(s.vertices, s.faces)
    >>> x = ls.step(np.tile([1.0, 0.0, 0.0], (len(s.vertices), 1)))  # rigid translation
    >>> bool(np.allclose(x - s.vertices, (x - s.vertices)[0], atol=1e-12))
    True
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        lambda_: float | None = None,
        alpha: float | None = None,
        lr: float = 0.3,
        laplacian: Literal["uniform", "cotangent"] = "uniform",
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__(vertices, faces)
        if laplacian not in LAPLACIANS:
            raise ValueError(
                f"unknown laplacian {laplacian!r}; choose one of {', '.join(LAPLACIANS)}"
            )
        _, weight = _weights(lambda_, alpha)  # validate before the (possibly slow) factorisation
        self._lambda = weight if alpha is None else None
        self._alpha = None if alpha is None else weight
        self._laplacian = laplacian
        self.lr = _positive("lr", lr)
        self.betas = _betas(betas)
        self.eps = _positive("eps", eps)
        self._reset_state(True)

    @property
    def lambda_(self) -> float | None:
        """λ of ``M = I + λL`` (None in the α form). Fixed: build anew to change it."""
        return self._lambda

    @property
    def alpha(self) -> float | None:
        """α of ``M = (1 − α)I + αL`` (None in the λ form). Fixed: build anew to change it."""
        return self._alpha

    @property
    def laplacian(self) -> str:
        """``"uniform"`` or ``"cotangent"``. Fixed: build anew to change it."""
        return self._laplacian

    @property
    def matrix(self) -> sp.csc_matrix:
        """The system matrix M (do not modify)."""
        return self._matrix

    @property
    def u(self) -> np.ndarray:
        """Current differential coordinates u = M x, shape (V, 3) (a copy)."""
        return self._u.copy()

    def to_differential(self, x: np.ndarray) -> np.ndarray:
        """``u = M x`` for positions x of shape (V, 3)."""
        return self._matrix @ np.asarray(x, dtype=np.float64)

    def from_differential(self, u: np.ndarray) -> np.ndarray:
        """``x = M⁻¹ u`` with the stored factorisation, for u of shape (V, 3)."""
        return self._lu.solve(np.asarray(u, dtype=np.float64))

    _moment_names = ("_m1", "_m2")

    def _reset_state(self, connectivity_changed: bool) -> None:
        if connectivity_changed or self.laplacian == "cotangent":
            self._matrix = large_steps_matrix(
                self._x, self._faces, self.lambda_, self.alpha, self.laplacian
            )
            self._lu = factor_spd(self._matrix)
        self._u = self._matrix @ self._x
        self._m1 = np.zeros_like(self._x)
        self._m2 = np.zeros_like(self._x)

    def _params(self) -> dict[str, Any]:
        weight = {"alpha": self.alpha} if self.alpha is not None else {"lambda_": self.lambda_}
        return {
            **weight,
            "lr": self.lr,
            "laplacian": self.laplacian,
            "betas": self.betas,
            "eps": self.eps,
        }

    def _update(self, velocity: np.ndarray) -> np.ndarray:
        b1, b2 = self.betas
        t = self.n_steps + 1
        g_u = self._lu.solve(-velocity)
        self._m1 = b1 * self._m1 + (1.0 - b1) * g_u
        self._m2 = b2 * self._m2 + (1.0 - b2) * g_u * g_u
        m_hat = self._m1 / (1.0 - b1**t)
        v_hat = self._m2 / (1.0 - b2**t)
        self._u = self._u - self.lr * m_hat / (self.eps + np.sqrt(v_hat.max()))
        return self._lu.solve(self._u)


def factor_spd(matrix: sp.spmatrix) -> spla.SuperLU:
    """Sparse LU of a symmetric positive definite matrix, exploiting the symmetry.

    SuperLU with a minimum-degree ordering of ``M + Mᵀ``, diagonal pivots and
    symmetric mode: for SPD M this is a Cholesky-like factorisation with about
    half the fill of the default COLAMD ordering (see
    ``benchmarks/bench_integrators.py``). The result's ``solve`` accepts (V, k)
    right-hand sides.
    """
    return spla.splu(
        sp.csc_matrix(matrix, dtype=np.float64),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


INTEGRATORS: dict[str, type[Integrator]] = {
    "gd": GradientDescent,
    "adam": Adam,
    "largesteps": LargeSteps,
}


def make_integrator(
    name: str, vertices: np.ndarray, faces: np.ndarray, **params: Any
) -> Integrator:
    """Build the integrator registered as ``name`` in :data:`INTEGRATORS`.

    Examples
    --------
    >>> make_integrator("gd", np.eye(3), [[0, 1, 2]], lr=0.1)
    GradientDescent(n_vertices=3, lr=0.1)
    """
    try:
        cls = INTEGRATORS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown integrator {name!r}; choose one of {', '.join(sorted(INTEGRATORS))}"
        ) from None
    return cls(vertices, faces, **params)


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def _betas(betas: tuple[float, float]) -> tuple[float, float]:
    try:
        b1, b2 = (float(b) for b in betas)
    except (TypeError, ValueError):
        raise ValueError(f"betas must be a pair of floats, got {betas!r}") from None
    if not (0.0 <= b1 < 1.0 and 0.0 <= b2 < 1.0):
        raise ValueError(f"betas must both lie in [0, 1), got {(b1, b2)}")
    return b1, b2


def _weights(lambda_: float | None, alpha: float | None) -> tuple[float, float]:
    """(identity weight, Laplacian weight) of M, validating λ or α."""
    if lambda_ is not None and alpha is not None:
        raise ValueError("give lambda_ (M = I + λL) or alpha (M = (1−α)I + αL), not both")
    if alpha is not None:
        alpha = float(alpha)
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"alpha must lie in [0, 1) so that M stays definite, got {alpha}")
        return 1.0 - alpha, alpha
    lam = 19.0 if lambda_ is None else float(lambda_)
    if not (np.isfinite(lam) and lam >= 0):
        raise ValueError(f"lambda_ must be a finite number >= 0, got {lam}")
    return 1.0, lam
