"""Objects of other libraries as otsil inputs: images as masks.

Meshes from other libraries are :meth:`otsil.Mesh.coerce`'s (trimesh objects,
``(V, F)`` pairs, anything with ``.vertices`` and ``.faces``); this module
holds the image side. Nothing here imports Pillow: an object is recognised as
an image only when Pillow is already loaded (it must be, to have made one).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

__all__ = ["is_pil_image", "mask_from_image"]


def is_pil_image(obj: Any) -> bool:
    """True for a ``PIL.Image.Image`` (without importing Pillow)."""
    image_module = sys.modules.get("PIL.Image")
    return image_module is not None and isinstance(obj, image_module.Image)


def mask_from_image(img: Any) -> np.ndarray:
    """The binary mask of a Pillow image, by the rule of :func:`otsil.read_mask`.

    Inside is alpha above half its range when the image has an alpha channel
    that is not opaque everywhere, else luminance (Pillow's ``"L"``
    conversion, ITU-R 601 weights) above half its range; 1-bit images are
    used as they are, 16-bit grey is thresholded at half of 65535. The EXIF
    orientation, if any, is applied, as an image viewer shows the picture.

    Parameters
    ----------
    img : PIL.Image.Image

    Returns
    -------
    numpy.ndarray of bool, shape (H, W)
        Row 0 is the top row of the picture.

    Raises
    ------
    TypeError
        If ``img`` is not a Pillow image.
    ValueError
        For 32-bit integer or floating-point pixels, whose range is unknown.

    Examples
    --------
    >>> from PIL import Image
    >>> img = Image.new("L", (3, 2), 0)
    >>> img.putpixel((2, 1), 255)
    >>> mask_from_image(img).astype(int).tolist()
    [[0, 0, 0], [0, 0, 1]]
    """
    if not is_pil_image(img):
        raise TypeError(f"expected a PIL.Image.Image, got {type(img).__name__}")
    from PIL import ImageOps

    img = ImageOps.exif_transpose(img)
    mode = img.mode
    if mode == "1":
        return np.asarray(img, dtype=bool)
    if mode.startswith("I;16"):
        return np.asarray(img).astype(np.uint16) > 65535 / 2
    if mode in ("I", "F") or mode.startswith(("I;32", "F;")):
        raise ValueError(
            f"the image has 32-bit or floating-point pixels (mode {mode}); threshold it "
            "yourself (np.asarray(img) > t) or convert it to 8-bit grey (img.convert('L'))"
        )
    if "A" in img.getbands() or "transparency" in img.info:
        alpha = np.asarray(img.convert("RGBA"))[..., 3]
        if np.any(alpha < 255):
            return alpha > 127
    return np.asarray(img.convert("L")) > 127
