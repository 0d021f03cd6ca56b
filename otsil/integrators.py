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
pick one by name from :data:`INTEGRATORS`. Built without vertices and faces
(``Adam(lr=0.01)``), or as ``Adam.spec(lr=0.01)``, an integrator is a
mesh-free specification (:class:`IntegratorSpec`) that :func:`otsil.morph`
binds to the mesh when the run starts. Step sizes and moment rates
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
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from otsil.laplacian import LAPLACIANS
from otsil.laplacian import laplacian as build_laplacian
from otsil.mesh import Mesh

if TYPE_CHECKING:  # scipy.sparse is imported where used, so the CLI starts without it
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

__all__ = [
    "INTEGRATORS",
    "IntegratorSpec",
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
    vertices : array_like, shape (V, 3), optional
        Start positions (copied; validated like :class:`otsil.Mesh`).
    faces : array_like, shape (F, 3), optional
        Triangles; the connectivity stays fixed for the integrator's life
        (call :meth:`reset` or build a new integrator after remeshing).
        Without vertices and faces the integrator is *unbound*: it holds only
        its hyper-parameters, cannot step, and :meth:`bind` builds a bound one.
    """

    def __init__(self, vertices: np.ndarray | None = None, faces: np.ndarray | None = None) -> None:
        if (vertices is None) != (faces is None):
            raise TypeError("give both vertices and faces, or neither (an unbound integrator)")
        self._x: np.ndarray | None = None
        self._faces: np.ndarray | None = None
        self.n_steps = 0
        if vertices is not None:
            self._set_mesh(vertices, faces)

    @property
    def bound(self) -> bool:
        """Whether the integrator has a mesh (vertices and faces) to step."""
        return self._x is not None

    @classmethod
    def spec(cls, **params: Any) -> IntegratorSpec:
        """A mesh-free specification of this integrator with ``params`` (checked when bound)."""
        return IntegratorSpec(cls, params)

    def bind(self, vertices: np.ndarray, faces: np.ndarray) -> Integrator:
        """A new integrator of this class and hyper-parameters on ``vertices`` and ``faces``."""
        return type(self)(vertices, faces, **self._params())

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
        self._require_mesh()
        return self._x.copy()

    @property
    def faces(self) -> np.ndarray:
        """The connectivity the integrator was built for (read-only)."""
        return self._faces

    @property
    def n_vertices(self) -> int:
        """Number of vertices V (0 while unbound)."""
        return 0 if self._x is None else len(self._x)

    def _require_mesh(self) -> None:
        if self._x is None:
            raise TypeError(
                f"this {type(self).__name__} has no mesh (built without vertices and faces); "
                "pass it to otsil.morph or call .bind(vertices, faces)"
            )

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
        self._require_mesh()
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
        if old_faces is None and faces is None:
            raise TypeError("an unbound integrator needs faces to reset; or call .bind()")
        moments = {k: getattr(self, k) for k in self._moment_names} if carry else {}
        steps = self.n_steps
        self._set_mesh(vertices, old_faces if faces is None else faces)
        changed = (
            old_faces is None
            or self.n_vertices != old_n
            or not np.array_equal(self._faces, old_faces)
        )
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

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The optimiser state as arrays (copies): ``positions`` and the subclass's moments."""
        self._require_mesh()
        return {"positions": self._x.copy(), "n_steps": np.array(self.n_steps), **self._state()}

    def _state(self) -> dict[str, np.ndarray]:
        return {}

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
        size = f"n_vertices={self.n_vertices}, " if self.bound else ""
        return f"{type(self).__name__}({size}{params})"


class GradientDescent(Integrator):
    """Explicit Euler / plain gradient descent: ``x ← x + lr · velocity``.

    Parameters
    ----------
    vertices, faces : see :class:`Integrator`
    lr : float
        Step length (positive). With ``lr = 1`` each vertex moves by its velocity.
        Default 0.3, for the point strategies, whose velocities are
        displacements to the barycentric targets (the sweep that chose it:
        ``benchmarks/sweep_integrators.py``, results in ``benchmarks/RESULTS.md``).
        The W1 pixel strategy's velocities are unit directions (at most 1 px),
        so it needs a larger lr.

    Examples
    --------
    >>> gd = GradientDescent([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], lr=0.5)
    >>> gd.step(np.ones((3, 3)))[0].tolist()
    [0.5, 0.5, 0.5]
    """

    def __init__(
        self, vertices: np.ndarray | None = None, faces: np.ndarray | None = None, lr: float = 0.3
    ) -> None:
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
        Step size α (positive), in the units of the positions. Default 1e-2
        (``benchmarks/sweep_integrators.py``; ``benchmarks/RESULTS.md``).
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
        vertices: np.ndarray | None = None,
        faces: np.ndarray | None = None,
        lr: float = 1e-2,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__(vertices, faces)
        self.lr = _positive("lr", lr)
        self.betas = _betas(betas)
        self.eps = _positive("eps", eps)
        if self.bound:
            self._reset_state(True)

    _moment_names = ("_m1", "_m2")

    def _reset_state(self, connectivity_changed: bool) -> None:
        self._m1 = np.zeros_like(self._x)
        self._m2 = np.zeros_like(self._x)

    def _params(self) -> dict[str, Any]:
        return {"lr": self.lr, "betas": self.betas, "eps": self.eps}

    def _state(self) -> dict[str, np.ndarray]:
        return {"m1": self._m1.copy(), "m2": self._m2.copy()}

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
    import scipy.sparse as sp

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
        Step size in u (positive). Default 0.3, with λ = 19: larger than the
        reference implementation's 3e-2, which moves a silhouette-driven mesh
        too slowly; λ = 19 trades a little IoU against λ = 4 for a smoother
        mesh. The sweep that chose both (``benchmarks/sweep_integrators.py``)
        is in ``benchmarks/RESULTS.md``. The α form with lr is the
        λ = α/(1 − α) form with lr/(1 − α).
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
        vertices: np.ndarray | None = None,
        faces: np.ndarray | None = None,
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
        if self.bound:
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

    def _state(self) -> dict[str, np.ndarray]:
        return {"u": self._u.copy(), "m1": self._m1.copy(), "m2": self._m2.copy()}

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
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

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


@dataclass(frozen=True)
class IntegratorSpec:
    """An integrator without a mesh: its class and hyper-parameters, bound later.

    :func:`otsil.morph` binds it to the source's vertices and faces when the
    run starts, and again whenever the connectivity changes.

    Parameters
    ----------
    kind : type[Integrator]
        The integrator class (:data:`INTEGRATORS` holds the registered ones).
    options : mapping
        Its constructor keywords (``lr``, ``lambda_``, …), checked at once.

    Examples
    --------
    >>> spec = LargeSteps.spec(lambda_=4.0, lr=0.1)
    >>> spec.bind(np.eye(3), [[0, 1, 2]]).lambda_
    4.0
    >>> IntegratorSpec.coerce("gd", {"lr": 0.5}).bind(np.eye(3), [[0, 1, 2]])
    GradientDescent(n_vertices=3, lr=0.5)
    """

    kind: type[Integrator]
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if not (isinstance(self.kind, type) and issubclass(self.kind, Integrator)):
            raise TypeError(f"kind must be an Integrator class, got {self.kind!r}")
        object.__setattr__(self, "options", dict(self.options))  # a copy (picklable)
        self.kind(**self.options)  # an unbound build checks every option, with no mesh

    @classmethod
    def coerce(cls, integrator, options: Mapping[str, Any] | None = None) -> IntegratorSpec:
        """A spec from a registry name, a class, a spec, or an integrator (its hyper-parameters).

        ``options`` override the ones ``integrator`` already carries. A bound
        integrator contributes its hyper-parameters, not its state.
        """
        extra = dict(options or {})
        if isinstance(integrator, IntegratorSpec):
            return cls(integrator.kind, {**integrator.options, **extra})
        if isinstance(integrator, Integrator):
            return cls(type(integrator), {**integrator._params(), **extra})
        if isinstance(integrator, type):
            return cls(integrator, extra)
        try:
            kind = INTEGRATORS[integrator]
        except (KeyError, TypeError):
            raise ValueError(
                f"unknown integrator {integrator!r}; choose one of {', '.join(sorted(INTEGRATORS))}"
                ", or pass an Integrator class, instance or spec"
            ) from None
        return cls(kind, extra)

    def bind(self, vertices: np.ndarray, faces: np.ndarray) -> Integrator:
        """The integrator on these start positions and faces."""
        return self.kind(vertices, faces, **self.options)


def make_integrator(name, vertices: np.ndarray, faces: np.ndarray, **params: Any) -> Integrator:
    """Build the integrator ``name`` (a key of :data:`INTEGRATORS`, a class or a spec).

    Examples
    --------
    >>> make_integrator("gd", np.eye(3), [[0, 1, 2]], lr=0.1)
    GradientDescent(n_vertices=3, lr=0.1)
    """
    return IntegratorSpec.coerce(name, params).bind(vertices, faces)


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
