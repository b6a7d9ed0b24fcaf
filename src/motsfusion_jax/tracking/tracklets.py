"""Stage 1: short 2D tracklets from flow-warped masks (MOTSFusion paper, Sec. III "2D Tracklet Generation"; docs/tracking.md).

For each class separately: drop detections under the class score threshold
and masks of ``min_mask_area`` pixels or fewer; warp every active tracklet's
last mask into the current frame by forward-splatting its pixels with the
optical flow; Hungarian assignment on mask IoU, rejecting pairs under the
class's IoU threshold (and, when the class has a ``max_depth_change``, pairs
whose masks' median measured depths differ by more than that fraction: a
tracklet does not take over a neighbour it overlaps at another depth);
unassigned detections start tracklets, unassigned tracklets end.  Online:
frame t reads only frames t-1 and t.

Masks are handled as sorted column-major pixel-index sets decoded straight
from the RLE runs, so a mask costs O(its area), never O(image).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..host.formats.mots import CAR, PEDESTRIAN
from ..host.masks import MaskStack, mask_iou
from ..host.progress import Progress, steps
from ..host.rle import mask_area, rle_pixels
from ..host.sequence import Flow, Sequence
from .config import TrackletConfig

CLASSES = (CAR, PEDESTRIAN)


@dataclass
class Tracklet:
    """One object's run of consecutive detections."""

    id: int
    class_id: int
    frames: list[int] = field(default_factory=list)
    masks: list[str] = field(default_factory=list)  # RLE strings
    scores: list[float] = field(default_factory=list)
    boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    detections: list[int] = field(default_factory=list)  # index of each entry in its frame's Detections
    pixels: np.ndarray | None = None  # the last mask, column-major pixel indices
    depth: float = float("nan")  # the last mask's median measured depth (only with a depth-change test)
    recovered: bool = False  # made by stage 5 (missing-detection recovery), not by a detector
    centres: list = field(default_factory=list)  # recovered only: the predicted world centre of each frame
    fill_features: list = field(default_factory=list)  # recovered only: each frame's `confirmation.FILL_FEATURES`
    #: box evidence only: each entry's 3D box (h, w, l, x, y, z, rotation_y) in its frame's left colour camera
    boxes3d: list = field(default_factory=list)

    @property
    def start(self) -> int:
        return self.frames[0]

    @property
    def end(self) -> int:
        return self.frames[-1]

    def area(self, i: int) -> float:
        """How much of the image entry ``i`` covers: its mask's pixels, or its box's without a mask."""
        if self.masks[i] is not None:
            return float(mask_area(self.masks[i]))
        x1, y1, x2, y2 = self.boxes[i]
        return float(max(x2 - x1, 0.0) * max(y2 - y1, 0.0))

    def add(self, frame: int, detection) -> None:
        """Append one of `filtered_detections`' entries."""
        _, score, box, mask, pixels, index = detection
        self.frames.append(frame)
        self.detections.append(index)
        self.masks.append(mask)
        self.scores.append(score)
        self.boxes.append(tuple(float(v) for v in box))
        self.pixels = pixels


