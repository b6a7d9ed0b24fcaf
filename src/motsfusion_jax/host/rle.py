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

import functools

import numpy as np
from pycocotools import mask as mask_utils

#: how many masks' run lengths and pixel sets `_decode_counts` and `rle_pixels` keep (a few frames' detections)
PIXELS_CACHE = 256


class RleError(ValueError):
    """An RLE string that is not a valid mask of the stated size (message says why)."""


def rle_counts(counts: str) -> list[int]:
    """Decode a compressed RLE string into its run lengths (no size check)."""
    return _decode_counts(counts).tolist()


@functools.lru_cache(maxsize=PIXELS_CACHE)
def _decode_counts(counts: str) -> np.ndarray:
    """Vectorised `rle_counts`: run lengths as a read-only int64 array (kept for the last `PIXELS_CACHE`
    strings: a detection's mask is checked, measured and decoded to pixels)."""
    try:
        raw = np.frombuffer(counts.encode("ascii"), np.uint8).astype(np.int64) - 48
    except UnicodeEncodeError:
        raise RleError("RLE string has a non-ASCII character") from None
    if raw.size == 0:
        return _read_only(np.zeros(0, np.int64))
    bad = (raw < 0) | (raw > 63)
    if bad.any():
        raise RleError(f"RLE string has character {counts[int(np.argmax(bad))]!r} outside '0'..'o'")
    more = (raw & 0x20) != 0
    if more[-1]:
        raise RleError("RLE string ends inside a number")
    ends = np.flatnonzero(~more)  # last character of each number
    starts = np.concatenate([[0], ends[:-1] + 1])
    group = np.repeat(np.arange(ends.size), ends - starts + 1)
    shift = np.arange(raw.size) - starts[group]
    if shift.max() > 12:
        raise RleError("RLE string has a number too long to be a run length")
    values = np.zeros(ends.size, np.int64)
    np.add.at(values, group, (raw & 0x1F) << (5 * shift))
    negative = (raw[ends] & 0x10) != 0
    values = np.where(negative, values - (np.int64(1) << (5 * (shift[ends] + 1))), values)
    # every count after the second is stored as the difference to the one two places before
    runs = values.copy()
    if runs.size > 3:
        runs[3::2] = np.cumsum(values[1::2])[1:]
        runs[2::2] = np.cumsum(values[2::2])
    return _read_only(runs)


def check_rle(counts: str, height: int, width: int) -> None:
    """Raise RleError unless ``counts`` encodes a ``height x width`` mask."""
    if height <= 0 or width <= 0:
        raise RleError(f"mask size {height}x{width} is not positive")
    runs = _decode_counts(counts)
    if (runs < 0).any():
        raise RleError("RLE string has a negative run length")
    total = int(runs.sum())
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


def mask_area(counts: str) -> int:
    """Pixel count of a mask from its run lengths alone (no image size, nothing decoded to pixels)."""
    return int(_decode_counts(counts)[1::2].sum())


def rle_box(counts: str, height: int, width: int) -> tuple[float, float, float, float]:
    """Bounding box ``(x1, y1, x2, y2)`` of the mask, pixel-edge convention."""
    x, y, w, h = mask_utils.toBbox(rle_object(counts, height, width)).tolist()
    return (x, y, x + w, y + h)


@functools.lru_cache(maxsize=PIXELS_CACHE)
def rle_pixels(counts: str) -> np.ndarray:
    """Column-major linear indices (``col * height + row``) of a mask's pixels, sorted; read-only.

    Costs O(runs + area), not O(image): tracking works on these index sets.
    The last `PIXELS_CACHE` masks' pixels are kept: the stages read a
    detection's mask several times within a few frames (association, fusion's
    pairs, the output's overlap rule).
    """
    runs = _decode_counts(counts)
    if runs.size < 2:
        return _read_only(np.zeros(0, np.int64))
    starts = np.cumsum(runs)[:-1][0::2]  # each foreground run starts where a background run ends
    lengths = runs[1::2]
    lengths = lengths[: starts.size]
    total = int(lengths.sum())
    if total == 0:
        return _read_only(np.zeros(0, np.int64))
    offsets = np.repeat(starts - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    return _read_only(np.arange(total, dtype=np.int64) + offsets)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def pixels_to_rle(pixels: np.ndarray, height: int, width: int) -> str:
    """Compressed RLE string of a mask given by sorted unique column-major indices.

    The run lengths come from the index set (O(runs)); pycocotools writes their string form.
    """
    pixels = np.asarray(pixels, np.int64)
    if pixels.size == 0:
        return _encode_counts([height * width], height, width)
    breaks = np.flatnonzero(np.diff(pixels) != 1)
    run_starts = np.concatenate([[pixels[0]], pixels[breaks + 1]])
    run_ends = np.concatenate([pixels[breaks] + 1, [pixels[-1] + 1]])
    counts = np.empty(2 * run_starts.size + 1, np.int64)
    counts[0] = run_starts[0]
    counts[1::2] = run_ends - run_starts
    counts[2:-1:2] = run_starts[1:] - run_ends[:-1]
    counts[-1] = height * width - run_ends[-1]
    if counts[-1] == 0:
        counts = counts[:-1]
    return _encode_counts(counts.tolist(), height, width)


def _encode_counts(runs: list[int], height: int, width: int) -> str:
    """COCO's string form of run lengths (the inverse of `rle_counts`), written by pycocotools."""
    return mask_utils.frPyObjects({"size": [int(height), int(width)], "counts": runs}, int(height), int(width))["counts"].decode("ascii")
