"""Box evidence: tracking from a 3D detector's boxes (docs/tracking.md, "Evidence").

A 3D detector (PointRCNN on LiDAR) measures each object's centre and heading
directly, to a few centimetres, where the paper's fusion estimates them from the
pixels of a mask through a stereo depth map, uncertain by metres at 40 m.  With
``FusionConfig.evidence`` ``boxes`` the stages take their 3D measurements from
the boxes, and need no masks, flow or depth:

* `measure_boxes`: every frame's usable detections (a tracked class, the
  class's score threshold, a 3D box) as world-frame centres, headings and
  covariances, one `core.box_model.box_measurements` call per sequence.
* Stage 1, `BoxTrackletBuilder`: per class, each tracklet's centre predicted one
  frame ahead at its mean velocity over its last ``TrackletConfig.box_velocity_frames``
  frames (constant velocity; a new tracklet stands still),
  Hungarian assignment on the bird's-eye distance to the detections' centres,
  pairs further apart than the class's ``TrackletConfig.box_distance`` rejected.
  Like the paper's stage 1, a tracklet not continued in a frame ends; merging
  joins the pieces.  For ``TrackletConfig.box_claim_frames`` frames after, it
  still claims the detections at its predicted centre, which start new
  tracklets, against a neighbour that would take them over.
* Stage 3, `fuse_boxes`: each box as its 8 corners (`core.box_corners`; its
  heading turned by pi where the detector flipped it against the tracklet's
  previous box, and held fixed for a class whose headings do not measure its
  turn, ``FusionConfig.box_heading``), every frame pair's motion from one batched
  `core.fit_se2` call.  The plain fit is the closed-form Procrustes motion: between
  two boxes it is exactly the motion from one box's pose to the next, and its
  residual is how much the detected size changed.  A centre is its box's middle,
  its covariance the box model's (`core.box_model.RangeBoxNoise`).
* Stage 4 is merging as for depth evidence (`merging`), on these motions.
* Stage 5, `BoxRecoverer`: boxes where a track has no detection, between merged
  tracklets and beyond a track's ends, from the motion model's predictions: the
  end's detected size and heading (turned as predicted) at the predicted centre,
  projected into the image.  The output policy judges the fills by their
  distance to a detection (``ConfirmationConfig.max_fill_gap``) or its fill model.

Masks, where the detections have them too, are carried to the result file, and
each recovered box gets one from a `recovery.Segmenter`: by default
`recovery.BoxSilhouetteSegmenter`, the box's projected silhouette less the
pixels whose measured depth shows something in front of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..core import box_corners, bucket, world_to_pixels
from ..core.box_model import RangeBoxNoise, box_measurements, heading_to_rotation_y
from ..host.progress import Progress, steps
from ..host.rle import pixels_to_rle
from ..host.sequence import Sequence
from .config import FusionConfig, RecoveryConfig, TrackletConfig
from .confirmation import FILL_FEATURES
from .fusion import PairFit, TrackletMotion, _fit_and_fuse, batched_fit, pad_point_sets
from .merging import MergeResult
from .recovery import (BoxSilhouetteSegmenter, PredictedObject, Segmenter, _box_iou, _predicted_centre, _predicted_covariance,
                       _Reconstruction, as_tracklet, box_share)
from .tracklets import CLASSES, Tracklet

BOX_BUCKET = 1024  # boxes of one core call are padded to a power of two, at least this
#: the frame pairs of one sequence's box fit are padded to a power of two, at least this: a pair of 8 corners
#: costs the batched fit next to nothing (8192 pairs about 5 ms on a 2-core CPU, 256 under 1), while every
#: padded size is a program compiled in a cold process (about a second each), and this one size holds every
#: KITTI training sequence's pairs
BOX_PAIR_BUCKET = 8192
CORNERS = 8


@dataclass(frozen=True, eq=False)
class BoxFrame:
    """One frame's usable 3D detections (m of them), measured in the world frame."""

    detection: np.ndarray  # (m,) index of each in the frame's `Detections`
    class_ids: np.ndarray  # (m,)
    scores: np.ndarray  # (m,)
    boxes: np.ndarray  # (m, 4) 2D boxes
    boxes3d: np.ndarray  # (m, 7) camera-frame boxes (h, w, l, x, y, z, rotation_y)
    masks: tuple | None  # m RLE strings, or None without masks
    centres: np.ndarray  # (m, 3) world
    headings: np.ndarray  # (m,) world bird's-eye heading of the length axis
    covariances: np.ndarray  # (m, 3, 3) world

    def row(self, detection: int) -> int:
        """The row of detection ``detection`` of the frame."""
        return int(np.flatnonzero(self.detection == detection)[0])

    def row_of(self, detection: int) -> int | None:
        """The row of detection ``detection`` of the frame, None where it has no usable 3D box."""
        found = np.flatnonzero(self.detection == detection)
        return int(found[0]) if found.size else None


