"""Masks as sorted column-major pixel-index sets (`rle.rle_pixels` decodes them straight from the RLE runs):
the IoU of many against many, in O(their areas), never O(image). Stage 1's association, the oracle and the
merge audit all compare masks this way."""

from __future__ import annotations

import numpy as np


class MaskStack:
    """Reusable flat boolean images for membership tests of many pixel sets."""

    def __init__(self, size: int):
        self.size = size
        self.buffer = np.zeros((0, size), bool)

    def fill(self, pixel_sets: list[np.ndarray]) -> np.ndarray:
        if len(pixel_sets) > len(self.buffer):
            self.buffer = np.zeros((len(pixel_sets), self.size), bool)
        for j, px in enumerate(pixel_sets):
            self.buffer[j, px] = True
        return self.buffer

    def clear(self, pixel_sets: list[np.ndarray]) -> None:
        for j, px in enumerate(pixel_sets):
            self.buffer[j, px] = False


def _column_range(pixels: np.ndarray, height: int) -> tuple[int, int]:
    return int(pixels.min() // height), int(pixels.max() // height)


def mask_iou(warped: list[np.ndarray], detections: list[np.ndarray], stack: MaskStack, height: int | None = None) -> np.ndarray:
    """IoU of every warped tracklet mask with every detection mask (pixel-index sets).

    With ``height`` given, pairs whose image columns do not overlap are skipped
    (their IoU is 0) without touching their pixels.
    """
    iou = np.zeros((len(warped), len(detections)))
    if not warped or not detections:
        return iou
    images = stack.fill(detections)
    det_area = np.array([len(d) for d in detections], float)
    det_cols = [_column_range(d, height) for d in detections] if height else None
    for i, w in enumerate(warped):
        if w.size == 0:
            continue
        if det_cols is None:
            candidates = np.arange(len(detections))
        else:
            lo, hi = _column_range(w, height)
            candidates = np.array([j for j, (a, b) in enumerate(det_cols) if a <= hi and b >= lo], int)
            if candidates.size == 0:
                continue
        inter = images[candidates[:, None], w[None, :]].sum(axis=1)
        iou[i, candidates] = inter / (w.size + det_area[candidates] - inter)
    stack.clear(detections)
    return iou
