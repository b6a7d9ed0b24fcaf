"""The segmenter seam: a mask for a recovered detection (stage 5), given what the tracker predicts of the object.

A `Segmenter` is any callable ``(seq, frame, box, prediction) -> pixels or None``; plug a box-to-mask
network in here.  Two need no network: `ReconstructionSegmenter` (depth evidence: the object's own
fused points, posed at the frame, checked against the measured depth) and `BoxSilhouetteSegmenter`
(box evidence: the predicted 3D box's silhouette less what the depth map shows in front of it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from ..host.sequence import Sequence  # noqa: F401 (the segmenter's first argument)
from .geometry import image_points, project_boxes


@dataclass
class PredictedObject:
    """The object as predicted at one frame (world coordinates)."""

    frame: int
    class_id: int
    centre: np.ndarray  # (3,) x, y, z
    heading: float  # bird's-eye angle of the box's length axis (atan2(dz, dx))
    points: np.ndarray  # (n, 3) its fused points, posed at this frame (none under box evidence)
    limit: float  # the depth check's distance (metres)
    dims: np.ndarray | None = None  # (h, w, l) metres of its measured 3D box (box evidence), else None


class Segmenter(Protocol):
    """Box to mask: plug a box-to-mask network in here instead of the reconstruction."""

    def __call__(self, seq: "Sequence", frame: int, box: tuple[float, float, float, float], prediction: PredictedObject) -> np.ndarray | None:
        """Column-major pixel indices of the object's visible mask, or None for no mask."""


def crop_pixels(visible: np.ndarray, x0: int, y0: int, height: int) -> np.ndarray | None:
    """Column-major image pixel indices (sorted) of a crop's true pixels, the crop's corner at column ``x0``,
    row ``y0`` of an image ``height`` rows tall; None where there are none."""
    rows, cols = np.nonzero(visible)
    if rows.size == 0:
        return None
    return np.sort((cols + x0).astype(np.int64) * height + (rows + y0))


def box_share(pixels: np.ndarray, box) -> float:
    """How much of a 2D box ``(x1, y1, x2, y2)`` a mask of these pixels covers (at most 1): a fill's ``visible``."""
    return min(len(pixels) / max((box[2] - box[0] + 1) * (box[3] - box[1] + 1), 1.0), 1.0)


@dataclass(frozen=True)
class ReconstructionSegmenter:
    """The mask from the object's own fused 3D points, no network.

    The posed points are projected and splatted (at least ``splat`` pixels of
    radius, more where the projected points lie further apart; the nearest
    depth wins); pixels whose measured depth agrees with that predicted
    surface within ``tolerance`` are the visible part; small holes are closed.
    Fewer than ``min_visible`` of the splatted pixels with a measured depth
    agreeing means the object is hidden: no mask.  Pixels without a measured
    depth (sparse LiDAR) are kept when the object is visible.
    """

    depth_tolerance: float = 1.0
    relative_tolerance: float = 0.05
    min_visible: float = 0.5
    splat: int = 2
    close: int = 5

    def __call__(self, seq, frame, box, prediction):
        if len(prediction.points) == 0:
            return None
        h, w = seq.image_size
        uv, z = image_points(seq, frame, prediction.points)
        front = z > 0.5
        if not front.any():
            return None
        uv, z = np.rint(uv[front]).astype(np.int64), z[front]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        uv, z = uv[inside], z[inside]
        if len(z) == 0:
            return None
        # the splat grows with the spacing of the projected points (a near car has few points per pixel)
        spread = (np.ptp(uv[:, 0]) + 1) * (np.ptp(uv[:, 1]) + 1)
        splat = int(np.clip(np.ceil(np.sqrt(spread / len(uv))), self.splat, 4 * self.splat + 4))
        close = max(self.close, 2 * splat + 1)
        pad = splat + close
        x0, y0 = max(uv[:, 0].min() - pad, 0), max(uv[:, 1].min() - pad, 0)
        x1, y1 = min(uv[:, 0].max() + pad + 1, w), min(uv[:, 1].max() + pad + 1, h)
        predicted = np.full((y1 - y0, x1 - x0), np.inf, np.float32)
        np.minimum.at(predicted, (uv[:, 1] - y0, uv[:, 0] - x0), z.astype(np.float32))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * splat + 1, 2 * splat + 1))
        finite = np.isfinite(predicted)
        surface = cv2.erode(np.where(finite, predicted, 1e9).astype(np.float32), kernel)  # min filter: nearest depth
        hit = surface < 1e8
        depth = seq.depth(frame)
        if depth is None:
            return None
        measured, has = depth.window(y0, y1, x0, x1)
        has = has & (measured > 0)
        tol = self.depth_tolerance + self.relative_tolerance * surface
        agree = hit & has & (np.abs(measured - surface) < tol)
        checked = hit & has
        if checked.sum() == 0 or agree.sum() < self.min_visible * checked.sum():
            return None
        visible = agree | (hit & ~has)
        visible = cv2.morphologyEx(visible.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((close, close), np.uint8)).astype(bool)
        visible &= ~(has & ~agree & hit)  # closing never brings back a pixel that shows something else
        return crop_pixels(visible, x0, y0, h)