def box_model(config: FusionConfig) -> RangeBoxNoise:
    """The box model of the configuration's per-class noise (``box_noise``)."""
    rows = [config.box_noise.car, config.box_noise.pedestrian]
    return RangeBoxNoise(np.array([r[:2] for r in rows], np.float32), np.array([r[2:] for r in rows], np.float32))


def measure_boxes(seq: Sequence, config: TrackletConfig, fusion: FusionConfig) -> list[BoxFrame]:
    """Every frame's detections of a tracked class, over the class's score threshold, with a 3D box,
    measured in the world frame (one `core.box_model.box_measurements` call for the sequence)."""
    kept = []
    for t in range(seq.num_frames):
        dets = seq.detections(t)
        if dets.boxes3d is None or not len(dets):
            kept.append((dets, np.zeros(0, int)))
            continue
        threshold = np.array([config.score_threshold[c] if c in CLASSES else np.inf for c in dets.class_ids])
        ok = np.isin(dets.class_ids, CLASSES) & (dets.scores >= threshold) & np.all(np.isfinite(dets.boxes3d), axis=1)
        kept.append((dets, np.flatnonzero(ok)))
    counts = [len(k) for _, k in kept]
    n = sum(counts)
    size = bucket(n, BOX_BUCKET)
    boxes3d = np.zeros((size, 7), np.float32)
    boxes3d[:, 0:3], boxes3d[:, 5] = 1.0, 10.0  # padding: a unit box 10 m ahead
    poses = np.tile(np.eye(4, dtype=np.float32), (size, 1, 1))
    index = np.zeros(size, np.int32)
    if n:
        boxes3d[:n] = np.concatenate([d.boxes3d[k] for d, k in kept])
        poses[:n] = np.repeat(seq.poses, counts, axis=0)
        index[:n] = np.concatenate([d.class_ids[k] for d, k in kept]) - 1
    found = box_measurements(box_model(fusion), boxes3d, poses, index)
    centres, headings, covs = (np.asarray(a, np.float64)[:n] for a in (found.centres, found.headings, found.covariances))
    out, start = [], 0
    for (dets, k), count in zip(kept, counts):
        end = start + count
        masks = tuple(dets.masks[j] for j in k) if dets.masks is not None else None
        out.append(BoxFrame(k, dets.class_ids[k], dets.scores[k], dets.boxes[k].reshape(-1, 4), dets.boxes3d[k].reshape(-1, 7)
                            if dets.boxes3d is not None else np.zeros((0, 7)), masks, centres[start:end], headings[start:end],
                            covs[start:end]))
        start = end
    return out


