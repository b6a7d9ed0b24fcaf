"""Box evidence: tracking from a 3D detector's boxes (docs/tracking.md, "Evidence").

A 3D detector (PointRCNN on LiDAR) measures each object's centre and heading directly, to a few centimetres,
where the paper's fusion estimates them from the pixels of a mask through a stereo depth map, uncertain by
metres at 40 m.  `BoxEvidence` takes the stages' 3D measurements from the boxes, and needs no masks, flow or
depth:

* every frame's usable detections (a tracked class, the class's score threshold, a 3D box) as world-frame
  centres, headings and covariances, one `core.box_model.box_measurements` call for all the frames there are;
* stage 1: per class, each tracklet's centre predicted one frame ahead at its mean velocity over its last
  ``TrackletConfig.box_velocity_frames`` frames (a new tracklet stands still), Hungarian assignment on the
  bird's-eye distance to the detections' centres, pairs further apart than the class's ``box_distance``
  rejected.  A tracklet missed in a frame still claims, for ``box_claim_frames`` frames after, the detections at
  its predicted centre (they start new tracklets that merging joins) against a neighbour that would take them;
* stage 3: each box as its 8 corners (`core.box_corners`; its heading turned by pi where the detector flipped it
  against the tracklet's previous box, and held fixed for a class whose headings do not measure its turn,
  ``FusionConfig.box_heading``), every frame pair's motion from the batched plain fit: between two boxes
  exactly the motion from one box's pose to the next, its residual how much the detected size changed.  A
  centre is its box's middle, its covariance the box model's (`core.box_model.RangeBoxNoise`);
* stage 5 (`BoxRecoverer`): boxes where a track has no detection, between merged tracklets and beyond a
  track's ends, from the motion model's predictions: the end's detected size and heading (turned as predicted)
  at the predicted centre, projected into the image.  Masks, where the detections have them, come from a
  `segmenters.Segmenter` (`segmenters.BoxSilhouetteSegmenter` by default).

`BoxCentredDepthEvidence` (``evidence = "both"``) is the paper's depth evidence with every centre, and its
covariance, measured by the detection's 3D box (the motions still fitted to the masks' points).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import jax
import numpy as np

from ...core import box_corners, bucket
from ...core.box_model import box_measurements
from ...host.rle import pixels_to_rle
from ...host.sequence import Sequence
from ..config import RecoveryConfig, TrackerConfig
from ..geometry import Reconstruction, box_iou, gap_frames, median_point, predicted_centre, predicted_covariance, predicted_turn, project_boxes
from ..records import CLASSES, FILL_FEATURES, Detection, FillEntry, MergeResult, PairToFit, Tracklet, TrackletMotion, fill_features
from ..segmenters import BoxSilhouetteSegmenter, PredictedObject, Segmenter, box_share
from .depth import STREAM_PAIRS, DepthEvidence, pad_point_sets

BOX_BUCKET = 1024  # boxes of one core call are padded to a power of two, at least this
#: the frame pairs of one sequence's box fit are padded to a power of two, at least this: a pair of 8 corners
#: costs the batched fit next to nothing (8192 pairs about 5 ms on a 2-core CPU, 256 under 1), while every
#: padded size is a program compiled in a cold process (about a second each), and this one size holds every
#: KITTI training sequence's pairs
BOX_PAIR_BUCKET = 8192
CORNERS = 8
CORNER_BUCKET = 64  # the boxes of one corners call are padded to a power of two, at least this (the online mode's frame has a few)


@dataclass(frozen=True, eq=False)
class BoxDetection(Detection):
    """A detection with what box evidence measures of it, in the world frame."""

    centre: np.ndarray = field(default=None)  # (3,) the box's middle
    heading: float = 0.0  # bird's-eye heading of its length axis
    covariance: np.ndarray = field(default=None)  # (3, 3) of the centre

    @property
    def dims(self) -> np.ndarray:
        """``(h, w, l)`` metres."""
        return self.box3d[:3]


def measure_boxes(seq: Sequence, frames: range, config: TrackerConfig, model) -> list[list[BoxDetection]]:
    """``frames``' detections of a tracked class, over the class's score threshold, with a 3D box, measured in
    the world frame by ``model`` (a `core.box_model.BoxModel`; one `core.box_model.box_measurements` call)."""
    kept = []
    for t in frames:
        dets = seq.detections(t)
        if dets.boxes3d is None or not len(dets):
            kept.append((dets, np.zeros(0, int)))
            continue
        threshold = np.array([config.tracklets.score_threshold[c] if c in CLASSES else np.inf for c in dets.class_ids])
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
        poses[:n] = np.repeat(seq.poses[list(frames)], counts, axis=0)
        index[:n] = np.concatenate([d.class_ids[k] for d, k in kept]) - 1
    found = box_measurements(model, boxes3d, poses, index)
    centres, headings, covs = (np.asarray(a, np.float64)[:n] for a in (found.centres, found.headings, found.covariances))
    out, start = [], 0
    for dets, k in kept:
        out.append([BoxDetection(int(j), int(dets.class_ids[j]), float(dets.scores[j]), tuple(dets.boxes[j]),
                                 dets.masks[j] if dets.masks is not None else None, dets.boxes3d[j].copy(),
                                 centre=centres[start + i], heading=float(headings[start + i]), covariance=covs[start + i])
                    for i, j in enumerate(k)])
        start += len(k)
    return out


class MeasuredBoxes:
    """A sequence's usable boxes (`measure_boxes`), measured on first need: the frames not measured yet, up to the
    last the sequence has (a whole sequence, or the frames a stream has given since), in one call."""

    def __init__(self, seq: Sequence, config: TrackerConfig, model):
        self.seq, self.config, self.model = seq, config, model
        self.frames: list[list[BoxDetection]] = []
        self.by_index: list[dict[int, BoxDetection]] = []  # the same, each frame's by detection index

    def _measure(self, t: int) -> None:
        if t >= len(self.frames):
            found = measure_boxes(self.seq, range(len(self.frames), self.seq.num_frames), self.config, self.model)
            self.frames += found
            self.by_index += [{d.index: d for d in frame} for frame in found]

    def at(self, t: int) -> list[BoxDetection]:
        """Frame t's usable boxes."""
        self._measure(t)
        return self.frames[t]

    def indexed(self, t: int) -> dict[int, BoxDetection]:
        """Frame t's usable boxes by detection index."""
        self._measure(t)
        return self.by_index[t]


