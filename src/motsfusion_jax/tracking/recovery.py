"""Stage 5: missing-detection recovery (MOTSFusion paper, Sec. III "Missing Detection Recovery"; MOTS mode only).

For every frame between two merged tracklets, and frame by frame beyond both
ends of every track, the object is predicted from its extrapolated 3D motion:

1. the centre (between merged tracklets, the forward prediction of the earlier
   and the backward prediction of the later blended linearly in time), a 3D box
   of the class's fixed size there, heading along the motion when the object
   moves more than ``heading_min_motion`` per frame, else along the main axis
   of its bird's-eye points (PCA);
2. a 2D box: the projected 3D box combined with the box interpolated between
   the tracklets and the previous box moved by the median flow inside it
   (released weights 0.5 / 0.4 / 0.1 for interpolated / flow / projected;
   the weights of missing terms are shared out among the others);
3. a mask from a `Segmenter`; the default, `ReconstructionSegmenter`, projects
   the object's fused 3D points posed at the frame and keeps the pixels whose
   measured depth agrees with the predicted surface (its visible part);
4. the depth check: the mask's depth taken back to 3D must lie near the
   predicted centre (median bird's-eye distance under min(``check_max``,
   ``check_factor`` x the same spread on the real detections at the tracklet
   ends); ``check_end`` at track ends).  An occluder puts the points far in
   front, so an occluded frame is not filled.

Every accepted fill carries what the tracker knew when it made it
(`confirmation.FILL_FEATURES`: frames and metres from the nearest measurement,
the prediction's standard deviation, whether a motion was extrapolated, how
much of the box the mask covers, the depth check's margin and how well the
projected box agrees with the others); the output policy turns them into the
fill's confidence (`confirmation.fill_confidence`).

At track ends the fill goes on frame by frame until the check fails, the box
leaves the image (border margins, or its aspect ratio changes by more than
``aspect_range`` against the last real box), ``max_extension`` frames have
been filled, or the sequence ends.  Tracks with fewer than
``min_track_length`` detected frames are not filled at all: a detector's
one-frame false positive would otherwise be extended into many.  Nor are
tracks none of whose 2D tracklets spans ``min_tracklet_length`` frames:
on the KITTI replay such tracks are, almost all, false-positive blobs on the
static background, one frame each, chained by the stationary fall-back of
stage 4, and filling their gaps only adds false positives (docs/tracking.md).
For the same reason a track is extended beyond an end only when the tracklet
at that end spans ``min_tracklet_length`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generator, Protocol

import cv2
import jax
import numpy as np

from ..core import apply_object_centric, box_corners, world_to_pixels
from ..host.progress import Progress, steps
from ..host.rle import pixels_to_rle
from ..host.sequence import Sequence
from .confirmation import FILL_FEATURES
from .fusion import padded_points, world_points
from .config import RecoveryConfig
from .merging import EndMotion, MergeResult
from .tracklets import Tracklet

CLASS_DIMS = {1: (1.5261, 1.6286, 3.8840), 2: (1.8, 1.0, 1.0)}  # (h, w, l) metres, KITTI averages; 1 car, 2 pedestrian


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

    def __call__(self, seq: Sequence, frame: int, box: tuple[float, float, float, float], prediction: PredictedObject) -> np.ndarray | None:
        """Column-major pixel indices of the object's visible mask, or None for no mask."""


