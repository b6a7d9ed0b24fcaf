"""Depth evidence, the paper's: each object measured by the pixels of its masks through the depth map,
followed from frame to frame by the optical flow (MOTSFusion Sec. III; docs/tracking.md).

* Stage 1 (`DepthEvidence.detections`, ``association``): detections under the class's score threshold and masks
  of ``min_mask_area`` pixels or fewer dropped; every tracklet's last mask forward-splatted by the flow into
  the frame, Hungarian assignment on mask IoU, pairs under the class's IoU threshold rejected (and, where the
  class has a ``max_depth_change``, pairs whose masks' median measured depths differ by more than that fraction:
  a tracklet does not take over a neighbour it overlaps at another depth).  Masks are sorted column-major
  pixel-index sets decoded straight from the RLE runs, so a mask costs O(its area), never O(image).
* Stage 3 (``pair_points``, ``padded``, ``information``): the pixels of the mask at t+1 whose flow
  predecessor lies in the mask at t, those with a depth in both frames, at most ``max_points`` sampled, back
  to the world; the Local Outlier Factor filter in chunks of pairs, each chunk scored on a worker thread while
  the next pairs are gathered.  A centre is the median of its frame's filtered points; its covariance the depth
  model's (``[fusion] depth_model``, `core.depth_model`).
* Stage 5 (`DepthRecoverer`): the object's fused points posed at the predicted centre, a mask from a
  `segmenters.Segmenter` (`segmenters.ReconstructionSegmenter` by default) and the depth check.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Generator

import numpy as np

from ...core import apply_object_centric, bucket, lof_inlier_mask
from ...core.depth_model import depth_model, residual_information
from ...host.masks import MaskStack, mask_iou
from ...host.progress import Progress, steps
from ...host.rle import pixels_to_rle, rle_pixels
from ...host.sequence import Depth, Flow, Sequence
from ..config import FusionConfig, RecoveryConfig, TrackerConfig, TrackletConfig
from ..geometry import (Reconstruction, box_iou, gap_frames, median_point, padded_points, position_covariances, predicted_centre, predicted_covariance,
                        project_boxes, world_points, world_points_of)
from ..records import CLASSES, Detection, EndMotion, FillEntry, MergeResult, PairToFit, Tracklet, TrackletMotion, fill_features
from ..segmenters import PredictedObject, ReconstructionSegmenter, Segmenter, box_share

PAIR_BUCKET = 256  # pairs are padded to a power of two, at least this: a few compilations serve every sequence
LOF_CHUNK = 64  # pairs scored by LOF per call (memory: chunk x points^2)
#: the online mode's pairs and LOF chunks of a frame are padded to a power of two, at least these: a few compiled
#: shapes serve every frame (a pair's fit and a set's inliers do not depend on the padding, `gather_and_filter`)
STREAM_PAIRS, STREAM_LOF = 64, 8
WORLD_BATCH_POINTS = 16384  # `iter_pair_points` back-projects the pairs of consecutive frames together, about this many points a call
CLASS_DIMS = {1: (1.5261, 1.6286, 3.8840), 2: (1.8, 1.0, 1.0)}  # (h, w, l) metres, KITTI averages; 1 car, 2 pedestrian


@dataclass(frozen=True, eq=False)
class MaskDetection(Detection):
    """A detection with what depth evidence measures of it: its mask's pixels and their median depth."""

    pixels: np.ndarray = field(default=None)  # column-major pixel indices of the mask
    depth: float = float("nan")  # the mask's median measured depth (only where the class has a depth-change test)