def flow_targets(pixels: np.ndarray, flow: Flow, height: int, width: int, *, require_valid: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Where the flow carries each pixel (nearest pixel), in input order.

    Returns the column-major target indices and which targets are inside the
    image (and, with ``require_valid``, have a valid flow at their source).
    Invalid flow is zero, so without ``require_valid`` such pixels stay put.
    """
    cols, rows = np.divmod(pixels.astype(np.int32), np.int32(height))
    at = rows * np.int32(width) + cols  # row-major index into the flow arrays
    uv, valid = flow.at(at)
    r = np.rint(uv[:, 1] + rows).astype(np.int32)
    c = np.rint(uv[:, 0] + cols).astype(np.int32)
    # one unsigned comparison per axis rejects both sides of the image
    ok = (r.view(np.uint32) < height) & (c.view(np.uint32) < width)
    if require_valid:
        ok &= valid
    return (c.astype(np.int64) * height + r), ok


def warp_pixels(pixels: np.ndarray, flow: Flow | None, height: int, width: int, stamp: np.ndarray | None = None) -> np.ndarray:
    """Forward-splat a mask's pixels with the flow (nearest pixel); invalid flow (zero) keeps the pixel.

    Returns the distinct target pixels (column-major indices, unordered).
    ``stamp`` is an optional reusable int64 buffer of ``height * width``
    entries that makes removing duplicates O(n) instead of a sort.
    """
    if flow is None or pixels.size == 0:
        return pixels
    targets, inside = flow_targets(pixels, flow, height, width)
    targets = targets[inside]
    if stamp is None:
        return np.unique(targets)
    order = np.arange(targets.size, dtype=np.int64)
    stamp[targets] = order
    return targets[stamp[targets] == order]  # keeps one of each pixel


def filtered_detections(seq: Sequence, t: int, config: TrackletConfig):
    """This frame's usable detections: ``(class, score, box, rle, pixels, index in the frame)``."""
    dets = seq.detections(t)
    out = []
    for j in range(len(dets)):
        c = int(dets.class_ids[j])
        if c not in CLASSES or dets.scores[j] < config.score_threshold[c]:
            continue
        pixels = rle_pixels(dets.masks[j])
        if pixels.size <= config.min_mask_area:
            continue
        out.append((c, float(dets.scores[j]), tuple(dets.boxes[j]), dets.masks[j], pixels, j))
    return out


def mask_depths(seq: Sequence, t: int, pixel_sets: list[np.ndarray]) -> np.ndarray:
    """The median measured depth of each mask of frame t (NaN where none of its pixels has one)."""
    out = np.full(len(pixel_sets), np.nan)
    depth = seq.depth(t)
    if depth is None:
        return out
    h, w = seq.image_size
    for j, px in enumerate(pixel_sets):
        cols, rows = np.divmod(px, h)
        z, valid = depth.at(rows * w + cols)
        d = z[valid & (z > 0)]
        if d.size:
            out[j] = float(np.median(d))
    return out


def depth_consistent(track_depths: np.ndarray, det_depths: np.ndarray, bound: float) -> np.ndarray:
    """(tracks, detections) bool: the detection's median depth within ``bound`` (a fraction) of the
    tracklet's; a pair without a depth on either side passes."""
    change = np.abs(det_depths[None, :] - track_depths[:, None]) / track_depths[:, None]
    return ~(change > bound)


class TrackletBuilder:
    """Stage 1 one frame at a time: `step` frames 0, 1, ... in turn, then `finish`.

    `build_tracklets` runs it over a whole sequence; `fusion.fuse_with_tracklets`
    interleaves it with fusion, so both stages read each frame's inputs while they
    are decoded (in memory bounded by a few frames).
    """

    def __init__(self, seq: Sequence, config: TrackletConfig | None = None):
        self.seq, self.config = seq, config or TrackletConfig()
        height, width = seq.image_size
        self.stack = MaskStack(height * width)
        self.stamp = np.zeros(height * width, np.int64)
        self.finished: list[Tracklet] = []
        self.active: list[Tracklet] = []  # the tracklets that reached the last frame stepped
        self.next_id = 1

    def step(self, t: int) -> None:
        """Associate frame t's detections (frames 0 .. t-1 stepped before)."""
        seq, config = self.seq, self.config
        height, width = seq.image_size
        detections = filtered_detections(seq, t, config)
        flow = seq.flow_forward(t - 1) if t > 0 and self.active else None
        still_active: list[Tracklet] = []
        for c in CLASSES:
            tracks = [tr for tr in self.active if tr.class_id == c]
            dets = [d for d in detections if d[0] == c]
            warped = [warp_pixels(tr.pixels, flow, height, width, self.stamp) for tr in tracks]
            iou = mask_iou(warped, [d[4] for d in dets], self.stack, height)
            bound = config.max_depth_change[c]
            # the depth test (a finite bound): the detections' median depths, None without the test
            det_depths = mask_depths(seq, t, [d[4] for d in dets]) if np.isfinite(bound) and dets else None
            if det_depths is not None and tracks:
                # a tracklet does not take over a detection at another depth (a neighbour it overlaps)
                iou = np.where(depth_consistent(np.array([tr.depth for tr in tracks]), det_depths, bound), iou, 0.0)
            matched_tracks, matched_dets = set(), set()
            if iou.size:
                rows, cols = linear_sum_assignment(-iou)
                for i, j in zip(rows, cols):
                    if iou[i, j] > 0 and iou[i, j] >= config.iou_threshold[c]:
                        tracks[i].add(t, dets[j])
                        if det_depths is not None:
                            tracks[i].depth = det_depths[j]
                        matched_tracks.add(i)
                        matched_dets.add(j)
            for i, tr in enumerate(tracks):
                if i in matched_tracks:
                    still_active.append(tr)
                else:
                    tr.pixels = None  # an ended tracklet's last mask is not warped again
                    self.finished.append(tr)
            for j, d in enumerate(dets):
                if j not in matched_dets:
                    tr = Tracklet(self.next_id, c)
                    self.next_id += 1
                    tr.add(t, d)
                    if det_depths is not None:
                        tr.depth = det_depths[j]
                    still_active.append(tr)
        self.active = still_active

    def finish(self) -> list[Tracklet]:
        """Every tracklet, in order of its first frame."""
        for tr in self.active:
            tr.pixels = None  # release the last masks' index sets (ended tracklets released theirs in `step`)
        self.finished.extend(self.active)
        self.active = []
        return sorted(self.finished, key=lambda tr: (tr.start, tr.id))


def build_tracklets(seq: Sequence, config: TrackletConfig | None = None, *, progress: Progress = False) -> list[Tracklet]:
    """Stage 1 over a whole sequence; tracklets in order of their first frame (``progress``: `host.progress.steps`)."""
    builder = TrackletBuilder(seq, config)
    for t in steps(range(seq.num_frames), desc=f"2D tracklets {seq.name}", unit="frame", progress=progress):
        builder.step(t)
    return builder.finish()