class BoxTrackletBuilder:
    """Stage 1 from 3D boxes, one frame at a time (`step` frames 0, 1, ... in turn, then `finish`)."""

    def __init__(self, frames: list[BoxFrame], config: TrackletConfig | None = None):
        self.frames, self.config = frames, config or TrackletConfig()
        self.finished: list[Tracklet] = []
        self.active: list[Tracklet] = []
        self.centres: dict[int, list[np.ndarray]] = {}  # tracklet id -> its last bird's-eye centres (`_predicted`)
        self.claiming: list[Tracklet] = []  # missed in the last ``box_claim_frames`` frames (`step`)
        self.next_id = 1

    def _predicted(self, tr: Tracklet, t: int) -> np.ndarray:
        """The tracklet's centre at frame t: its last centre moved on at its mean velocity over its last
        ``box_velocity_frames`` frames (default 2: the last two; a new tracklet stands still).  A box's centre
        is uncertain by a few tenths of a metre far away, about a pedestrian's step per frame: the velocity
        of the last two alone carries that noise twice over into the prediction."""
        last = self.centres[tr.id]
        return last[-1] + (t - tr.end) * (last[-1] - last[0]) / (len(last) - 1) if len(last) > 1 else last[-1]

    def _add(self, tr: Tracklet, t: int, k: int) -> None:
        f = self.frames[t]
        mask = f.masks[k] if f.masks is not None else None
        tr.add(t, (tr.class_id, float(f.scores[k]), tuple(f.boxes[k]), mask, None, int(f.detection[k])))
        tr.boxes3d.append(f.boxes3d[k].copy())
        self.centres.setdefault(tr.id, []).append(f.centres[k, [0, 2]])
        del self.centres[tr.id][:-self.config.box_velocity_frames]

    def step(self, t: int) -> None:
        """Associate frame t's detections (frames 0 .. t-1 stepped before).

        A tracklet missed in the last ``box_claim_frames`` frames before t still takes part, at its predicted centre:
        a detection it is assigned starts a new tracklet (merging joins the two), and is not taken by a neighbour
        whose own detection is missing.  Two pedestrians walking side by side half a metre apart, each missed
        in turn, would otherwise swap: the one detected claims the other's next detection."""
        f = self.frames[t]
        still: list[Tracklet] = []
        won: set[int] = set()  # claiming tracklets continued by the new tracklet their detection starts
        for c in CLASSES:
            tracks = [tr for tr in self.active if tr.class_id == c]
            claims = [tr for tr in self.claiming if tr.class_id == c]
            rows = tracks + claims
            dets = np.flatnonzero(f.class_ids == c)
            matched: dict[int, int] = {}
            if rows and dets.size:
                predicted = np.array([self._predicted(tr, t) for tr in rows])
                d = np.hypot(*(predicted[:, None, :] - f.centres[dets][None, :, [0, 2]]).transpose(2, 0, 1))
                bound = self.config.box_distance[c]
                r, k = linear_sum_assignment(np.where(d <= bound, d, 1e6))
                matched = {int(i): int(j) for i, j in zip(r, k) if d[i, j] <= bound}
            for i, tr in enumerate(tracks):
                if i in matched:
                    self._add(tr, t, int(dets[matched[i]]))
                    still.append(tr)
                else:
                    self.finished.append(tr)
                    self.claiming.append(tr)
            won.update(claims[i - len(tracks)].id for i in matched if i >= len(tracks))
            taken = {j for i, j in matched.items() if i < len(tracks)}
            for j in range(dets.size):
                if j not in taken:
                    tr = Tracklet(self.next_id, c)
                    self.next_id += 1
                    self._add(tr, t, int(dets[j]))
                    still.append(tr)
        # missed at tr.end + 1, a tracklet claims up to frame tr.end + 1 + box_claim_frames (with 0, never)
        kept = []
        for tr in self.claiming:
            if tr.id in won or t - tr.end > self.config.box_claim_frames:
                self.centres.pop(tr.id, None)
            else:
                kept.append(tr)
        self.claiming = kept
        self.active = still

    def finish(self) -> list[Tracklet]:
        """Every tracklet, in order of its first frame."""
        self.finished.extend(self.active)
        self.active, self.claiming, self.centres = [], [], {}
        return sorted(self.finished, key=lambda tr: (tr.start, tr.id))


def build_box_tracklets(frames: list[BoxFrame], config: TrackletConfig | None = None, *, progress: Progress = False,
                        name: str = "") -> list[Tracklet]:
    """Stage 1 from boxes over a whole sequence; tracklets in order of their first frame."""
    builder = BoxTrackletBuilder(frames, config)
    for t in steps(range(len(frames)), desc=f"box tracklets {name}", unit="frame", progress=progress):
        builder.step(t)
    return builder.finish()


def _unwrapped(headings: np.ndarray) -> np.ndarray:
    """Headings turned by multiples of pi so that each is within pi/2 of the one before (a detector's
    box is symmetric: a heading off by pi is the same box, flipped)."""
    out = np.array(headings, np.float64)
    for i in range(1, len(out)):
        out[i] += np.pi * np.round((out[i - 1] - out[i]) / np.pi)
    return out