class DepthEvidence:
    """The paper's evidence on one sequence (module docstring; the `evidence.Evidence` protocol)."""

    name = "depth"
    whole_objects = False
    claim_frames = 0
    masks = True
    amodal_fills = False

    def __init__(self, seq: Sequence, config: TrackerConfig, models):
        self.seq, self.config, self.models = seq, config, models
        self.fusion = config.fusion
        self.fit_config = config.fusion.fit
        h, w = seq.image_size
        self.stack = MaskStack(h * w)
        self.warp_stamp = np.zeros(h * w, np.int64)  # `warp_pixels`' scratch space
        self.pair_stamp = np.zeros(h * w, bool)  # `correspondences`' scratch space
        self.frames = FrameCache(seq)  # the depth masks of the last few frames, read once for both their pairs
        self.last: dict[int, MaskDetection] = {}  # each active tracklet's last detection

    # ---------------------------------------------------------------- stage 1
    def detections(self, t: int) -> list[MaskDetection]:
        config = self.config.tracklets
        found = filtered_detections(self.seq, t, config)
        for c in CLASSES:  # the depth test's medians, for the classes that have one
            mine = [j for j, d in enumerate(found) if d.class_id == c]
            if np.isfinite(config.max_depth_change[c]) and mine:
                for j, z in zip(mine, mask_depths(self.seq, t, [found[j].pixels for j in mine])):
                    found[j] = dataclasses.replace(found[j], depth=z)
        return found

    def association(self, t: int, tracklets: list[Tracklet], detections: list[MaskDetection]) -> tuple[np.ndarray, np.ndarray]:
        """Minus the IoU of each tracklet's last mask, moved by the flow from t - 1, with each detection's."""
        h, w = self.seq.image_size
        flow = self.seq.flow_forward(t - 1) if t > 0 else None
        warped = [warp_pixels(self.last[tr.id].pixels, flow, h, w, self.warp_stamp) for tr in tracklets]
        iou = mask_iou(warped, [d.pixels for d in detections], self.stack, h)
        c = detections[0].class_id
        bound = self.config.tracklets.max_depth_change[c]
        if np.isfinite(bound):  # a tracklet does not take over a detection at another depth (a neighbour it overlaps)
            consistent = depth_consistent(np.array([self.last[tr.id].depth for tr in tracklets]), np.array([d.depth for d in detections]),
                                          bound)
            iou = np.where(consistent, iou, 0.0)
        return -iou, (iou > 0) & (iou >= self.config.tracklets.iou_threshold[c])

    def added(self, tracklet: Tracklet, t: int, detection: MaskDetection) -> None:
        self.last[tracklet.id] = detection

    def released(self, tracklet: Tracklet) -> None:
        self.last.pop(tracklet.id, None)  # an ended tracklet's last mask is not warped again

    # ---------------------------------------------------------------- stage 3
    def pair_points(self, groups: Iterable[tuple[int, list]], singles: dict[int, np.ndarray]) -> Iterator[PairToFit]:
        return iter_pair_points(self.seq, self.fusion, groups, singles, self.frames, self.pair_stamp)

    def padded(self, pairs: Iterable[PairToFit], streaming: bool = False):
        if not streaming:
            return gather_and_filter(pairs, self.fusion)
        pairs = list(pairs)
        lof = sum(len(p.points_t) > self.fusion.lof.min_points for p in pairs)
        return gather_and_filter(pairs, self.fusion, min(bucket(max(lof, 1), STREAM_LOF), LOF_CHUNK), STREAM_PAIRS)

    def information(self, pairs: list[PairToFit], src: np.ndarray, dst: np.ndarray, inliers: np.ndarray) -> np.ndarray | None:
        return point_information(self.seq, pairs, src, dst, inliers, self.fusion, self.models.depth)

    def centre_covariances(self, motions: list[TrackletMotion], starts: list[tuple[Tracklet, np.ndarray]] = (),
                           ends_only: bool = False) -> np.ndarray:
        """The depth model's covariance at every finite centre (``ends_only``: at each motion's last), and at
        ``starts``' first-frame centres, in one call."""
        finite = [(mo, np.flatnonzero(np.all(np.isfinite(mo.centres), axis=1))) for mo in motions]
        entries = [(mo, int(j)) for mo, js in finite for j in (js[-1:] if ends_only else js)]
        frames = [mo.frames[j] for mo, j in entries] + [tr.start for tr, _ in starts]
        centres = np.array([mo.centres[j] for mo, j in entries] + [c for _, c in starts]).reshape(-1, 3)
        cov = position_covariances(self.seq, frames, centres, self.models.depth)
        for k, (mo, j) in enumerate(entries):
            mo.centre_covariance[j] = cov[k]
        return cov[len(entries):]

    def first_centre(self, tracklet: Tracklet, points: np.ndarray) -> np.ndarray | None:
        return median_point(points) if len(points) else None

    def whole_object(self, tracklet: Tracklet) -> bool:
        return False

    # ---------------------------------------------------------------- stage 5
    def recoverer(self, tracklets: list[Tracklet], merge: MergeResult, config: RecoveryConfig,
                  segmenter: Segmenter | None = None) -> "DepthRecoverer":
        return DepthRecoverer(self.seq, merge, config, segmenter)