@jax.jit
def _corners(centres, headings, dims):
    return box_corners(centres, headings, dims)


def corners_of(boxes: list[tuple[np.ndarray, float, np.ndarray]]) -> list[np.ndarray]:
    """Each ``(centre, heading, dims)`` box's 8 world corners, one core call (padded to a power of two)."""
    n = len(boxes)
    size = bucket(n, CORNER_BUCKET)
    centres = np.zeros((size, 3), np.float32)
    headings = np.zeros(size, np.float32)
    dims = np.ones((size, 3), np.float32)
    for i, (c, h, d) in enumerate(boxes):
        centres[i], headings[i], dims[i] = c, h, d
    corners = np.asarray(_corners(centres, headings, dims), np.float64)[:n]
    return list(corners)


class BoxEvidence:
    """A 3D detector's boxes on one sequence (module docstring; the `evidence.Evidence` protocol)."""

    name = "boxes"
    whole_objects = True
    amodal_fills = True

    def __init__(self, seq: Sequence, config: TrackerConfig, models):
        self.seq, self.config, self.models = seq, config, models
        self.claim_frames = config.tracklets.box_claim_frames
        self.masks = "masks" in seq.inputs
        self.fit_config = dataclasses.replace(config.fusion.fit, robust=None)  # the plain fit: exact between two boxes
        self.boxes = MeasuredBoxes(seq, config, models.box)
        self.history: dict[int, list[np.ndarray]] = {}  # tracklet id -> its last bird's-eye centres (stage 1's prediction)
        self._geometry: dict[int, _Geometry] = {}  # tracklet id -> its entries' geometry so far

    # ---------------------------------------------------------------- stage 1
    def detections(self, t: int) -> list[BoxDetection]:
        """Frame t's usable boxes; the frames not measured yet are measured in one call (a whole sequence at once)."""
        return self.boxes.at(t)

    def predicted(self, tracklet: Tracklet, t: int) -> np.ndarray:
        """The tracklet's bird's-eye centre at frame t: its last centre moved on at its mean velocity over its last
        ``box_velocity_frames`` frames (default 2: the last two; a new tracklet stands still).  A box's centre is
        uncertain by a few tenths of a metre far away, about a pedestrian's step per frame: the velocity of the
        last two alone carries that noise twice over into the prediction."""
        last = self.history[tracklet.id]
        return last[-1] + (t - tracklet.end) * (last[-1] - last[0]) / (len(last) - 1) if len(last) > 1 else last[-1]

    def association(self, t: int, tracklets: list[Tracklet], detections: list[BoxDetection]) -> tuple[np.ndarray, np.ndarray]:
        """The bird's-eye distance of each tracklet's predicted centre to each detection's; at most ``box_distance``."""
        predicted = np.array([self.predicted(tr, t) for tr in tracklets])
        centres = np.array([d.centre[[0, 2]] for d in detections])
        d = np.hypot(*(predicted[:, None, :] - centres[None, :, :]).transpose(2, 0, 1))
        bound = self.config.tracklets.box_distance[detections[0].class_id]
        return np.where(d <= bound, d, 1e6), d <= bound

    def added(self, tracklet: Tracklet, t: int, detection: BoxDetection) -> None:
        history = self.history.setdefault(tracklet.id, [])
        history.append(detection.centre[[0, 2]])
        del history[:-self.config.tracklets.box_velocity_frames]

    def released(self, tracklet: Tracklet) -> None:
        self.history.pop(tracklet.id, None)

    def geometry(self, tracklet: Tracklet) -> "_Geometry":
        """A tracklet's entries as measured (world centres, headings, dims, covariances): the headings turned by
        multiples of pi so that each is within pi/2 of the one before (a detector's box is symmetric: a heading
        off by pi is the same box, flipped), or all zero for a class whose headings are not used."""
        found = self._geometry.setdefault(tracklet.id, _Geometry())
        if len(found.headings) < len(tracklet.frames):
            use = self.config.fusion.box_heading[tracklet.class_id]
            for t, j in zip(tracklet.frames[len(found.headings):], tracklet.detections[len(found.headings):]):
                d = self.boxes.indexed(t)[j]
                heading = float(d.heading) if use else 0.0
                if use and found.headings:
                    heading += np.pi * np.round((found.headings[-1] - heading) / np.pi)
                found.add(d, heading)
        return found

    # ---------------------------------------------------------------- stage 3
    def pair_points(self, groups: Iterable[tuple[int, list]], singles: dict[int, np.ndarray]) -> Iterator[PairToFit]:
        """Each pair's two boxes as their corners, every box of the groups in one core call."""
        boxes, wanted = [], []  # the boxes whose corners the entries take, and each entry's (tracklet, pair index or None)
        for _, group in groups:
            for _, _, tr, i in group:
                g = self.geometry(tr)
                for j in ((0,) if i is None else (i, i + 1)):
                    boxes.append((g.centres[j], g.headings[j], g.dims[j]))
                wanted.append((tr, i))
        corners = iter(corners_of(boxes))
        for tr, i in wanted:
            if i is None:
                singles[tr.id] = next(corners)
            else:
                yield PairToFit(tr, i, next(corners), next(corners))

    def padded(self, pairs: Iterable[PairToFit], streaming: bool = False):
        pairs = list(pairs)
        src, dst, valid = pad_point_sets([(p.points_t, p.points_u) for p in pairs],
                                         bucket(len(pairs), STREAM_PAIRS if streaming else BOX_PAIR_BUCKET), CORNERS)
        return pairs, src, dst, valid

    def information(self, pairs, src, dst, inliers) -> None:
        return None

    def centre_covariances(self, motions: list[TrackletMotion], starts: list[tuple[Tracklet, np.ndarray]] = (),
                           ends_only: bool = False) -> np.ndarray:
        """Each centre's covariance is its box's (the box model's, measured with it), for every frame."""
        for mo in motions:
            mo.from_boxes = True
            for j, cov in enumerate(self._geometry[mo.tracklet_id].covariances[:len(mo.frames)]):
                mo.centre_covariance[j] = cov
        return np.array([self.geometry(tr).covariances[0] for tr, _ in starts]).reshape(-1, 3, 3)

    def first_centre(self, tracklet: Tracklet, points: np.ndarray) -> np.ndarray:
        return median_point(points)

    def whole_object(self, tracklet: Tracklet) -> bool:
        return True

    # ---------------------------------------------------------------- stage 5
    def recoverer(self, tracklets: list[Tracklet], merge: MergeResult, config: RecoveryConfig, segmenter: Segmenter | None = None):
        c = config
        # masks only for a sequence whose detections have them (MOTS results); boxes alone need none
        segmenter = (segmenter or BoxSilhouetteSegmenter(c.depth_tolerance, c.relative_tolerance)) if self.masks else None
        return BoxRecoverer(self.seq, self, merge, config, segmenter)