def image_points(seq: Sequence, frame: int, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(uv, z)`` of world points seen from the left camera at ``frame`` (`core.world_to_pixels`),
    the points padded to a power of two so a few compilations serve every call."""
    n = len(world)
    uv, z = world_to_pixels(padded_points(world), seq.poses[frame].astype(np.float32), seq.calib.left_projection.astype(np.float32))
    return np.asarray(uv, np.float64)[:n], np.asarray(z, np.float64)[:n]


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
        uv, z = (np.asarray(a, np.float64) for a in _box_in_image(
            np.asarray(prediction.centre, np.float32), np.float32(prediction.heading), np.asarray(prediction.dims, np.float32),
            seq.poses[frame].astype(np.float32), seq.calib.left_projection.astype(np.float32)))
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


def _pca_heading(points: np.ndarray) -> float:
    if len(points) < 3:
        return 0.0
    bev = points[:, [0, 2]] - np.median(points[:, [0, 2]], axis=0)
    _, vecs = np.linalg.eigh(bev.T @ bev)
    main = vecs[:, -1]
    return float(np.arctan2(main[1], main[0]))


@jax.jit
def _box_in_image(centre, heading, dims, T_world_cam, P):
    """Pixels and depths of a box's corners (`core.box_corners`, `core.world_to_pixels`), one device call."""
    return world_to_pixels(box_corners(centre, heading, dims), T_world_cam, P)


def projected_box(seq: Sequence, frame: int, centre: np.ndarray, heading: float, class_id: int):
    """The 2D box of the class-size 3D box (`core.box_corners`), or None when part of it is behind the camera."""
    uv, z = (np.asarray(a, np.float64) for a in _box_in_image(  # one host copy per output: cheaper than device_get of both
        np.asarray(centre, np.float32), np.float32(heading), np.asarray(CLASS_DIMS[class_id], np.float32),
        seq.poses[frame].astype(np.float32), seq.calib.left_projection.astype(np.float32)))
    if np.any(z < 0.5):
        return None
    return (float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max()))


def flow_warped_box(seq: Sequence, box, frame_from: int, frame_to: int):
    """``box`` at ``frame_from`` moved by the median flow inside it towards ``frame_to`` (one frame)."""
    flow = seq.flow_forward(frame_from) if frame_to > frame_from else seq.flow_backward(frame_from)
    if flow is None:
        return None
    h, w = seq.image_size
    x0, y0 = int(np.clip(np.floor(box[0]), 0, w - 1)), int(np.clip(np.floor(box[1]), 0, h - 1))
    x1, y1 = int(np.clip(np.ceil(box[2]), x0 + 1, w)), int(np.clip(np.ceil(box[3]), y0 + 1, h))
    uv, ok = flow.window(y0, y1, x0, x1)
    if not ok.any():
        return None
    du, dv = np.median(uv[ok], axis=0)
    return (box[0] + du, box[1] + dv, box[2] + du, box[3] + dv)


def combine_boxes(terms: list[tuple[float, tuple | None]]):
    """Weighted mean of the boxes present; the weights of missing ones are shared out."""
    present = [(wgt, np.asarray(b, float)) for wgt, b in terms if b is not None and wgt > 0]
    if not present:
        return None
    total = sum(wgt for wgt, _ in present)
    return tuple(float(v) for v in sum(wgt * b for wgt, b in present) / total)


def _box_ok(box, seq: Sequence, reference_box, config: RecoveryConfig, at_end: bool) -> bool:
    h, w = seq.image_size
    bw, bh = box[2] - box[0], box[3] - box[1]
    if bw < 2 or bh < 2 or box[2] <= 0 or box[0] >= w or box[3] <= 0 or box[1] >= h:
        return False
    if not at_end:
        return True
    if box[0] < config.margin_x or box[2] > w - config.margin_x or box[1] < config.margin_y or box[3] > h - config.margin_y:
        return False
    ref = (reference_box[2] - reference_box[0]) / max(reference_box[3] - reference_box[1], 1e-6)
    change = (bw / bh) / max(ref, 1e-6)
    return config.min_aspect_change <= change <= config.max_aspect_change


def median_distance(seq: Sequence, frame: int, pixels: np.ndarray, centre: np.ndarray) -> float:
    """Median bird's-eye distance of a mask's 3D points (from the measured depth) to a centre."""
    pts, ok = world_points(seq, frame, pixels)
    if not ok.any():
        return np.inf
    pts = pts[ok]
    return float(np.median(np.hypot(pts[:, 0] - centre[0], pts[:, 2] - centre[2])))


@dataclass
class _Reconstruction:
    """An end (its fused points, in its reference frame) and how to pose it."""

    end: EndMotion
    track: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # extrapolated centres, turns and covariances, away from the tracklet