def filtered_detections(seq: Sequence, t: int, config: TrackletConfig) -> list[MaskDetection]:
    """This frame's usable detections: a tracked class, at least the class's score, a mask of more than
    ``min_mask_area`` pixels."""
    dets = seq.detections(t)
    out = []
    for j in range(len(dets)):
        c = int(dets.class_ids[j])
        if c not in CLASSES or dets.scores[j] < config.score_threshold[c]:
            continue
        pixels = rle_pixels(dets.masks[j])
        if pixels.size <= config.min_mask_area:
            continue
        out.append(MaskDetection(j, c, float(dets.scores[j]), tuple(dets.boxes[j]), dets.masks[j], pixels=pixels))
    return out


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


class FrameCache:
    """What `iter_pair_points` reads of a frame, kept for the last few frames (pairs are visited in frame order);
    ``kept`` holds the depth maps read since `release` (the frames whose points are not back-projected yet)."""

    def __init__(self, seq: Sequence, size: int = 3):
        self.seq, self.size, self.has_depth, self.depths, self.kept = seq, size, {}, {}, {}

    def depth(self, t: int) -> Depth | None:
        """Frame t's depth map (None without one), kept until `release`."""
        self._read(t)
        return self.depths[t]

    def depth_mask(self, t: int) -> np.ndarray:
        """Which pixels of frame t have a depth, flat in column-major order (the masks' pixel order)."""
        self._read(t)
        return self.has_depth[t]

    def _read(self, t: int) -> None:
        if t not in self.has_depth:
            if len(self.has_depth) >= self.size:
                oldest = min(self.has_depth)
                del self.has_depth[oldest], self.depths[oldest]
            depth = self.depths[t] = self.seq.depth(t)
            h, w = self.seq.image_size
            self.has_depth[t] = (np.zeros(h * w, bool) if depth is None
                                 else depth.measured().ravel(order="F"))
        self.kept[t] = self.depths[t]

    def release(self) -> dict:
        """The depth maps kept since the last release (frame -> `Depth` or None), forgotten here."""
        kept, self.kept = self.kept, {}
        return kept


