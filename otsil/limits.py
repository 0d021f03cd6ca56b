"""Size limits of images and renders, checked before anything is allocated.

A resolution or an image the user picks can ask for more memory than the
machine has; numpy would then fail deep inside a render with a traceback.
These checks run first and say what size would be needed. The bytes-per-pixel
figures are measured peaks of a morph (see ``docs/results.md``, robustness)
rounded up, so the estimate errs on the side of refusing.
"""

from __future__ import annotations

import os

from otsil.errors import TooLargeError

__all__ = [
    "MIN_SIDE",
    "MAX_SIDE",
    "MORPH_BYTES_PER_PIXEL",
    "FRAME_BYTES_PER_PIXEL",
    "available_memory",
    "check_side",
    "check_memory",
    "format_bytes",
]

#: Smallest mask or render side in pixels: below it a silhouette is a few blocks and
#: the IoU says little (a 1×1 image scores 1.0 for any blob).
MIN_SIDE = 16
#: Largest mask or render side in pixels (the paper evaluates at 1024).
MAX_SIDE = 8192
#: Peak memory of a morph per evaluation pixel (renders, target distribution, transport).
MORPH_BYTES_PER_PIXEL = 80
#: Peak memory of one shaded frame per pixel (float64 RGB image, depth and face buffers).
FRAME_BYTES_PER_PIXEL = 120
#: Memory a process needs besides the per-pixel buffers (libraries, compiled loops).
BASE_BYTES = 500 * 2**20


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 2**40), ("GB", 2**30), ("MB", 2**20)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 2**10:.0f} KB"


def available_memory() -> int | None:
    """Bytes the system can give this process now (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_side(width: int, height: int, what: str, fix: str, minimum: int = MIN_SIDE) -> None:
    """Refuse a size outside ``[minimum, MAX_SIDE]`` pixels a side.

    ``what`` names the image in the message (e.g. ``"--res 100000"``) and
    ``fix`` is appended as the way out.
    """
    small, large = min(width, height), max(width, height)
    if small < minimum:
        raise ValueError(
            f"{what} is {width}x{height} pixels, below the minimum of {minimum}x{minimum}: "
            f"too few pixels to compare silhouettes; {fix}"
        )
    if large > MAX_SIDE:
        need = BASE_BYTES + MORPH_BYTES_PER_PIXEL * width * height
        raise TooLargeError(
            f"{what} is {width}x{height} pixels, above the limit of {MAX_SIDE} a side "
            f"(a morph at that size needs about {format_bytes(need)} of memory); {fix}"
        )


def check_memory(n_bytes: float, what: str, fix: str) -> None:
    """Refuse a job whose estimated peak ``n_bytes`` exceeds the memory available now."""
    free = available_memory()
    if free is not None and n_bytes > free:
        raise TooLargeError(
            f"{what} would need about {format_bytes(n_bytes)} of memory and "
            f"{format_bytes(free)} is available; {fix}"
        )
