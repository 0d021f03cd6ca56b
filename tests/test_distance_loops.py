"""The compiled two-sided distance transform against scipy's, bit for bit."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import distance_transform_edt

from otsil._distance_loops import squared_distances


def _scipy_two_sided(image):
    return np.where(image, distance_transform_edt(image), distance_transform_edt(~image))


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    density=st.floats(0.02, 0.98),
    blobs=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_squared_distances_are_scipys_transforms_on_both_sides(h, w, density, blobs, seed):
    rng = np.random.default_rng(seed)
    image = rng.random((h, w)) < density
    if blobs:  # large connected regions, so distances run far across the image
        from scipy.ndimage import uniform_filter

        image = uniform_filter(image.astype(float), size=7, mode="wrap") > 0.5
    if image.all() or not image.any():
        image = image.copy()
        image[rng.integers(h), rng.integers(w)] ^= True
        if image.all() or not image.any():  # a single pixel: no two values
            return
    d2 = squared_distances(image)
    assert d2.dtype == np.int64
    np.testing.assert_array_equal(np.sqrt(d2.astype(np.float64)), _scipy_two_sided(image))


def test_squared_distances_of_a_known_image():
    # one background pixel at (1, 2) in a 3 x 4 foreground; the background pixel's
    # nearest foreground pixel is one step away
    image = np.ones((3, 4), dtype=bool)
    image[1, 2] = False
    i, j = np.indices(image.shape)
    expected = (i - 1) ** 2 + (j - 2) ** 2
    expected[1, 2] = 1
    np.testing.assert_array_equal(squared_distances(image), expected)