def _pose_points(rec: _Reconstruction, k: int, centre: np.ndarray) -> tuple[np.ndarray, float | None]:
    """The reconstruction after k extrapolated steps, its centre moved to ``centre``; and the step's heading."""
    turn = 0.0
    heading = None
    if rec.track is not None and k < len(rec.track[1]):
        turn = float(rec.track[1][k])
        centres = rec.track[0]
        if k >= 1:
            d = centres[k] - centres[k - 1]
        else:
            d = centres[1] - centres[0]
        if np.hypot(*d) > 0:
            heading = (float(np.arctan2(d[1], d[0])), float(np.hypot(*d)))
    n = len(rec.end.points)
    padded = padded_points(rec.end.points)
    padded[:n, 1] += centre[1] - rec.end.height
    # turned about the end's centre, then shifted onto the predicted centre (`core.apply_object_centric`)
    shift = np.array([centre[0] - rec.end.centre[0], centre[2] - rec.end.centre[1], turn], np.float32)
    out = apply_object_centric(shift, rec.end.centre.astype(np.float32), padded)
    return np.asarray(out, np.float64)[:n], heading


def _predicted_covariance(rec: _Reconstruction, k: int) -> tuple[np.ndarray, bool]:
    """The motion model's covariance of the centre k steps away from the end, and whether it
    comes from an extrapolated motion (else the end's own covariance: a stationary fall-back)."""
    if rec.track is not None and k < len(rec.track[2]):
        return rec.track[2][k], True
    return rec.end.covariance, False


def _box_iou(a, b) -> float:
    if a is None or b is None:
        return 0.0
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return float(inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter))


def fill_features(gap: int, reach: float, covariance: np.ndarray, moving: float, quality: tuple[float, float, float]) -> np.ndarray:
    """One fill's `FILL_FEATURES` (``quality``: `Recoverer.attempt`'s visible, check and agreement)."""
    sigma = float(np.sqrt(max(np.trace(covariance), 0.0) / 2))
    out = np.array([gap, reach, sigma, moving, *quality], np.float64)
    assert len(out) == len(FILL_FEATURES)
    return out


def _predicted_centre(rec: _Reconstruction, k: int) -> np.ndarray:
    if rec.track is not None and k < len(rec.track[0]):
        bev = rec.track[0][k]
    else:
        bev = rec.end.centre  # no motion: stationary
    return np.array([bev[0], rec.end.height, bev[1]])


