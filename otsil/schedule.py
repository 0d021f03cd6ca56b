"""Remeshing during a morph: the refinement schedule of otsil's default.

A mesh that must grow a leg out of a sphere stretches its faces along the
leg until they are too long to bend into it, and a notch's faces collapse.
:class:`Remesher` is a refinement hook for :func:`otsil.morph` (its
``refine`` argument): every ``every`` iterations it remeshes the current
mesh isotropically (:func:`otsil.remesh.remesh`) to edges that project to
about ``pixels`` pixels of a ``reference``-pixel-wide image
(:func:`otsil.remesh.image_edge_length`), so the resolution of the surface
follows its image, whatever the evaluation resolution. The morph then
rebinds its integrator to the new faces (Large Steps' matrix is rebuilt, the
optimiser's moments start again). Measured choices: ``docs/results.md``
(hard targets).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from otsil.camera import Camera
from otsil.mesh import Mesh

__all__ = ["Remesher"]


@dataclass(frozen=True)
class Remesher:
    """Remesh every ``every`` iterations to an image-space edge length.

    Parameters
    ----------
    camera : Camera
        The view whose pixels set the edge length (the first view's).
    pixels : float
        Edge length in pixels of an image whose longer side is ``reference``
        pixels (so ``pixels * max(W, H) / reference`` pixels of the camera).
    reference : int
        See ``pixels``.
    every : int
        Remesh after iterations ``every``, ``2 every``, … (never before the
        first step: the start mesh is the user's).
    until : int or None
        No remeshing after this iteration (None: no limit).
    first : int or None
        Also remesh after this iteration (before ``every``; None: the first
        remesh is at ``every``).
    max_faces : int or None
        A face budget (:func:`otsil.remesh.face_budget`): when the image-space
        edge length would make more faces, every edge is lengthened alike. A
        run that does not converge grows its surface (two layers spanning a
        notch stretch), and with a fixed image-space length its faces, and so
        its cost per iteration, would grow with it. None: no budget.
    finest : int or None
        Beyond an image of this many pixels (longer side) the edges stop
        growing with the image: a camera with a longer side S > ``finest``
        gets edges of ``pixels * finest / reference`` of its own pixels and a
        budget of ``max_faces * (S / finest)²``, so a finer evaluation gets a
        finer surface to fit its outline with (None, the default: edges
        always scale with the image, one budget at every size; why it is off:
        ``docs/results.md``, hard targets).
    thin : float
        When the run ends (:meth:`finish`), pinch off the flat parts thinner
        than the edges whose removal does not move the camera's silhouette
        away from the target (:func:`otsil.remesh.pinch` with this ``thin``,
        the camera and its target; 0: never). A part of the surface that the
        morph squeezes below the edge length (a finger pressed into the body)
        ends as a tube of slivers that no remesh can shorten. Not during the
        run: removing even hidden parts changes how the surface moves next,
        for the worse on some targets (``docs/results.md``, hard targets).

    Examples
    --------
    >>> from otsil import Camera, shapes
    >>> r = Remesher(Camera.default(128), every=5)
    >>> from otsil.morph import IterationRecord
    >>> r(IterationRecord(3, 0.5, 0.0, 0, 0), shapes.sphere(2)) is None
    True
    """

    camera: Camera
    pixels: float = 3.0
    reference: int = 256
    every: int = 10
    until: int | None = None
    max_faces: int | None = 25_000
    first: int | None = None
    finest: int | None = None
    thin: float = 0.25

    def __post_init__(self):
        if not (np.isfinite(self.pixels) and self.pixels > 0):
            raise ValueError(f"pixels must be a positive number, got {self.pixels!r}")
        if not (np.isfinite(self.thin) and self.thin >= 0):
            raise ValueError(f"thin must be a non-negative number, got {self.thin!r}")
        names = ("reference", "every")
        optional = ("max_faces", "first", "finest")
        names += tuple(n for n in optional if getattr(self, n) is not None)
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")

    def _side(self) -> int:
        side = max(self.camera.width, self.camera.height)
        return side if self.finest is None else min(side, self.finest)

    def edge_pixels(self) -> float:
        """The edge length in the camera's pixels."""
        return self.pixels * self._side() / self.reference

    def face_budget(self) -> int | None:
        """The face budget at this camera (``max_faces``, grown beyond ``finest``)."""
        if self.max_faces is None:
            return None
        side = max(self.camera.width, self.camera.height)
        return int(round(self.max_faces * (side / self._side()) ** 2))

    def __call__(self, record, mesh: Mesh) -> Mesh | None:
        """A remeshed ``mesh`` when ``record.iteration`` is due, else None."""
        it = record.iteration
        due = it % self.every == 0 or it == self.first
        if it == 0 or not due or (self.until is not None and it > self.until):
            return None
        from otsil.remesh import remesh

        return remesh(mesh, self._length(mesh))

    def finish(self, mesh: Mesh, target=None) -> Mesh:
        """``mesh`` without its flat parts thinner than its edges that the camera does not see.

        What :func:`otsil.morph` calls once after the last iteration (see
        ``thin``), with the camera's target mask: the silhouette in ``camera``
        changes only towards ``target`` (a sub-resolution fin sticking out of
        it goes); without a target it is unchanged, pixel for pixel. Returns
        ``mesh`` itself when nothing is pinched.
        """
        from otsil.remesh import pinch

        for _ in range(3 if self.thin > 0 else 0):  # a pass leaves parts next to a pinched one
            pinched = pinch(
                mesh, self._length(mesh), camera=self.camera, target=target, thin=self.thin
            )
            if pinched is mesh:
                break
            mesh = pinched
        return mesh

    def _length(self, mesh: Mesh) -> np.ndarray:
        from otsil.remesh import face_budget, image_edge_length

        length = image_edge_length(mesh, self.camera, self.edge_pixels())
        budget = self.face_budget()
        return length if budget is None else face_budget(mesh, length, budget)