@dataclass(frozen=True)
class BoxSilhouetteSegmenter:
    """The mask of a predicted 3D box (box evidence), no network.

    The box's silhouette is the convex hull of its projected corners (exact for
    a box wholly in front of the camera); a pixel whose measured depth, median
    filtered over ``median`` x ``median`` pixels (a stereo map's noise would
    otherwise punch holes in a far object's mask), lies in front of the box's
    nearest corner by more than ``depth_tolerance + relative_tolerance`` x that
    corner's depth shows an occluder and is left out.  Without a depth map the
    silhouette is kept whole (the output gives a pixel that a detection's mask
    also claims to the detection).  No mask for a prediction without a box
    size, or with a corner behind the camera.
    """

    depth_tolerance: float = 1.0
    relative_tolerance: float = 0.05
    median: int = 5  # 1 (none), 3 or 5: the kernels OpenCV's median filter takes for float images

    def __call__(self, seq, frame, box, prediction):
        if prediction.dims is None:
            return None
        uv, z = (a[0] for a in project_boxes(seq, [frame], np.asarray(prediction.centre)[None], np.array([prediction.heading]),
                                             np.asarray(prediction.dims)[None])[:2])
        if np.any(z < 0.5):
            return None
        h, w = seq.image_size
        x0, y0 = max(int(np.floor(uv[:, 0].min())), 0), max(int(np.floor(uv[:, 1].min())), 0)
        x1, y1 = min(int(np.ceil(uv[:, 0].max())) + 1, w), min(int(np.ceil(uv[:, 1].max())) + 1, h)
        if x1 <= x0 or y1 <= y0:
            return None
        silhouette = np.zeros((y1 - y0, x1 - x0), np.uint8)
        hull = cv2.convexHull(np.rint((uv - (x0, y0)) * 16).astype(np.int32))  # 4 bits of sub-pixel precision
        cv2.fillConvexPoly(silhouette, hull, 1, cv2.LINE_8, 4)
        visible = silhouette.astype(bool)
        depth = seq.depth(frame)
        if depth is not None:
            measured, has = depth.window(y0, y1, x0, x1)
            measured = measured.astype(np.float32)
            has = has & (measured > 0)
            if self.median > 1:  # a pixel without a measurement counts as far: it hides nothing
                measured = cv2.medianBlur(np.where(has, measured, np.float32(1e4)), self.median)
            nearest = float(z.min())
            visible &= ~(has & (measured < nearest - self.depth_tolerance - self.relative_tolerance * nearest))
        return crop_pixels(visible, x0, y0, h)
