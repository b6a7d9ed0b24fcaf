"""COCO run-length encoded masks as KITTI MOTS stores them (the compressed string form).

Masks are column-major run lengths of ``height x width`` images, alternating
background and foreground runs and starting with background.  The string
form is COCO's: each count is a little-endian sequence of 5-bit groups in
characters 48..111 (bit 0x20 = more groups follow, 0x10 of the last group =
sign), every count after the second stored as the difference to the count
two places before.  Strings are checked here before pycocotools sees them,
since pycocotools only says "invalid RLE" without saying why.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils


class RleError(ValueError):
    """An RLE string that is not a valid mask of the stated size (message says why)."""


def rle_counts(counts: str) -> list[int]:
    """Decode a compressed RLE string into its run lengths (no size check)."""
    runs: list[int] = []
    p, n = 0, len(counts)
    while p < n:
        x, k, more = 0, 0, True
        while more:
            if p >= n:
                raise RleError("RLE string ends inside a number")
            c = ord(counts[p]) - 48
            if not 0 <= c <= 63:
                raise RleError(f"RLE string has character {counts[p]!r} outside '0'..'o'")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
            if k > 13:
                raise RleError("RLE string has a number too long to be a run length")
        if len(runs) > 2:
            x += runs[-2]
        runs.append(x)
    return runs


def check_rle(counts: str, height: int, width: int) -> None:
    """Raise RleError unless ``counts`` encodes a ``height x width`` mask."""
    if height <= 0 or width <= 0:
        raise RleError(f"mask size {height}x{width} is not positive")
    runs = rle_counts(counts)
    if any(r < 0 for r in runs):
        raise RleError("RLE string has a negative run length")
    total = sum(runs)
    if total != height * width:
        raise RleError(f"RLE runs cover {total} pixels, but a {height}x{width} mask has {height * width}")


def rle_object(counts: str, height: int, width: int) -> dict:
    """The pycocotools form ``{"size": [h, w], "counts": bytes}``."""
    return {"size": [int(height), int(width)], "counts": counts.encode("ascii")}


def encode_mask(mask: np.ndarray) -> str:
    """Compressed RLE string of a boolean ``(height, width)`` mask."""
    fortran = np.asfortranarray(np.asarray(mask, dtype=np.uint8))
    return mask_utils.encode(fortran)["counts"].decode("ascii")


def decode_rle(counts: str, height: int, width: int) -> np.ndarray:
    """Boolean ``(height, width)`` mask of a (checked) RLE string."""
    return mask_utils.decode(rle_object(counts, height, width)).astype(bool)


def rle_area(counts: str, height: int, width: int) -> int:
    return int(mask_utils.area(rle_object(counts, height, width)))


def rle_box(counts: str, height: int, width: int) -> tuple[float, float, float, float]:
    """Bounding box ``(x1, y1, x2, y2)`` of the mask, pixel-edge convention."""
    x, y, w, h = mask_utils.toBbox(rle_object(counts, height, width)).tolist()
    return (x, y, x + w, y + h)