class Recoverer:
    """Fills missing detections of merged tracks (offline) or of the current frame (online)."""

    def __init__(self, seq: Sequence, tracklets: list[Tracklet], merge: MergeResult, config: RecoveryConfig | None = None,
                 segmenter: Segmenter | None = None):
        self.seq, self.merge, self.config = seq, merge, config or RecoveryConfig()
        c = self.config
        self.segmenter = segmenter or ReconstructionSegmenter(c.depth_tolerance, c.relative_tolerance, c.min_visible)
        self.by_id = {tr.id: tr for tr in tracklets}
        self._recs: dict[tuple[int, str], _Reconstruction] = {}

    def reconstruction(self, tid: int, side: str) -> _Reconstruction | None:
        key = (tid, side)
        if key not in self._recs:
            ends = self.merge.ends.get(tid)
            if ends is None:
                return None
            end = getattr(ends, side)
            self._recs[key] = _Reconstruction(end, self.merge.extrapolations.get(key))
        return self._recs[key]

    def predict(self, rec: _Reconstruction, k: int, class_id: int, frame: int, limit: float,
                centre: np.ndarray | None = None) -> PredictedObject:
        centre = _predicted_centre(rec, k) if centre is None else centre
        points, motion = _pose_points(rec, k, centre)
        if motion is not None and motion[1] > self.config.heading_min_motion:
            heading = motion[0]
        else:
            heading = _pca_heading(points)
        return PredictedObject(frame, class_id, centre, heading, points, limit)

    def attempt(self, prediction: PredictedObject, terms: list[tuple[float, tuple | None]], reference_box, at_end: bool):
        """(box, pixels or None, quality or None): the combined box, the accepted mask and its
        quality ``(visible, check, agreement)``: the mask's share of the box, the depth check's
        distance over its limit, and the IoU of the projected 3D box with the other terms' box."""
        c = self.config
        projected = projected_box(self.seq, prediction.frame, prediction.centre, prediction.heading, prediction.class_id)
        box = combine_boxes(terms + [(c.weight_projected, projected)])
        if box is None or not _box_ok(box, self.seq, reference_box, c, at_end):
            return None, None, None
        h, w = self.seq.image_size
        box = (max(box[0], 0.0), max(box[1], 0.0), min(box[2], w - 1.0), min(box[3], h - 1.0))
        pixels = self.segmenter(self.seq, prediction.frame, box, prediction)
        if pixels is None or len(pixels) <= c.min_mask_area:
            return box, None, None
        distance = median_distance(self.seq, prediction.frame, pixels, prediction.centre)
        if distance >= prediction.limit:
            return box, None, None
        return box, pixels, (box_share(pixels, box), distance / prediction.limit, _box_iou(projected, combine_boxes(terms)))

    def _spread_limit(self, *ends: EndMotion) -> float:
        c = self.config
        spread = max(max(e.spread for e in ends), c.min_spread)
        return min(c.check_max, c.check_factor * spread)

    def fill_gap(self, earlier: Tracklet, later: Tracklet) -> Generator[int, None, list]:
        """Frames strictly between two merged tracklets that pass the check, as a job of `run_in_frame_order`:
        it yields each frame before it reads that frame's inputs, and returns its entries
        ``[(frame, box, pixels, centre, features)]`` (`fill_features`)."""
        c = self.config
        rec_a, rec_b = self.reconstruction(earlier.id, "end"), self.reconstruction(later.id, "start")
        if rec_a is None or rec_b is None:
            return []
        limit = self._spread_limit(rec_a.end, rec_b.end)
        a, b = earlier.end, later.start
        box_a, box_b = np.asarray(earlier.boxes[-1]), np.asarray(later.boxes[0])
        prev = tuple(box_a)
        out = []
        for f in range(a + 1, b):
            yield f
            w = (f - a) / (b - a)
            ca = _predicted_centre(rec_a, f - rec_a.end.frame)
            cb = _predicted_centre(rec_b, rec_b.end.frame - f)
            centre = (1 - w) * ca + w * cb
            near, k = (rec_a, f - rec_a.end.frame) if w <= 0.5 else (rec_b, rec_b.end.frame - f)
            pred = self.predict(near, k, earlier.class_id, f, limit, centre)
            interp = tuple((1 - w) * box_a + w * box_b)
            warped = flow_warped_box(self.seq, prev, f - 1, f)
            box, pixels, quality = self.attempt(pred, [(c.weight_interpolated, interp), (c.weight_flow, warped)], box_a, at_end=False)
            prev = box if box is not None else interp
            if pixels is not None:
                cov_a, moving_a = _predicted_covariance(rec_a, f - rec_a.end.frame)
                cov_b, moving_b = _predicted_covariance(rec_b, rec_b.end.frame - f)
                nearest = rec_a.end.centre if f - a <= b - f else rec_b.end.centre
                features = fill_features(min(f - a, b - f), float(np.hypot(*(pred.centre[[0, 2]] - nearest))),
                                         (1 - w) ** 2 * cov_a + w ** 2 * cov_b, (1 - w) * moving_a + w * moving_b, quality)
                out.append((f, box, pixels, pred.centre, features))
        return out

    def extend_one(self, tracklet: Tracklet, frame_from: int, frame_to: int, prev_box, reference_box):
        """One frame beyond a track's end (or before its start), from ``frame_from`` next to it:
        (box, pixels or None, predicted centre, `fill_features` or None)."""
        rec = self.reconstruction(tracklet.id, "end" if frame_to > frame_from else "start")
        k = abs(frame_to - rec.end.frame)
        pred = self.predict(rec, k, tracklet.class_id, frame_to, self.config.check_end)
        warped = flow_warped_box(self.seq, prev_box, frame_from, frame_to)
        box, pixels, quality = self.attempt(pred, [(self.config.weight_flow, warped)], reference_box, at_end=True)
        if pixels is None:
            return box, None, pred.centre, None
        cov, moving = _predicted_covariance(rec, k)
        gap = abs(frame_to - (tracklet.end if frame_to > frame_from else tracklet.start))
        features = fill_features(gap, float(np.hypot(*(pred.centre[[0, 2]] - rec.end.centre))), cov, float(moving), quality)
        return box, pixels, pred.centre, features

    def fill_entry(self, frame: int, box, pixels: np.ndarray, centre: np.ndarray, features: np.ndarray) -> tuple:
        """The fill entry `as_tracklet` takes, of what `extend_one` returned (the mask as its RLE)."""
        h, w = self.seq.image_size
        return frame, box, pixels_to_rle(pixels, h, w), centre, features

    def extend(self, tracklet: Tracklet, forward: bool) -> Generator[int, None, list]:
        """Frame by frame beyond a track's end (``forward``) or before its start, until a stop rule; a job
        of `run_in_frame_order` like `fill_gap` (its frames go down when not ``forward``)."""
        if not self.config.extends(tracklet) or self.reconstruction(tracklet.id, "end" if forward else "start") is None:
            return []
        step = 1 if forward else -1
        f = tracklet.end if forward else tracklet.start
        prev = reference = tracklet.boxes[-1] if forward else tracklet.boxes[0]
        out = []
        for _ in range(self.config.max_extension):
            g = f + step
            if g < 0 or g >= self.seq.num_frames:
                break
            yield g
            box, pixels, centre, features = self.extend_one(tracklet, f, g, prev, reference)
            if pixels is None:
                break
            out.append((g, box, pixels, centre, features))
            prev, f = box, g
        return out


