"""Following an edited silhouette: the mesh side of silhouette-driven animation (§4.2, Fig. 3).

:mod:`otsil.edit` changes the image; this module makes the mesh follow it,
with the settings ``otsil animate`` and ``otsil studio`` share, so the page's
defaults and the command's are one and the same:

- the library's default strategy (:class:`otsil.strategies.Hybrid`: centroid
  transport places the moved mass, the boundary term fits the outline), with
  Large Steps at a third of the library's step (:func:`step_size`): an edit
  moves one part by tens of pixels, and the metamorphosis step makes the first
  steps overshoot it, so the first frames move away from the edit;
- **no remeshing** (``refine=None``), whatever the strategy: an animation is
  the user's mesh with moved vertices, every frame with the same faces, so
  the result can be used as a blend shape or a vertex animation of the
  rigged, textured original.

The choice, measured on several edits of the puppet, is in
``benchmarks/RESULTS.md`` (``bench_studio``) and ``docs/results.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the CLI's parser reads the defaults: keep this import cheap
    from otsil.camera import Camera
    from otsil.mesh import Mesh

__all__ = ["STRATEGY", "INTEGRATOR", "EDIT_LR", "PIXEL_LR", "step_size", "uses_pixels", "follow"]

#: The strategy a mesh follows an edit with by default (the library's default).
STRATEGY = "hybrid"
#: The integrator a mesh follows an edit with by default.
INTEGRATOR = "largesteps"
#: Large Steps step size for the other strategies (the library's default, 0.3, is for
#: metamorphoses that move everything far).
EDIT_LR = 0.1
#: Large Steps step size for the pixel strategies: their velocity is a pixel per
#: step wherever the silhouettes differ, which the library default (for
#: metamorphoses that move everything far) makes overshoot a small edit.
PIXEL_LR = 0.01


def uses_pixels(strategy: str) -> bool:
    """Whether the strategy of this registry name is a pixel strategy (unknown: ValueError)."""
    from otsil.strategies import Pixels, make_strategy

    return isinstance(make_strategy(strategy), Pixels)


def step_size(strategy: str = STRATEGY, integrator: str = INTEGRATOR) -> float | None:
    """The step size an edit is followed with by default; None: the integrator's own.

    Large Steps takes :data:`PIXEL_LR` with a pixel strategy and
    :data:`EDIT_LR` with any other; the other integrators keep their own.

    Examples
    --------
    >>> step_size("pixels-w1"), step_size("hybrid"), step_size("centroids")
    (0.01, 0.1, 0.1)
    >>> step_size("hybrid", "adam") is None
    True
    """
    if integrator != INTEGRATOR:
        uses_pixels(strategy)  # still refuse an unknown name
        return None
    return PIXEL_LR if uses_pixels(strategy) else EDIT_LR


def follow(
    mesh: Mesh,
    target,
    camera: Camera,
    strategy: str = STRATEGY,
    *,
    integrator: str = INTEGRATOR,
    lr: float | None = None,
    iterations: int = 100,
    pixel_resolution: int | tuple[int, int] | None = None,
    **morph_options,
):
    """Morph ``mesh`` to an edited silhouette with the animation settings; a MorphResult.

    Parameters
    ----------
    mesh : Mesh
        The mesh whose silhouette was edited, in the frame ``camera`` sees.
    target : ndarray (H, W) bool
        The edited silhouette, at the camera's resolution.
    camera : Camera
        The camera the silhouette was rendered with.
    strategy : str
        A key of :data:`otsil.STRATEGIES` (default :data:`STRATEGY`).
    integrator : str
        A key of :data:`otsil.integrators.INTEGRATORS` (default :data:`INTEGRATOR`).
    lr : float, optional
        Step size (default :func:`step_size` of the strategy and integrator).
    iterations : int
        Maximum number of steps.
    pixel_resolution : int or (W, H), optional
        A pixel strategy's rendering size (default: the camera's, so the target
        is not pooled to a coarser grid, which makes small edits drift).
    **morph_options
        Passed to :func:`otsil.morph` (``save``, ``callback``, ``progress``, …);
        ``normalize`` and ``refine`` are fixed (False, None).
    """
    from otsil.morph import morph

    for fixed in ("normalize", "refine", "integrator_options", "strategy_options"):
        if fixed in morph_options:
            raise TypeError(f"follow() fixes {fixed}; call otsil.morph for other settings")
    lr = step_size(strategy, integrator) if lr is None else lr
    pixels = uses_pixels(strategy)
    return morph(
        mesh,
        target,
        camera,
        strategy=strategy,
        integrator=integrator,
        iterations=iterations,
        normalize=False,
        refine=None,
        integrator_options=None if lr is None else {"lr": lr},
        strategy_options={"resolution": pixel_resolution} if pixels else None,
        **morph_options,
    )
