"""What a velocity estimator is: its protocol, its target, its result, and the registry.

A *velocity estimator* turns a mesh seen by one camera and a target
silhouette into a per-vertex velocity (the descent direction of Eq. 7 for
the transport strategies of :mod:`otsil.strategies`; minus an image loss's
gradient for the baseline :class:`otsil.diffrast.DiffRast`). :func:`otsil.morph`
asks one for each view at every iteration and needs nothing else of it.

Every estimator class with a ``name`` is listed in :data:`STRATEGIES` (the
transport strategies register themselves by subclassing
:class:`otsil.strategies.Strategy`; other estimators use :func:`register`),
and :mod:`otsil.strategies` imports the baseline, so the registry is complete
whenever :func:`otsil.make_strategy` can be called.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from otsil.camera import Camera
from otsil.mesh import Mesh

__all__ = ["STRATEGIES", "Target", "VelocityEstimate", "VelocityEstimator", "register"]


@dataclass(frozen=True, eq=False)
class Target:
    """A target silhouette: its mask (when known) and its distribution T(I) (Eq. 8).

    Attributes
    ----------
    points : ndarray, shape (M, 2)
        Pixel centres in the camera's pixel units (x right, y down).
    masses : ndarray, shape (M,)
        Non-negative, summing to one.
    mask : ndarray (H, W) bool or None
        The mask the distribution was built from, if any.
    """

    points: np.ndarray
    masses: np.ndarray
    mask: np.ndarray | None = None

    @classmethod
    def from_mask(cls, mask) -> Target:
        """The uniform distribution over the mask's foreground pixel centres (Eq. 8)."""
        from otsil.distribution import mask_to_points

        points, masses = mask_to_points(mask)
        return cls(points, masses, np.asarray(mask, dtype=bool))

    @classmethod
    def coerce(cls, target) -> Target:
        """A Target from a Target, a boolean mask, or a ``(points, masses)`` pair."""
        if isinstance(target, Target):
            return target
        if isinstance(target, tuple) and len(target) == 2:
            y, b = (np.asarray(t, dtype=np.float64) for t in target)
            return cls(y, b)
        return cls.from_mask(target)


@dataclass(frozen=True, eq=False)
class VelocityEstimate:
    """One view's velocity estimate (Eq. 7) and what it cost.

    Attributes
    ----------
    velocity : ndarray, shape (V, 3)
        Descent direction for the vertices (minus a gradient, up to the lift).
    cost : float
        The estimator's objective: the transport cost W_p^p between source
        samples and target, or the baseline's image loss.
    n_samples, n_targets : int
        Sizes of the two distributions (the baseline: blended pixel pairs and
        target pixels).
    seconds : dict
        Wall time of the stages ``sample``, ``transport``, ``lift``.
    transport : TransportResult or None
        The solve (None for estimators that do not transport).
    samples : Samples or None
        The source distribution and its lift.
    warm_start : object or None
        What to pass as ``warm_start`` to the next call for the same view
        (the solve's dual state; None when nothing carries over).
    """

    velocity: np.ndarray
    cost: float
    n_samples: int
    n_targets: int
    seconds: dict[str, float]
    transport: Any = None
    samples: Any = None
    warm_start: Any = None


@runtime_checkable
class VelocityEstimator(Protocol):
    """The one method :func:`otsil.morph` needs of a strategy, for one view.

    Implementations are small frozen dataclasses with two class variables:
    ``name`` (the registry key) and ``summary`` (a few words for ``--help``).
    """

    name: ClassVar[str]
    summary: ClassVar[str]

    def velocity(
        self,
        mesh: Mesh,
        camera: Camera,
        target,
        *,
        solver: str = "auto",
        warm_start=None,
        **transport_options,
    ) -> VelocityEstimate:
        """Estimate the vertex velocity that moves ``mesh``'s silhouette towards ``target``.

        Parameters
        ----------
        mesh : Mesh
        camera : Camera
        target : ndarray (H, W) bool, Target, or (points, masses)
        solver, **transport_options
            For estimators that transport (see :func:`otsil.transport`).
        warm_start : object, optional
            ``warm_start`` of the previous estimate for this view.
        """
        ...


#: Registry name → estimator class, for :func:`otsil.make_strategy` and the CLI.
STRATEGIES: dict[str, type] = {}


def register(cls: type) -> type:
    """Class decorator: list the estimator ``cls`` in :data:`STRATEGIES` under ``cls.name``."""
    if not getattr(cls, "name", ""):
        raise TypeError(f"{cls.__name__} needs a class variable 'name' to be registered")
    if not callable(getattr(cls, "velocity", None)):
        raise TypeError(f"{cls.__name__} has no velocity() method: it is not an estimator")
    STRATEGIES[cls.name] = cls
    return cls