def correspondences(seq: Sequence, t: int, mask_t: str | np.ndarray, mask_u: str | np.ndarray,
                    stamp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel pairs (at t, at t+1) linked by the flow inside both masks, column-major indices.

    The pixels of the mask at t+1 whose backward-flow predecessor lies in the
    mask at t; without backward flow, the pixels of the mask at t whose
    forward-flow successor lies in the mask at t+1.  A mask is an RLE string
    or its decoded pixels (`rle_pixels`).
    """
    h, w = seq.image_size
    px_t, px_u = (rle_pixels(m) if isinstance(m, str) else m for m in (mask_t, mask_u))
    backward = seq.flow_backward(t + 1)
    if backward is not None:
        source, target_mask, flow = px_u, px_t, backward
    else:
        flow = seq.flow_forward(t)
        if flow is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        source, target_mask = px_t, px_u
    target, ok = flow_targets(source, flow, h, w, require_valid=True)
    stamp[target_mask] = True
    ok[ok] = stamp[target[ok]]
    stamp[target_mask] = False
    if backward is not None:
        return target[ok], source[ok]
    return source[ok], target[ok]


def iter_pair_points(seq: Sequence, config: FusionConfig, groups: Iterable[tuple[int, list]], singles: dict,
                     frames: "FrameCache", stamp: np.ndarray) -> Iterator[PairToFit]:
    """Every frame pair of ``groups`` (`fusion.pair_groups`' form, in frame order), one at a time, as a `PairToFit`.

    The correspondences of `correspondences` whose pixels have a depth in both
    frames, at most ``max_points`` of them sampled (seeded per tracklet and frame).
    Visited frame by frame, so each frame's inputs are decoded once; the pairs of consecutive frames
    are back-projected together (one `world_points_of` call per about `WORLD_BATCH_POINTS` points).
    ``singles``, a dict, receives the points of every one-frame entry (pair index None; `sampled_frame_points`)
    in the same pass, back-projected in the same calls as the pairs.  ``frames``, a `FrameCache` of ``seq``,
    holds what was read of the frames over several calls (the online mode visits them a frame at a time);
    ``stamp``, a false buffer of one flag per pixel, is the correspondences' scratch space.
    """
    m = config.max_points
    found: list = []  # pairs gathered but not yet back-projected: (tracklet, pair index, frame, pixels at t, at t+1)
    alone: list = []  # the same for one-frame tracklets: (tracklet id, frame, sampled pixels)
    waiting = 0  # their points

    def world_pairs():
        # the gathered points in one core call: every pair's t side, then every t+1 side, then the one-frame tracklets'
        n = len(found)
        world = world_points_of(seq, [f[2] for f in found] + [f[2] + 1 for f in found] + [a[1] for a in alone],
                                [f[3] for f in found] + [f[4] for f in found] + [a[2] for a in alone], frames.release())
        if alone:
            singles.update((tid, pts) for (tid, _, _), (pts, _) in zip(alone, world[2 * n:]))
        return [PairToFit(tr, i, pa, pb) for (tr, i, _, _, _), (pa, _), (pb, _) in zip(found, world[:n], world[n:2 * n])]

    for t, group in groups:
        u = t + 1
        ones = [tr for _, _, tr, i in group if i is None]
        if ones:
            chosen = sampled_pixels(seq, [(t, tr.id, rle_pixels(tr.masks[0])) for tr in ones], m, config.seed, {t: frames.depth(t)})
            alone += [(tr.id, t, px) for tr, px in zip(ones, chosen)]
            waiting += sum(len(px) for px in chosen)
        for _, _, tr, i in group:
            if i is None:
                continue
            # (`rle_pixels` keeps the last masks' pixels: the t side was the previous pair's t+1 side)
            px_t, px_u = rle_pixels(tr.masks[i]), rle_pixels(tr.masks[i + 1])
            a, b = correspondences(seq, t, px_t, px_u, stamp)
            keep = np.flatnonzero(frames.depth_mask(t)[a] & frames.depth_mask(u)[b])
            if keep.size > m:
                rng = np.random.default_rng([config.seed, tr.id, t])
                keep = np.sort(rng.choice(keep, size=m, replace=False))
            found.append((tr, i, t, a[keep], b[keep]))
            waiting += 2 * keep.size
        if waiting >= WORLD_BATCH_POINTS:
            yield from world_pairs()
            found, alone, waiting = [], [], 0
    if found or alone:
        yield from world_pairs()


def pad_point_sets(point_pairs: list[tuple[np.ndarray, np.ndarray]], rows: int, max_points: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corresponding (k, 3) point sets in float32 arrays of ``rows`` sets and ``max_points`` points: ``(src, dst, valid)``."""
    src = np.zeros((rows, max_points, 3), np.float32)
    dst = np.zeros((rows, max_points, 3), np.float32)
    valid = np.zeros((rows, max_points), bool)
    for k, (pa, pb) in enumerate(point_pairs):
        src[k, : len(pa)], dst[k, : len(pb)], valid[k, : len(pa)] = pa, pb, True
    return src, dst, valid


class LofChunks:
    """The LOF filter over point sets that arrive one by one, in chunks of `LOF_CHUNK` sets.

    A full chunk is scored on a worker thread while the caller gathers the
    next pairs (XLA and NumPy's sort release the GIL).  Only the sets with
    more than ``lof.min_points`` correspondences are scored (the others keep
    all); each set's result depends on that set alone, not on its chunk.
    """

    def __init__(self, config: FusionConfig, worker: ThreadPoolExecutor, chunk: int = LOF_CHUNK):
        self.config, self.worker, self.chunk, self.waiting, self.running = config, worker, chunk, [], []

    def add(self, row: int, points_t: np.ndarray, points_u: np.ndarray) -> None:
        if len(points_t) > self.config.lof.min_points:
            self.waiting.append((row, points_t, points_u))
            if len(self.waiting) == self.chunk:
                self._dispatch()

    def _dispatch(self) -> None:
        c = self.config
        src, dst, valid = pad_point_sets([(a, b) for _, a, b in self.waiting], self.chunk, c.max_points)  # one compilation
        job = self.worker.submit(lambda: np.asarray(lof_inlier_mask(src, dst, valid, **c.lof.keywords())))
        self.running.append(([row for row, _, _ in self.waiting], job))
        self.waiting = []

    def apply(self, inliers: np.ndarray) -> None:
        """Write every scored set's inliers into ``inliers`` (rows as added)."""
        if self.waiting:
            self._dispatch()
        for rows, job in self.running:
            inliers[rows] = job.result()[: len(rows)]
        self.running = []


def gather_and_filter(pairs: Iterable[PairToFit], config: FusionConfig, lof_chunk: int = LOF_CHUNK, pair_bucket: int = PAIR_BUCKET
                      ) -> tuple[list[PairToFit], np.ndarray, np.ndarray, np.ndarray]:
    """``(pairs, src, dst, inliers)``: the pairs as a list, their points padded to ``max_points``, LOF-filtered as they come
    (in chunks of ``lof_chunk`` sets; the pairs padded to a power of two, at least ``pair_bucket``).  A set's
    inliers and a pair's fit do not depend on the chunk or the padding around them (the online mode relies on it)."""
    with ThreadPoolExecutor(1, thread_name_prefix="lof") as worker:
        chunks = LofChunks(config, worker, lof_chunk)
        kept = []
        for pair in pairs:
            chunks.add(len(kept), pair.points_t, pair.points_u)
            kept.append(pair)
        padded = bucket(len(kept), pair_bucket)
        src, dst, valid = pad_point_sets([(p.points_t, p.points_u) for p in kept], padded, config.max_points)
        inliers = valid.copy()
        chunks.apply(inliers)
    return kept, src, dst, inliers


def point_information(seq: Sequence, pairs: list[PairToFit], src: np.ndarray, dst: np.ndarray, inliers: np.ndarray,
                      config: FusionConfig, model=None) -> np.ndarray | None:
    """Per-point 2x2 information matrices of the bird's-eye residuals (padded like ``src``), or None.

    A residual ``T(src_i) - dst_i`` carries the depth uncertainty of both of
    its points: the inverse of the (x, z) block of their two world-frame
    position covariances under ``config.depth_model`` (frames t and t+1;
    stereo by default, `core.depth_model`) plus ``point_noise^2`` on
    each axis for the flow and mask error.  The rotation of the source
    covariance by the motion is left out: frame-to-frame turns are a few
    hundredths of a radian.  The identity at points the fit does not use.
    """
    if config.point_weighting == "none":
        return None
    padded = len(src)
    poses = np.tile(np.eye(4), (2, padded, 1, 1))
    for k, pair in enumerate(pairs):
        t = pair.tracklet.frames[pair.index]
        poses[0, k], poses[1, k] = seq.poses[t], seq.poses[t + 1]
    # unused entries sit 10 m in front of their camera, so every covariance is finite
    ahead = poses[:, :, None, :3, 2] * 10.0 + poses[:, :, None, :3, 3]
    points = np.where(inliers[None, :, :, None], np.stack([src, dst]), ahead).astype(np.float32)
    info = np.array(residual_information(depth_model(config.depth_model) if model is None else model, points, seq.calib.left_projection.astype(np.float32),
                                         seq.calib.right_projection.astype(np.float32), poses.astype(np.float32),
                                         np.float32(config.point_noise)))
    info[~inliers] = np.eye(2)
    return info.astype(np.float32)


def sampled_frame_points(seq: Sequence, requests: list[tuple[int, int, np.ndarray]], m: int, seed: int,
                         depths: dict | None = None) -> list[np.ndarray]:
    """World points of ``(frame, tracklet id, column-major pixels)`` requests, each at most m of its pixels
    with a depth, sampled (seeded per tracklet and frame) before they are back-projected, in one
    `world_points_of` call; ``depths`` holds depth maps the caller has read."""
    if not requests:
        return []
    maps = dict(depths or {})
    chosen = sampled_pixels(seq, requests, m, seed, maps)
    return [pts for pts, _ in world_points_of(seq, [r[0] for r in requests], chosen, maps)]


def sampled_pixels(seq: Sequence, requests: list[tuple[int, int, np.ndarray]], m: int, seed: int, maps: dict) -> list[np.ndarray]:
    """The pixels `sampled_frame_points` back-projects for each request; ``maps`` (frame -> `Depth`) holds
    the depth maps read so far and receives those read here."""
    h, w = seq.image_size
    chosen = []
    for t, track, pixels in requests:
        if t not in maps:
            maps[t] = seq.depth(t)
        d = maps[t]
        if d is None:
            chosen.append(pixels[:0])
            continue
        cols, rows = np.divmod(pixels, h)
        z, valid = d.at(rows * w + cols)
        ok = valid & (z.astype(np.float32, copy=False) > 0)  # as `world_points_of` judges
        valid = pixels[ok]
        if len(valid) > m:
            valid = valid[np.sort(np.random.default_rng([seed, track, t]).choice(len(valid), size=m, replace=False))]
        chosen.append(valid)
    return chosen


def pca_heading(points: np.ndarray) -> float:
    """The bird's-eye direction of the main axis of the points (0 for fewer than three)."""
    if len(points) < 3:
        return 0.0
    bev = points[:, [0, 2]] - np.median(points[:, [0, 2]], axis=0)
    _, vecs = np.linalg.eigh(bev.T @ bev)
    main = vecs[:, -1]
    return float(np.arctan2(main[1], main[0]))


def projected_box(seq: Sequence, frame: int, centre: np.ndarray, heading: float, class_id: int):
    """The 2D box of the class-size 3D box (`core.box_corners`), or None when part of it is behind the camera."""
    uv, z = (a[0] for a in project_boxes(seq, [frame], np.asarray(centre)[None], np.array([heading]),
                                         np.asarray(CLASS_DIMS[class_id])[None])[:2])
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


def box_ok(box, seq: Sequence, reference_box, config: RecoveryConfig, at_end: bool) -> bool:
    """Whether a fill's box stays in the image (at a track's end: inside its margins, its aspect ratio near the last real box's)."""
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


def pose_points(rec: Reconstruction, k: int, centre: np.ndarray) -> tuple[np.ndarray, float | None]:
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


class DepthRecoverer:
    """Stage 5 from depth: fills missing detections of merged tracks (offline) or of the current frame (online)
    (`recovery.Recoverer`; the module docstring of `recovery`)."""

    def __init__(self, seq: Sequence, merge: MergeResult, config: RecoveryConfig | None = None, segmenter: Segmenter | None = None):
        self.seq, self.merge, self.config = seq, merge, config or RecoveryConfig()
        c = self.config
        self.segmenter = segmenter or ReconstructionSegmenter(c.depth_tolerance, c.relative_tolerance, c.min_visible)
        self._recs: dict[tuple[int, str], Reconstruction] = {}

    def reconstruction(self, tid: int, side: str) -> Reconstruction | None:
        key = (tid, side)
        if key not in self._recs:
            found = Reconstruction.of(self.merge, tid, side)
            if found is None:
                return None
            self._recs[key] = found
        return self._recs[key]

    def predict(self, rec: Reconstruction, k: int, class_id: int, frame: int, limit: float,
                centre: np.ndarray | None = None) -> PredictedObject:
        centre = predicted_centre(rec, k) if centre is None else centre
        points, motion = pose_points(rec, k, centre)
        if motion is not None and motion[1] > self.config.heading_min_motion:
            heading = motion[0]
        else:
            heading = pca_heading(points)
        return PredictedObject(frame, class_id, centre, heading, points, limit)

    def attempt(self, prediction: PredictedObject, terms: list[tuple[float, tuple | None]], reference_box, at_end: bool):
        """(box, pixels or None, quality or None): the combined box, the accepted mask and its
        quality ``(visible, check, agreement)``: the mask's share of the box, the depth check's
        distance over its limit, and the IoU of the projected 3D box with the other terms' box."""
        c = self.config
        projected = projected_box(self.seq, prediction.frame, prediction.centre, prediction.heading, prediction.class_id)
        box = combine_boxes(terms + [(c.weight_projected, projected)])
        if box is None or not box_ok(box, self.seq, reference_box, c, at_end):
            return None, None, None
        h, w = self.seq.image_size
        box = (max(box[0], 0.0), max(box[1], 0.0), min(box[2], w - 1.0), min(box[3], h - 1.0))
        pixels = self.segmenter(self.seq, prediction.frame, box, prediction)
        if pixels is None or len(pixels) <= c.min_mask_area:
            return box, None, None
        distance = median_distance(self.seq, prediction.frame, pixels, prediction.centre)
        if distance >= prediction.limit:
            return box, None, None
        return box, pixels, (box_share(pixels, box), distance / prediction.limit, box_iou(projected, combine_boxes(terms)))

    def _spread_limit(self, *ends: EndMotion) -> float:
        c = self.config
        spread = max(max(e.spread for e in ends), c.min_spread)
        return min(c.check_max, c.check_factor * spread)

    def fill_gap(self, earlier: Tracklet, later: Tracklet, frames: range | None = None) -> Generator[int, None, list]:
        """Frames strictly between two merged tracklets (``frames``: those of them, by default all) that pass the
        check, as a job of `run_in_frame_order`: it yields each frame before it reads that frame's inputs, and
        returns its `records.FillEntry` s.  Each frame's box is flow-warped from the one before it (the
        earlier tracklet's last, or the interpolated box where ``frames`` starts later)."""
        c = self.config
        rec_a, rec_b = self.reconstruction(earlier.id, "end"), self.reconstruction(later.id, "start")
        if rec_a is None or rec_b is None:
            return []
        limit = self._spread_limit(rec_a.end, rec_b.end)
        a, b = earlier.end, later.start
        frames = gap_frames(a, b, frames)
        box_a, box_b = np.asarray(earlier.boxes[-1]), np.asarray(later.boxes[0])
        prev = tuple(box_a + (frames.start - 1 - a) / (b - a) * (box_b - box_a))
        out = []
        for f in frames:
            yield f
            w = (f - a) / (b - a)
            ca = predicted_centre(rec_a, f - rec_a.end.frame)
            cb = predicted_centre(rec_b, rec_b.end.frame - f)
            centre = (1 - w) * ca + w * cb
            near, k = (rec_a, f - rec_a.end.frame) if w <= 0.5 else (rec_b, rec_b.end.frame - f)
            pred = self.predict(near, k, earlier.class_id, f, limit, centre)
            interp = tuple((1 - w) * box_a + w * box_b)
            warped = flow_warped_box(self.seq, prev, f - 1, f)
            box, pixels, quality = self.attempt(pred, [(c.weight_interpolated, interp), (c.weight_flow, warped)], box_a, at_end=False)
            prev = box if box is not None else interp
            if pixels is not None:
                cov_a, moving_a = predicted_covariance(rec_a, f - rec_a.end.frame)
                cov_b, moving_b = predicted_covariance(rec_b, rec_b.end.frame - f)
                nearest = rec_a.end.centre if f - a <= b - f else rec_b.end.centre
                features = fill_features(min(f - a, b - f), float(np.hypot(*(pred.centre[[0, 2]] - nearest))),
                                         (1 - w) ** 2 * cov_a + w ** 2 * cov_b, (1 - w) * moving_a + w * moving_b, quality)
                out.append(self._entry(f, box, pixels, pred.centre, features))
        return out

    def fill_between(self, earlier: Tracklet, later: Tracklet, frames: range) -> list[FillEntry]:
        """The fills of ``frames`` inside the gap between two merged tracklets (`recovery.Recoverer`)."""
        return run_in_frame_order([self.fill_gap(earlier, later, frames)])[0]

    def extend_one(self, tracklet: Tracklet, frame_from: int, frame_to: int, prev_box, reference_box) -> FillEntry | None:
        """One frame beyond a track's end (or before its start), from ``frame_from`` next to it: the fill, or
        None where the check fails."""
        rec = self.reconstruction(tracklet.id, "end" if frame_to > frame_from else "start")
        k = abs(frame_to - rec.end.frame)
        pred = self.predict(rec, k, tracklet.class_id, frame_to, self.config.check_end)
        warped = flow_warped_box(self.seq, prev_box, frame_from, frame_to)
        box, pixels, quality = self.attempt(pred, [(self.config.weight_flow, warped)], reference_box, at_end=True)
        if pixels is None:
            return None
        cov, moving = predicted_covariance(rec, k)
        gap = abs(frame_to - (tracklet.end if frame_to > frame_from else tracklet.start))
        features = fill_features(gap, float(np.hypot(*(pred.centre[[0, 2]] - rec.end.centre))), cov, float(moving), quality)
        return self._entry(frame_to, box, pixels, pred.centre, features)

    def _entry(self, frame: int, box, pixels: np.ndarray, centre: np.ndarray, features: np.ndarray) -> FillEntry:
        h, w = self.seq.image_size
        return FillEntry(frame, box, pixels_to_rle(pixels, h, w), centre, features)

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
            entry = self.extend_one(tracklet, f, g, prev, reference)
            if entry is None:
                break
            out.append(entry)
            prev, f = entry.box, g
        return out

    def fill_chains(self, chains: list[list[Tracklet]], progress: Progress = False) -> list[list[FillEntry]]:
        """Every gap of every chain (merged tracklets in time order) and beyond both its ends: each chain's fills.

        Every gap and end is a job (`run_in_frame_order`); the jobs going forward run in one sweep up the
        sequence's frames, those going back (before a track's start) in one sweep down, so that each frame's
        inputs are read once.  ``progress`` follows the two sweeps."""
        forward = [(index, self.fill_gap(a, b)) for index, chain in enumerate(chains) for a, b in zip(chain, chain[1:])]
        forward += [(index, self.extend(chain[-1], forward=True)) for index, chain in enumerate(chains)]
        backward = [(index, self.extend(chain[0], forward=False)) for index, chain in enumerate(chains)]
        entries: list[list[FillEntry]] = [[] for _ in chains]
        sweeps = [(forward, False), (backward, True)]
        for jobs, descending in steps(sweeps, desc=f"recovery {self.seq.name}", unit="sweep", progress=progress, leave=False):
            for (index, _), found in zip(jobs, run_in_frame_order([job for _, job in jobs], descending)):
                entries[index] += found
        return entries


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