@dataclass(eq=False)
class _Geometry:
    """A tracklet's boxes so far (`BoxEvidence.geometry`)."""

    centres: list = field(default_factory=list)  # (3,) world middles
    headings: list = field(default_factory=list)  # continuous bird's-eye headings (or zeros)
    dims: list = field(default_factory=list)  # (h, w, l)
    covariances: list = field(default_factory=list)  # (3, 3) of the centres

    def add(self, detection: BoxDetection, heading: float) -> None:
        self.centres.append(detection.centre)
        self.headings.append(heading)
        self.dims.append(detection.dims)
        self.covariances.append(detection.covariance)


class BoxCentredDepthEvidence(DepthEvidence):
    """Evidence ``both``: the paper's stages (`DepthEvidence`), with every fused centre and its covariance measured
    by the detection's 3D box instead, for each tracklet whose every detection has one (the others keep their depth
    centres).  Online, a new tracklet starts from its first detection's box where it has one."""

    name = "both"

    def __init__(self, seq: Sequence, config: TrackerConfig, models):
        super().__init__(seq, config, models)
        self.boxes = MeasuredBoxes(seq, config, models.box)
        self.indices: dict[int, list[int]] = {}  # tracklet id -> its detections' indices in their frames

    def pair_points(self, groups: Iterable[tuple[int, list]], singles: dict[int, np.ndarray]) -> Iterator[PairToFit]:
        def noted(groups):
            for t, group in groups:
                for _, _, tr, _ in group:
                    self.indices[tr.id] = tr.detections
                yield t, group

        return super().pair_points(noted(groups), singles)

    def _first_box(self, tracklet: Tracklet) -> BoxDetection | None:
        return self.boxes.indexed(tracklet.start).get(tracklet.detections[0])

    def whole_object(self, tracklet: Tracklet) -> bool:
        """Whether a new tracklet's start is its first detection's box."""
        return self._first_box(tracklet) is not None

    def first_centre(self, tracklet: Tracklet, points: np.ndarray) -> np.ndarray | None:
        box = self._first_box(tracklet)
        return super().first_centre(tracklet, points) if box is None else box.centre

    def centre_covariances(self, motions: list[TrackletMotion], starts: list[tuple[Tracklet, np.ndarray]] = (),
                           ends_only: bool = False) -> np.ndarray:
        found = np.array(super().centre_covariances(motions, starts, ends_only))
        for k, (tr, _) in enumerate(starts):
            box = self._first_box(tr)
            if box is not None:
                found[k] = box.covariance
        for mo in motions:
            boxes = [self.boxes.indexed(t).get(d) for t, d in zip(mo.frames, self.indices[mo.tracklet_id])]
            if any(b is None for b in boxes):
                continue
            mo.centres = np.array([b.centre for b in boxes])
            mo.centre_covariance = np.array([b.covariance for b in boxes])
            mo.from_boxes = True
        return found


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
    """Stage 5 from boxes: the predicted boxes of merged tracks' gaps and ends (module docstring; `recovery.Recoverer`)."""

    def __init__(self, seq: Sequence, evidence: BoxEvidence, merge: MergeResult, config: RecoveryConfig | None = None,
                 segmenter: Segmenter | None = None):
        self.seq, self.evidence, self.merge = seq, evidence, merge
        self.config = config or RecoveryConfig()
        self.segmenter = segmenter

    def _side(self, tracklet: Tracklet, side: str):
        """(reconstruction, heading, dims) of a tracklet's end (``"end"``) or start, or None without one."""
        rec = Reconstruction.of(self.merge, tracklet.id, side)
        if rec is None:
            return None
        g = self.evidence.geometry(tracklet)
        headings, dims = np.array(g.headings, np.float64), np.array(g.dims).reshape(-1, 3)
        near = slice(-5, None) if side == "end" else slice(0, 5)
        end = rec.end
        index = tracklet.frames.index(end.frame) if end.frame in tracklet.frames else (-1 if side == "end" else 0)
        return rec, float(headings[index]), np.median(dims[near], axis=0)

    def gap_candidates(self, earlier: Tracklet, later: Tracklet, frames: range | None = None) -> list[_Candidate]:
        """A box for every frame strictly between two merged tracklets (``frames``: those of them; default all)."""
        a_side, b_side = self._side(earlier, "end"), self._side(later, "start")
        if a_side is None or b_side is None:
            return []
        (rec_a, head_a, dims_a), (rec_b, head_b, dims_b) = a_side, b_side
        head_b += np.pi * np.round((head_a - head_b) / np.pi)
        a, b = earlier.end, later.start
        box_a, box_b = np.asarray(earlier.boxes[-1]), np.asarray(later.boxes[0])
        out = []
        for f in gap_frames(a, b, frames):
            w = (f - a) / (b - a)
            ka, kb = f - rec_a.end.frame, rec_b.end.frame - f
            centre = (1 - w) * predicted_centre(rec_a, ka) + w * predicted_centre(rec_b, kb)
            heading = (1 - w) * (head_a + predicted_turn(rec_a, ka)) + w * (head_b + predicted_turn(rec_b, kb))
            cov_a, moving_a = predicted_covariance(rec_a, ka)
            cov_b, moving_b = predicted_covariance(rec_b, kb)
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
            centre = predicted_centre(rec, k)
            cov, moving = predicted_covariance(rec, k)
            out.append(_Candidate(f, centre, heading + predicted_turn(rec, k), dims, cov, float(moving), abs(f - edge),
                                  float(np.hypot(*(centre[[0, 2]] - rec.end.centre))), tuple(reference)))
        return out

    def accepted(self, candidates: list[_Candidate], stop_at_first_miss: bool) -> list[tuple[FillEntry, float]]:
        """The candidates whose projected box lies in front of the camera and at least half inside the image, as
        fill entries without masks, each with its heading (``visible``: the box's share inside the image); with
        ``stop_at_first_miss`` (a track's end) none after the first that fails.  One core call projects them all."""
        if not candidates:
            return []
        uv, z, middle, rotation_y = project_boxes(self.seq, [c.frame for c in candidates], np.array([c.centre for c in candidates]),
                                                  np.array([c.heading for c in candidates]), np.array([c.dims for c in candidates]))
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
            features = fill_features(c.gap, c.reach, c.covariance, c.moving, (inside / full, 0.0, box_iou(box, c.reference)))
            bottom = middle[i] + np.array([0.0, 0.5 * c.dims[0], 0.0])  # the box's bottom centre, as detections give it
            box3d = np.array([*c.dims, *bottom, rotation_y[i]], np.float64)
            out.append((FillEntry(c.frame, tuple(float(v) for v in box), None, c.centre, features, box3d), c.heading))
        return out

    def with_masks(self, found: list[tuple[FillEntry, float]], class_ids: list[int]) -> list[FillEntry]:
        """`accepted`'s entries (each of class ``class_ids[i]``), each with its mask where the sequence's detections
        have masks: the segmenter's (`segmenters.BoxSilhouetteSegmenter` by default) as RLE, none when it shows
        ``min_mask_area`` pixels or fewer; the ``visible`` feature then becomes the mask's share of its 2D box.
        The entries are segmented in frame order, so that each frame's depth is read once."""
        out = [entry for entry, _ in found]
        if self.segmenter is None:
            return out
        h, w = self.seq.image_size
        for i in sorted(range(len(found)), key=lambda i: found[i][0].frame):
            entry, heading = found[i]
            prediction = PredictedObject(entry.frame, class_ids[i], entry.centre, heading, np.zeros((0, 3)), np.inf, entry.box3d[:3])
            pixels = self.segmenter(self.seq, entry.frame, entry.box, prediction)
            if pixels is not None and len(pixels) > self.config.min_mask_area:
                features = entry.features.copy()
                features[FILL_FEATURES.index("visible")] = box_share(pixels, entry.box)
                out[i] = dataclasses.replace(entry, mask=pixels_to_rle(pixels, h, w), features=features)
        return out

    def fill_chains(self, chains: list[list[Tracklet]], progress=False) -> list[list[FillEntry]]:
        """The gaps of every chain (merged tracklets in time order) and beyond both its ends: each chain's fills;
        every chain's entries segmented in one pass (frame order across chains)."""
        found = []
        for chain in chains:
            gaps = [c for a, b in zip(chain, chain[1:]) for c in self.gap_candidates(a, b)]
            entries = self.accepted(gaps, False)
            entries += self.accepted(self.end_candidates(chain[-1], True), True)
            entries += self.accepted(self.end_candidates(chain[0], False), True)
            found.append(entries)
        masked = iter(self.with_masks([e for entries in found for e in entries],
                                      [chain[0].class_id for chain, entries in zip(chains, found) for _ in entries]))
        return [[next(masked) for _ in entries] for entries in found]

    def fill_between(self, earlier: Tracklet, later: Tracklet, frames: range) -> list[FillEntry]:
        """The fills of ``frames`` inside the gap between two merged tracklets (`recovery.Recoverer`)."""
        found = self.accepted(self.gap_candidates(earlier, later, frames), False)
        return self.with_masks(found, [earlier.class_id] * len(found))

    def extend_one(self, tracklet: Tracklet, frame_from: int, frame_to: int, prev_box, reference_box) -> FillEntry | None:
        """One frame beyond a track's end (the online mode's fill of the current frame), or None."""
        found = self.accepted(self.end_candidates(tracklet, frame_to > frame_from, range(frame_to, frame_to + 1)), True)
        return self.with_masks(found, [tracklet.class_id])[0] if found else None

