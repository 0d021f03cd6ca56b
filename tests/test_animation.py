"""otsil.animation: the settings ``otsil animate`` and the studio follow an edit with."""

from __future__ import annotations

import numpy as np
import pytest

from otsil import animation, shapes
from otsil.camera import Camera
from otsil.edit import warp_points
from otsil.integrators import INTEGRATORS, LargeSteps
from otsil.raster import rasterize_mask
from otsil.strategies import STRATEGIES, Pixels


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_step_size_is_the_pixel_step_for_pixel_strategies_and_large_steps_own_otherwise(name):
    pixels = issubclass(STRATEGIES[name], Pixels)
    expected = animation.PIXEL_LR if pixels else animation.EDIT_LR
    assert animation.step_size(name) == expected
    assert animation.uses_pixels(name) is pixels
    for other in sorted(set(INTEGRATORS) - {"largesteps"}):
        assert animation.step_size(name, other) is None  # the integrator's own


def test_the_default_strategy_is_the_librarys_and_not_a_pixel_one():
    import inspect

    from otsil.morph import morph

    assert animation.STRATEGY == inspect.signature(morph).parameters["strategy"].default
    # smaller than a metamorphosis step, larger than the pixel strategies' one
    assert animation.PIXEL_LR < animation.step_size() < LargeSteps().lr


@pytest.mark.parametrize("integrator", sorted(INTEGRATORS))
def test_unknown_strategy_is_refused_by_name(integrator):
    with pytest.raises(ValueError, match="unknown strategy 'voxels'"):
        animation.step_size("voxels", integrator)


def _edited_sphere(res=48):
    mesh = shapes.sphere(2)
    camera = Camera.default(res)
    mask = rasterize_mask(mesh, camera)
    c = res / 2
    return mesh, camera, warp_points(mask, [[c, c]], [[c + res / 10, c]])


@pytest.mark.parametrize("fixed", ["refine", "normalize", "integrator_options", "strategy_options"])
def test_follow_refuses_the_settings_it_fixes(fixed):
    mesh, camera, target = _edited_sphere(16)
    with pytest.raises(TypeError, match=fixed):
        animation.follow(mesh, target, camera, iterations=1, **{fixed: None})


def test_follow_keeps_the_faces_where_the_library_default_remeshes():
    from otsil.morph import morph

    mesh, camera, target = _edited_sphere()
    result = animation.follow(mesh, target, camera, iterations=11, save=None)
    assert np.array_equal(result.mesh.faces, mesh.faces)
    assert result.iou[-1] > result.iou[0]  # it follows the edit
    library = morph(mesh, target, camera, iterations=11, save=None, normalize=False)
    assert library.mesh.faces.shape != mesh.faces.shape  # so the check above can fail


@pytest.mark.parametrize(("pixel_resolution", "expected"), [(None, None), (24, 24)])
def test_follow_renders_a_pixel_strategy_at_the_cameras_size_unless_told(
    monkeypatch, pixel_resolution, expected
):
    mesh, camera, target = _edited_sphere()
    seen = []
    original = Pixels.velocity

    def spy(self, *args, **kwargs):
        seen.append(self.resolution)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Pixels, "velocity", spy)
    result = animation.follow(
        mesh, target, camera, "pixels-w1", iterations=2, pixel_resolution=pixel_resolution
    )
    # two iterations; the first estimate runs twice when it loads compiled code on first use
    assert len(seen) in (2, 3) and set(seen) == {expected}
    assert result.history[-1].iteration == 2


def test_follow_is_morph_with_the_pixel_step_and_no_remeshing():
    from otsil.morph import morph

    mesh, camera, target = _edited_sphere()
    ours = animation.follow(mesh, target, camera, "pixels-w1", iterations=3, save=None)
    theirs = morph(mesh, target, camera, "pixels-w1", iterations=3, save=None, normalize=False,
                   refine=None, integrator_options={"lr": 0.01},
                   strategy_options={"resolution": None})  # fmt: skip
    assert np.array_equal(ours.mesh.vertices, theirs.mesh.vertices)
    bigger = morph(mesh, target, camera, "pixels-w1", iterations=3, save=None, normalize=False,
                   refine=None, strategy_options={"resolution": None})  # fmt: skip
    assert not np.allclose(ours.mesh.vertices, bigger.mesh.vertices)  # the step size matters