def entry_geometry(tr: Tracklet, frames: list[BoxFrame], config: FusionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tracklet's entries as ``(centres (n, 3), headings (n,), dims (n, 3))`` in the world frame: the
    headings continuous (`_unwrapped`), or all zero for a class whose headings are not used."""
    rows = [(frames[t], frames[t].row(j)) for t, j in zip(tr.frames, tr.detections)]
    centres = np.array([f.centres[k] for f, k in rows]).reshape(-1, 3)
    headings = np.array([f.headings[k] for f, k in rows])
    dims = np.array([f.boxes3d[k, :3] for f, k in rows]).reshape(-1, 3)
    headings = _unwrapped(headings) if config.box_heading[tr.class_id] else np.zeros(len(rows))
    return centres, headings, dims


@jax.jit
def _corners(centres, headings, dims):
    return box_corners(centres, headings, dims)


def fuse_boxes(seq: Sequence, tracklets: list[Tracklet], frames: list[BoxFrame], config: FusionConfig | None = None, *,
               fit: PairFit = batched_fit) -> dict[int, TrackletMotion]:
    """Stage 3 from boxes: every tracklet's motion, one batched fit for all its frame pairs (module docstring)."""
    config = config or FusionConfig()
    config = dataclasses.replace(config, point_weighting="none", fit=dataclasses.replace(config.fit, robust=None))
    geometry = {tr.id: entry_geometry(tr, frames, config) for tr in tracklets}
    n = sum(len(tr.frames) for tr in tracklets)
    size = bucket(n, BOX_BUCKET)
    centres = np.zeros((size, 3), np.float32)
    headings = np.zeros(size, np.float32)
    dims = np.ones((size, 3), np.float32)
    if n:
        centres[:n] = np.concatenate([geometry[tr.id][0] for tr in tracklets])
        headings[:n] = np.concatenate([geometry[tr.id][1] for tr in tracklets])
        dims[:n] = np.concatenate([geometry[tr.id][2] for tr in tracklets])
    corners = np.asarray(_corners(centres, headings, dims), np.float64)[:n]
    pairs, singles, start = [], {}, 0
    for tr in tracklets:
        own = corners[start:start + len(tr.frames)]
        start += len(tr.frames)
        if len(tr.frames) == 1:
            singles[tr.id] = own[0]
        pairs += [(tr, i, own[i], own[i + 1]) for i in range(len(tr.frames) - 1)]
    src, dst, valid = pad_point_sets([(a, b) for _, _, a, b in pairs], bucket(len(pairs), BOX_PAIR_BUCKET), CORNERS)

    def covariances(motions: dict[int, TrackletMotion]) -> None:
        for tr in tracklets:
            mo = motions[tr.id]
            mo.from_boxes = True
            for j, (t, d) in enumerate(zip(tr.frames, tr.detections)):
                mo.centre_covariance[j] = frames[t].covariances[frames[t].row(d)]

    return _fit_and_fuse(seq, tracklets, (pairs, src, dst, valid), singles, config, fit, covariances)


def with_box_centres(tracklets: list[Tracklet], motions: dict[int, TrackletMotion], frames: list[BoxFrame]
                     ) -> dict[int, TrackletMotion]:
    """Evidence ``both``: depth evidence's motions (the fit of the masks' points) with every frame's centre and
    its covariance measured by the detection's 3D box instead, for each tracklet whose every detection has one
    (the others keep their depth centres)."""
    out = dict(motions)
    for tr in tracklets:
        rows = [frames[t].row_of(d) for t, d in zip(tr.frames, tr.detections)]
        if tr.id not in motions or any(k is None for k in rows):
            continue
        centres = np.array([frames[t].centres[k] for t, k in zip(tr.frames, rows)])
        covariances = np.array([frames[t].covariances[k] for t, k in zip(tr.frames, rows)])
        out[tr.id] = dataclasses.replace(motions[tr.id], centres=centres, centre_covariance=covariances, from_boxes=True)
    return out


def first_frame_boxes(motions: dict[int, TrackletMotion]) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each tracklet's centre, covariance and corners at its first frame: what an online tracker knows then
    (a box measures its frame alone; `online.online_ends`)."""
    return {tid: (mo.centres[0], mo.centre_covariance[0], mo.points[0]) for tid, mo in motions.items()
            if np.all(np.isfinite(mo.centres[0]))}


@jax.jit
def _boxes_in_image(centres, headings, dims, T_world_cam, P):
    """Pixels and depths of the boxes' corners, the boxes' middles in the camera frame and their
    camera-frame ``rotation_y``, one device call for many boxes (each with its frame's pose)."""
    corners = box_corners(centres, headings, dims)
    uv, z = world_to_pixels(corners, T_world_cam, P)
    R, t = T_world_cam[..., :3, :3], T_world_cam[..., :3, 3]
    middle = jax.numpy.einsum("...ji,...j->...i", R, centres - t)
    return uv, z, middle, heading_to_rotation_y(headings, T_world_cam)


@dataclass
class _Candidate:
    """A box predicted at one frame, before it is projected and checked."""

    frame: int
    centre: np.ndarray  # (3,) world
    heading: float
    dims: np.ndarray  # (h, w, l)
    covariance: np.ndarray  # (2, 2) of the predicted centre
    moving: float
    gap: int  # frames from the nearest detection
    reach: float  # metres from the nearest measured centre
    reference: tuple  # the 2D box the fill is compared with (interpolated, or the nearest detection's)


class BoxRecoverer:
    """Stage 5 from boxes: the predicted boxes of merged tracks' gaps and ends (module docstring)."""

    def __init__(self, seq: Sequence, tracklets: list[Tracklet], merge: MergeResult, frames: list[BoxFrame],
                 config: RecoveryConfig | None = None, fusion: FusionConfig | None = None, segmenter: Segmenter | None = None):
        self.seq, self.merge, self.frames = seq, merge, frames
        self.config, self.fusion = config or RecoveryConfig(), fusion or FusionConfig()
        c = self.config
        # masks only for a sequence whose detections have them (MOTS results); boxes alone need none
        self.segmenter = (segmenter or BoxSilhouetteSegmenter(c.depth_tolerance, c.relative_tolerance)) if "masks" in seq.inputs else None
        self.by_id = {tr.id: tr for tr in tracklets}
        self._geometry: dict[int, tuple] = {}

    def _side(self, tracklet: Tracklet, side: str):
        """(reconstruction, heading, dims) of a tracklet's end (``"end"``) or start, or None without one."""
        ends = self.merge.ends.get(tracklet.id)
        if ends is None:
            return None
        if tracklet.id not in self._geometry:
            self._geometry[tracklet.id] = entry_geometry(tracklet, self.frames, self.fusion)
        _, headings, dims = self._geometry[tracklet.id]
        near = slice(-5, None) if side == "end" else slice(0, 5)
        end = getattr(ends, side)
        index = tracklet.frames.index(end.frame) if end.frame in tracklet.frames else (-1 if side == "end" else 0)
        rec = _Reconstruction(end, self.merge.extrapolations.get((tracklet.id, side)))
        return rec, float(headings[index]), np.median(dims[near], axis=0)

    @staticmethod
    def _turned(rec: _Reconstruction, k: int, heading: float) -> float:
        if rec.track is not None and k < len(rec.track[1]):
            return heading + float(rec.track[1][k])
        return heading

    def gap_candidates(self, earlier: Tracklet, later: Tracklet) -> list[_Candidate]:
        """A box for every frame strictly between two merged tracklets."""
        a_side, b_side = self._side(earlier, "end"), self._side(later, "start")
        if a_side is None or b_side is None:
            return []
        (rec_a, head_a, dims_a), (rec_b, head_b, dims_b) = a_side, b_side
        head_b += np.pi * np.round((head_a - head_b) / np.pi)
        a, b = earlier.end, later.start
        box_a, box_b = np.asarray(earlier.boxes[-1]), np.asarray(later.boxes[0])
        out = []
        for f in range(a + 1, b):
            w = (f - a) / (b - a)
            ka, kb = f - rec_a.end.frame, rec_b.end.frame - f
            centre = (1 - w) * _predicted_centre(rec_a, ka) + w * _predicted_centre(rec_b, kb)
            heading = (1 - w) * self._turned(rec_a, ka, head_a) + w * self._turned(rec_b, kb, head_b)
            cov_a, moving_a = _predicted_covariance(rec_a, ka)
            cov_b, moving_b = _predicted_covariance(rec_b, kb)
            nearest = rec_a.end.centre if f - a <= b - f else rec_b.end.centre
            out.append(_Candidate(f, centre, heading, (1 - w) * dims_a + w * dims_b, (1 - w) ** 2 * cov_a + w ** 2 * cov_b,
                                  (1 - w) * moving_a + w * moving_b, min(f - a, b - f),
                                  float(np.hypot(*(centre[[0, 2]] - nearest))), tuple((1 - w) * box_a + w * box_b)))
        return out

    def end_candidates(self, tracklet: Tracklet, forward: bool, frames: range | None = None) -> list[_Candidate]:
        """Boxes beyond a track's end (``forward``) or before its start, frame by frame (``frames``: which;
        default up to ``max_extension`` frames inside the sequence)."""
        if not self.config.extends(tracklet):
            return []
        side = self._side(tracklet, "end" if forward else "start")
        if side is None:
            return []
        rec, heading, dims = side
        edge = tracklet.end if forward else tracklet.start
        if frames is None:
            step = 1 if forward else -1
            frames = range(edge + step, edge + step * (self.config.max_extension + 1), step)
        reference = tracklet.boxes[-1] if forward else tracklet.boxes[0]
        out = []
        for f in frames:
            if not 0 <= f < self.seq.num_frames:
                break
            k = abs(f - rec.end.frame)
            centre = _predicted_centre(rec, k)
            cov, moving = _predicted_covariance(rec, k)
            out.append(_Candidate(f, centre, self._turned(rec, k, heading), dims, cov, float(moving), abs(f - edge),
                                  float(np.hypot(*(centre[[0, 2]] - rec.end.centre))), tuple(reference)))
        return out

    def accepted(self, candidates: list[_Candidate], stop_at_first_miss: bool) -> list[tuple]:
        """The candidates whose projected box lies in front of the camera and at least half inside the image,
        as fill entries ``(frame, box, None, centre, features, box3d)`` (``visible``: the box's share
        inside the image; `with_masks` adds the masks); with ``stop_at_first_miss`` (a track's end) none
        after the first that fails.  One core call projects them all."""
        if not candidates:
            return []
        n = len(candidates)
        size = bucket(n, 64)
        centres = np.zeros((size, 3), np.float32)
        centres[:, 2] = 10.0
        headings = np.zeros(size, np.float32)
        dims = np.ones((size, 3), np.float32)
        poses = np.tile(np.eye(4, dtype=np.float32), (size, 1, 1))
        for i, c in enumerate(candidates):
            centres[i], headings[i], dims[i], poses[i] = c.centre, c.heading, c.dims, self.seq.poses[c.frame]
        uv, z, middle, rotation_y = (np.asarray(a, np.float64)[:n] for a in _boxes_in_image(
            centres, headings, dims, poses, self.seq.calib.left_projection.astype(np.float32)))
        h, w = self.seq.image_size
        out = []
        for i, c in enumerate(candidates):
            box = None
            if np.all(z[i] > 0.5):
                x1, y1 = uv[i, :, 0].min(), uv[i, :, 1].min()
                x2, y2 = uv[i, :, 0].max(), uv[i, :, 1].max()
                clipped = (max(x1, 0.0), max(y1, 0.0), min(x2, float(w)), min(y2, float(h)))
                full = (x2 - x1) * (y2 - y1)
                inside = max(clipped[2] - clipped[0], 0.0) * max(clipped[3] - clipped[1], 0.0)
                if full > 0 and inside >= 0.5 * full:
                    box = clipped
            if box is None:
                if stop_at_first_miss:
                    break
                continue
            sigma_box = np.sqrt(max(np.trace(c.covariance), 0.0) / 2)
            features = np.array([c.gap, c.reach, sigma_box, c.moving, inside / full, 0.0, _box_iou(box, c.reference)], np.float64)
            assert len(features) == len(FILL_FEATURES)
            bottom = middle[i] + np.array([0.0, 0.5 * c.dims[0], 0.0])  # the box's bottom centre, as detections give it
            box3d = np.array([*c.dims, *bottom, rotation_y[i]], np.float64)
            out.append((c.frame, tuple(float(v) for v in box), None, c.centre, features, box3d, c.heading))
        return out

    def with_masks(self, entries: list[tuple], class_ids: list[int]) -> list[tuple]:
        """`accepted`'s entries (each of class ``class_ids[i]``) as `recovery.as_tracklet` takes them, each
        with its mask where the sequence's detections have masks: the segmenter's
        (`recovery.BoxSilhouetteSegmenter` by default) as RLE, None when it shows ``min_mask_area``
        pixels or fewer; the ``visible`` feature then becomes the mask's share of its 2D box.  The
        entries are segmented in frame order, so that each frame's depth is read once."""
        out = [entry[:6] for entry in entries]
        if self.segmenter is None:
            return out
        h, w = self.seq.image_size
        for i in sorted(range(len(entries)), key=lambda i: entries[i][0]):
            frame, box, _, centre, features, box3d, heading = entries[i]
            found = PredictedObject(frame, class_ids[i], centre, heading, np.zeros((0, 3)), np.inf, box3d[:3])
            pixels = self.segmenter(self.seq, frame, box, found)
            if pixels is not None and len(pixels) > self.config.min_mask_area:
                features = features.copy()
                features[FILL_FEATURES.index("visible")] = box_share(pixels, box)
                out[i] = (frame, box, pixels_to_rle(pixels, h, w), centre, features, box3d)
        return out

    def extend_one(self, tracklet: Tracklet, frame_from: int, frame_to: int, prev_box, reference_box):
        """One frame beyond a track's end (the online mode's fill of the current frame):
        ``(box, entry or None, predicted centre, features or None)``, as `recovery.Recoverer.extend_one`."""
        found = self.accepted(self.end_candidates(tracklet, frame_to > frame_from, range(frame_to, frame_to + 1)), True)
        if not found:
            return None, None, None, None
        entry = self.with_masks(found, [tracklet.class_id])[0]
        return entry[1], entry, entry[3], entry[4]

    def fill_entry(self, frame: int, box, found, centre, features):
        """The fill entry `as_tracklet` takes, of what `extend_one` returned."""
        return found


def recover_boxes(seq: Sequence, tracklets: list[Tracklet], merge: MergeResult, frames: list[BoxFrame],
                  config: RecoveryConfig | None = None, fusion: FusionConfig | None = None,
                  segmenter: Segmenter | None = None, progress: Progress = False) -> list[Tracklet]:
    """Offline stage 5 from boxes: the gaps of every merged track and beyond both its ends, as recovered
    tracklets (``recovered=True``) added to ``merge.track_of``; ``segmenter`` replaces the masks'
    (`BoxRecoverer`)."""
    rec = BoxRecoverer(seq, tracklets, merge, frames, config, fusion, segmenter)
    by_id = rec.by_id
    chains = [chain for chain in merge.chains() if rec.config.fills([by_id[t] for t in chain])]
    next_id = max((tr.id for tr in tracklets), default=0) + 1
    out = []
    found = []
    for chain in steps(chains, desc=f"box recovery {seq.name}", unit="track", progress=progress, leave=False):
        gaps = [c for a, b in zip(chain, chain[1:]) for c in rec.gap_candidates(by_id[a], by_id[b])]
        entries = rec.accepted(gaps, False)
        entries += rec.accepted(rec.end_candidates(by_id[chain[-1]], True), True)
        entries += rec.accepted(rec.end_candidates(by_id[chain[0]], False), True)
        if entries:
            found.append((chain, entries))
    # every chain's entries segmented in one pass (frame order across chains), then handed back chain by chain
    masked = iter(rec.with_masks([e for _, entries in found for e in entries],
                                 [by_id[chain[0]].class_id for chain, entries in found for _ in entries]))
    for chain, entries in found:
        tr = as_tracklet(next_id, by_id[chain[0]].class_id, [next(masked) for _ in entries])
        merge.track_of[tr.id] = merge.track_of[chain[0]]
        out.append(tr)
        next_id += 1
    return out

