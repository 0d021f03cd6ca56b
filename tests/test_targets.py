"""Hard targets: thickness, simple connectivity, registry and resolution by name."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from otsil.targets import TARGETS, target_mask, target_names


def _disc(radius: int) -> np.ndarray:
    r = np.arange(-radius, radius + 1)
    return r[:, None] ** 2 + r[None, :] ** 2 <= radius * radius


@pytest.mark.parametrize("name", target_names())
def test_no_part_thinner_than_10_px_at_512(name):
    # an opening with a disc of diameter 11 keeps every part at least that thick; a part
    # thinner than 10 px would lose a whole strip (hundreds of pixels in one component);
    # what it may lose is the pixel-scale roughness of the drawn outline
    m = target_mask(name, 512)
    opened = ndi.binary_opening(m, structure=_disc(5))
    lost, n = ndi.label(m & ~opened)
    biggest = np.bincount(lost.ravel())[1:].max() if n else 0
    assert biggest <= 4
    assert (m & ~opened).sum() <= 1e-3 * m.sum()


def test_the_thickness_check_catches_a_thin_part():
    m = np.zeros((128, 128), bool)
    m[20:100, 20:60] = True
    m[60:68, 60:110] = True  # an 8-pixel-wide arm
    lost, n = ndi.label(m & ~ndi.binary_opening(m, structure=_disc(5)))
    assert np.bincount(lost.ravel())[1:].max() > 100


@pytest.mark.parametrize("name", target_names())
def test_simply_connected(name):
    m = target_mask(name, 512)
    _, n_fg = ndi.label(m, structure=np.ones((3, 3)))
    # holes: background components (4-connected, dual of 8-connected foreground) that do
    # not touch the border of a padded image
    bg, n_bg = ndi.label(~np.pad(m, 1), structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    assert n_fg == 1
    assert n_bg == 1


def test_registry_has_ten_targets_some_non_square():
    assert len(TARGETS) >= 10
    shapes = [target_mask(n, 128).shape for n in target_names()]
    assert any(h != w for h, w in shapes)
    assert all(w == 128 for _, w in shapes)


def test_bad_names_and_sizes():
    with pytest.raises(ValueError, match="unknown target"):
        target_mask("pentagon")
    with pytest.raises(ValueError, match="size"):
        target_mask("star", 8)


def test_morph_resolves_a_target_name():
    from otsil.morph import prepare_target

    mask, camera = prepare_target("comb", None, 128, True)
    assert mask.shape == (96, 128) and camera.resolution == (128, 96)
    assert np.array_equal(mask, target_mask("comb", 128))