def run_in_frame_order(jobs: list[Generator[int, None, list]], descending: bool = False) -> list:
    """Run generator jobs side by side, always advancing the one whose next frame comes first (ties in
    job order), so that the frames' inputs are read in one sweep (and decoded ahead, once) instead of
    once per job; each job's return value, in job order.  A job's result does not depend on the others."""
    import heapq

    results: list = [None] * len(jobs)
    waiting: list[tuple[int, int]] = []

    def advance(i: int) -> None:
        try:
            frame = next(jobs[i])
        except StopIteration as done:
            results[i] = done.value
        else:
            heapq.heappush(waiting, (-frame if descending else frame, i))

    for i in range(len(jobs)):
        advance(i)
    while waiting:
        advance(heapq.heappop(waiting)[1])
    return results


def as_tracklet(new_id: int, class_id: int, entries) -> Tracklet:
    """A recovered tracklet of fill entries ``(frame, box, mask, centre, features)``, each with its 3D box
    after them where box evidence made it (`boxes.BoxRecoverer`)."""
    tr = Tracklet(new_id, class_id, recovered=True)
    for frame, box, pixels, centre, features, *box3d in sorted(entries, key=lambda e: e[0]):
        if box3d:
            tr.boxes3d.append(box3d[0])
        tr.frames.append(frame)
        tr.fill_features.append(features)
        tr.centres.append([float(v) for v in centre])
        tr.boxes.append(tuple(float(v) for v in box))
        tr.scores.append(0.0)
        tr.detections.append(-1)
        tr.masks.append(pixels)
    return tr


def recover(seq: Sequence, tracklets: list[Tracklet], merge: MergeResult, config: RecoveryConfig | None = None,
            segmenter: Segmenter | None = None, progress: Progress = False) -> list[Tracklet]:
    """Offline stage 5: recovered detections as new tracklets (``recovered=True``), added to ``merge.track_of``.

    ``progress`` (`host.progress.steps`) follows its two sweeps over the frames."""
    rec = Recoverer(seq, tracklets, merge, config, segmenter)
    by_id = rec.by_id
    h, w = seq.image_size
    next_id = max((tr.id for tr in tracklets), default=0) + 1
    chains = [chain for chain in merge.chains() if rec.config.fills([by_id[t] for t in chain])]
    # every gap and end of every chain is a job; the jobs going forward run in one sweep up the
    # sequence's frames, those going back (before a track's start) in one sweep down
    forward = [(index, rec.fill_gap(by_id[a], by_id[b])) for index, chain in enumerate(chains) for a, b in zip(chain, chain[1:])]
    forward += [(index, rec.extend(by_id[chain[-1]], forward=True)) for index, chain in enumerate(chains)]
    backward = [(index, rec.extend(by_id[chain[0]], forward=False)) for index, chain in enumerate(chains)]
    entries: list[list] = [[] for _ in chains]
    sweeps = [(forward, False), (backward, True)]
    for jobs, descending in steps(sweeps, desc=f"recovery {seq.name}", unit="sweep", progress=progress, leave=False):
        for (index, _), found in zip(jobs, run_in_frame_order([job for _, job in jobs], descending)):
            entries[index] += found
    out = []
    for index, chain in enumerate(chains):
        if not entries[index]:
            continue
        found = [(f, b, pixels_to_rle(p, h, w), c, x) for f, b, p, c, x in entries[index]]
        tr = as_tracklet(next_id, by_id[chain[0]].class_id, found)
        merge.track_of[tr.id] = merge.track_of[chain[0]]
        out.append(tr)
        next_id += 1
    return out
