"""A streaming tracker: one frame of plain arrays in, each frame's reported tracks out (docs/api.md).

`OnlineTracker` is the online mode (``track --mode online``, docs/tracking.md)
taken frame by frame: `step` gives it a frame's detections, depth (or disparity),
optical flow and camera pose as NumPy arrays, and returns the frames the output
policy has decided.  The online mode reports frame ``t`` once it has seen frame
``t + d`` (``d``, `ConfirmationConfig.online_delay`, the larger of the two
classes'), so `step` returns nothing for the first ``d`` frames and then one frame
per call; `finish` returns the last ``d``.  The records equal those of
``track_sequence(seq, "online")`` on the same frames (tested, byte for byte as
KITTI MOTS files).

Each stage runs as its frames arrive, the same functions the whole-sequence
pipeline calls: stage 1's `TrackletBuilder`, the flow-linked points of each
tracklet's newest frame pair (fitted, LOF-filtered, when the pair is complete) and
the first-frame points of the new tracklets (one back-projection for both), a
tracklet's fused motion and ends when it ends, `online.OnlineMerger`'s linking and
filling of frame ``t``, the masks of frame ``t`` made non-overlapping and
numbered, and the output policy on what is known ``d`` frames later.  Memory is
bounded: the dense inputs of the last few frames, the masks of the tracklets still
active, the fitted pairs of tracklets that may still be merged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import numpy as np

from ..core.compilation import enable_compilation_cache
from ..host.formats.kitti import ROTATION_TOLERANCE, Calibration
from ..host.rle import mask_area
from ..host.sequence import DEFAULT_IMAGE_SIZE, Depth, Detections, Flow, TrackRecord
from .config import TrackerConfig
from .confirmation import FILL_FEATURES, TrackEvidence, mask_areas, reported
from .fusion import (
    PAIR_BUCKET,
    _centre_covariances,
    _entries,
    _FrameCache,
    _fit_and_fuse,
    _gather_and_filter,
    batched_fit,
    bucket,
    iter_pair_points,
    point_information,
)
from .merging import MergeResult, extrapolate_ends, extrapolation_steps, tracklet_ends
from .online import OnlineMerger, first_frame_end
from .output import separated_rles
from .recovery import Recoverer, Segmenter
from .motion_files import load as load_motion_model
from .tracklets import CLASSES, Tracklet, TrackletBuilder

#: Fitted pairs and LOF chunks of a frame are padded to a power of two, at least these: a few compiled shapes
#: serve every frame (a pair's fit and a set's inliers do not depend on the padding, `fusion._gather_and_filter`).
STREAM_PAIRS, STREAM_LOF = 64, 8


class _Stream:
    """The frames an `OnlineTracker` has been given, behind the `host.sequence.Sequence` interface the stages
    read: every frame's pose, the detections and dense inputs of the last `KEEP` frames."""

    KEEP = 3

    def __init__(self, name: str, calib: Calibration, image_size: tuple[int, int]):
        self.name, self.calib, self.image_size = name, calib, tuple(image_size)
        self._poses = np.zeros((64, 4, 4))
        self.num_frames = 0
        self._detections: dict[int, Detections] = {}
        self._flow_forward: dict[int, Flow] = {}
        self._flow_backward: dict[int, Flow] = {}
        self._depth: dict[int, Depth] = {}

    @property
    def poses(self) -> np.ndarray:
        return self._poses[: self.num_frames]

    @property
    def inputs(self) -> frozenset[str]:
        return frozenset({"masks", "depth", "flow"})

    def add(self, detections: Detections, pose: np.ndarray, depth: Depth | None, flow: Flow | None,
            flow_backward: Flow | None) -> int:
        t = self.num_frames
        if t == len(self._poses):
            self._poses = np.concatenate([self._poses, np.zeros_like(self._poses)])
        self._poses[t] = pose
        self.num_frames = t + 1
        self._detections[t] = detections
        if depth is not None:
            self._depth[t] = depth
        if flow is not None:
            self._flow_forward[t - 1] = flow
        if flow_backward is not None:
            self._flow_backward[t] = flow_backward
        for store in (self._detections, self._flow_forward, self._flow_backward, self._depth):
            for old in [k for k in store if k < t - self.KEEP]:
                del store[old]
        return t

    def detections(self, t: int) -> Detections:
        return self._detections[t]

    def flow_forward(self, t: int) -> Flow | None:
        return self._flow_forward.get(t)

    def flow_backward(self, t: int) -> Flow | None:
        return self._flow_backward.get(t)

    def depth(self, t: int) -> Depth | None:
        return self._depth.get(t)

    def ground_truth(self, t: int):
        return None


@dataclass
class _Entry:
    """One entry of a frame before the output policy: a tracklet's detection or a fill."""

    score: float
    key: int  # the track's root tracklet
    class_id: int
    mask: str
    box: tuple
    fill: np.ndarray | None = None  # a fill's `FILL_FEATURES`


@dataclass
class _Frame:
    records: list[TrackRecord] = field(default_factory=list)
    fills: dict[int, np.ndarray] = field(default_factory=dict)  # track id -> its fill's features


class OnlineTracker:
    """The online tracker, fed frame by frame with plain arrays.

    Args:
        calib: the stereo calibration (`host.formats.kitti.Calibration`, e.g. ``read_calibration``).
        image_size: ``(height, width)`` of the left colour camera's images.
        config: the settings (`tracking.TrackerConfig`, e.g. ``load_config(path)``; defaults when None).
        name: the sequence name the records carry.
        segmenter: replaces the recovered masks' segmenter (`recovery.Segmenter`).
        model: replaces the motion model ``[merging] motion_model`` names.

    Depth evidence only: a 3D detector's boxes are tracked by ``track`` (box evidence).
    """

    def __init__(self, calib: Calibration, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE, config: TrackerConfig | None = None, *,
                 name: str = "stream", segmenter: Segmenter | None = None, model=None):
        enable_compilation_cache()
        config = config or TrackerConfig()
        if config.fusion.evidence not in ("auto", "depth"):
            raise ValueError(f"OnlineTracker tracks from depth evidence; [fusion] evidence is {config.fusion.evidence!r} "
                             "(box evidence: motsfusion-jax track --mode online)")
        if not isinstance(calib, Calibration):
            raise ValueError(f"calib must be a Calibration (host.formats.kitti.read_calibration), got {type(calib).__name__}")
        self.config = config
        self.stream = _Stream(name, calib, image_size)
        self.builder = TrackletBuilder(self.stream, config.tracklets)
        self.frame_cache = _FrameCache(self.stream)  # each frame's depth mask, read once for its two pairs
        model = load_motion_model(config.merging.motion_model, config.merging) if model is None else model
        self.merge = MergeResult([], [], {}, {}, {}, model)
        recoverer = Recoverer(self.stream, [], self.merge, config.recovery, segmenter)
        self.merger = OnlineMerger(self.merge, config.merging, recoverer)
        self.horizon = extrapolation_steps(config.merging, config.recovery.max_extension)
        self.delay = max(config.confirmation.online_delay(c) for c in CLASSES)
        self.pairs: dict[int, list] = {}  # tracklet id -> its fitted pairs: (pair, fit row, src, dst, inliers)
        self.singles: dict[int, np.ndarray] = {}  # each active tracklet's first-frame points (a one-frame tracklet's fused points)
        self.starts: dict[int, object] = {}  # tracklet id -> its start as an online tracker knows it
        self.ids: dict[int, int] = {}  # track key (root tracklet id) -> output id
        self.evidence: dict[int, list] = {}  # output id -> [class id, detected frames, their scores, their masks' pixels]
        self.frames: dict[int, _Frame] = {}  # frames not yet reported
        self.emitted = 0
        from concurrent.futures import ThreadPoolExecutor

        self.worker = ThreadPoolExecutor(1, thread_name_prefix="stream-fit")  # fits pairs while the next frames run
        self.finished = False

    # ------------------------------------------------------------- input
    def _dense(self, t: int, name: str, value, channels: int):
        h, w = self.stream.image_size
        if value is None:
            return None
        value = np.asarray(value)
        shape = (h, w) if channels == 1 else (h, w, channels)
        if value.shape != shape or not np.issubdtype(value.dtype, np.floating):
            raise ValueError(f"frame {t}: {name} must be a {shape} float array, got {value.dtype} of shape {value.shape}")
        return value

    def _pose(self, t: int, pose) -> np.ndarray:
        pose = np.asarray(pose, float)
        if pose.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(pose)):
            raise ValueError(f"frame {t}: pose must be a finite (4, 4) or (3, 4) camera-to-world matrix, got "
                             f"{'shape ' + str(pose.shape) if pose.shape not in ((4, 4), (3, 4)) else 'NaN or inf'}")
        R = pose[:3, :3]
        if np.max(np.abs(R.T @ R - np.eye(3))) > ROTATION_TOLERANCE or abs(np.linalg.det(R) - 1) > ROTATION_TOLERANCE:
            raise ValueError(f"frame {t}: pose's 3x3 block is not a rotation")
        out = np.eye(4)
        out[:3] = pose[:3]
        return out

    # ------------------------------------------------------------- stages
    def step(self, masks, class_ids, scores, pose, *, boxes=None, depth=None, disparity=None, flow=None,
             flow_backward=None) -> list[TrackRecord]:
        """Track one frame; the records of the frames that became final (frame ``t - delay``), in order.

        Args:
            masks: the detections' masks: an ``(n, h, w)`` boolean array, or n COCO RLE strings or ``(h, w)``
                boolean arrays.
            class_ids: ``(n,)`` KITTI MOTS classes (1 car, 2 pedestrian; others are not tracked).
            scores: ``(n,)`` the detector's scores (probabilities for the default policy).
            pose: the camera-to-world pose ``T_world_cam`` of this frame, ``(4, 4)`` or ``(3, 4)``.
            boxes: ``(n, 4)`` ``x1, y1, x2, y2`` (default: the masks' boxes).
            depth: ``(h, w)`` metres, non-positive or NaN where unknown; or ``disparity`` (pixels) with the
                calibration's focal length and baseline.
            flow: ``(h, w, 2)`` optical flow from the previous frame to this one (pixel (u, v) of the previous
                frame moves by ``flow[v, u]``; NaN where unknown).  None for the first frame.
            flow_backward: ``(h, w, 2)`` flow from this frame to the previous one (optional).
        """
        t = self.stream.num_frames
        if self.finished:
            raise ValueError(f"frame {t}: the tracker has finished (finish() was called); make a new OnlineTracker")
        detections = Detections.of(masks, class_ids, scores, self.stream.image_size, boxes=boxes, where=f"frame {t}: ")
        pose = self._pose(t, pose)
        if depth is not None and disparity is not None:
            raise ValueError(f"frame {t}: give depth or disparity, not both")
        if disparity is not None:
            d = self._dense(t, "disparity", disparity, 1).astype(np.float32)
            with np.errstate(divide="ignore"):
                depth = np.where(d > 0, self.stream.calib.focal * self.stream.calib.baseline / np.where(d > 0, d, 1), 0.0)
        depth = self._dense(t, "depth", depth, 1)
        # copied (a program may refill its buffers for the next frame) and kept NaN-marked: the stages read
        # the pixels they need (`host.sequence.Depth.marked`, `Flow.marked`)
        depth = None if depth is None else Depth.marked(depth.astype(np.float32))
        flows = []
        for name, value in (("flow", flow), ("flow_backward", flow_backward)):
            value = self._dense(t, name, value, 2)
            if value is not None and t == 0:
                raise ValueError(f"frame {t}: the first frame has no previous frame for {name}")
            flows.append(None if value is None else Flow.marked(value.astype(np.float32)))
        previous = list(self.builder.active)
        self.stream.add(detections, pose, depth, *flows)
        self.builder.step(t)
        new = [tr for tr in self.builder.active if tr.start == t]
        first = self._project(t, previous, new)
        self._ends([tr for tr in previous if tr.frames[-1] != t], new, first)
        fills = self.merger.step(t, new)
        self._frame(t, fills)
        return self._emit(t - self.delay)

    def finish(self) -> list[TrackRecord]:
        """The records of the frames not yet reported (the last ``delay`` frames); the tracker takes no more frames."""
        self.finished = True
        self.worker.shutdown(wait=False, cancel_futures=True)
        return self._emit(self.stream.num_frames - 1)

    def _project(self, t: int, previous: list[Tracklet], new: list[Tracklet]) -> dict[int, np.ndarray]:
        """Frame t's world points in one back-projection: those of the frame pairs (t - 1, t) of the tracklets
        active at t - 1, LOF-filtered and fitted on a worker thread while the next frames' stages run (a
        tracklet's pairs are waited for when it ends), and the first-frame points of the tracklets starting at
        t (returned by tracklet id), as `fusion.first_frame_centres` samples them."""
        # a one-frame tracklet's fused points are its first frame's: the pairs leave them out
        groups = [(t - 1, [e for e in _entries(previous, t - 1) if e[3] is not None])] if t > 0 else []
        groups.append((t, [(t, tr.id, tr, None) for tr in sorted(new, key=lambda tr: tr.id)]))
        first: dict[int, np.ndarray] = {}
        pairs = list(iter_pair_points(self.stream, None, self.config.fusion, first, groups=groups, frames=self.frame_cache))
        if pairs:
            job = self.worker.submit(self._fit_pairs, pairs)
            for k, pair in enumerate(pairs):
                self.pairs.setdefault(pair[0].id, []).append((job, k))
        return first

    def _fit_pairs(self, pairs: list) -> list[tuple]:
        """``(pair, fit row, src, dst, inliers)`` of each pair: the LOF filter and the fit, as `fusion.fuse` does them."""
        fusion = self.config.fusion
        lof = sum(len(p[2]) > fusion.lof.min_points for p in pairs)
        kept, src, dst, inliers = _gather_and_filter(pairs, fusion, bucket(max(lof, 1), STREAM_LOF), STREAM_PAIRS)
        info = point_information(self.stream, kept, src, dst, inliers, fusion)
        fit = batched_fit(src, dst, inliers, info, fusion.fit)
        return [(pair, jax.tree_util.tree_map(lambda v: v[k], fit), src[k], dst[k], inliers[k]) for k, pair in enumerate(kept)]

    def _ends(self, ended: list[Tracklet], new: list[Tracklet], first: dict[int, np.ndarray]) -> None:
        """The fused motions and ends of the tracklets that ended, and their forward predictions; the starts
        of the ``new`` tracklets (their ``first`` points' centre), whose covariances come in the same call."""
        unlinked = [tr for tr in ended if tr.id not in self.starts]  # no first-frame centre: never linked or filled
        for tr in unlinked:
            self.pairs.pop(tr.id, None)
            self.singles.pop(tr.id, None)
        ended = [tr for tr in ended if tr.id in self.starts]
        fusion = self.config.fusion
        starting = [tr for tr in new if len(first[tr.id])]
        centres = [(tr.start, np.median(first[tr.id], axis=0)) for tr in starting]
        # the motions' centre covariances are filled below, in the call that gives the new tracklets' too
        motions = self._fused(ended, lambda out: None) if ended else {}
        started = _centre_covariances(self.stream, motions.values(), fusion.depth_model, centres)
        self._started(starting, centres, started, first)
        if not ended:
            return
        for tr in ended:
            self.singles.pop(tr.id, None)
        ends = tracklet_ends(ended, motions, self.config.merging, self.merge.model, starts=False)
        for tr in ended:
            start = self.starts.pop(tr.id)
            if tr.id in ends:
                ends[tr.id].start = start
            else:  # no 3D centre at all: not an end merging can use (as `online.online_ends`)
                self.merge.ends.pop(tr.id, None)
        self.merge.ends.update(ends)
        self.merge.extrapolations.update(extrapolate_ends(ends, self.horizon, self.merge.model))

    def _fused(self, ended: list[Tracklet], covariances) -> dict:
        """The ended tracklets' motions from their fitted pairs (each fitted when its second frame came), as
        `fusion.fuse` makes them; ``covariances`` fills their centre covariances (`fusion._fit_and_fuse`)."""
        rows = [job.result()[k] for tr in ended for job, k in self.pairs.pop(tr.id, [])]
        n = len(rows)
        padded = bucket(n, PAIR_BUCKET)
        max_points = self.config.fusion.max_points
        src, dst, inliers = (np.zeros((padded, max_points, 3), np.float32), np.zeros((padded, max_points, 3), np.float32),
                             np.zeros((padded, max_points), bool))
        for k, (_, _, a, b, keep) in enumerate(rows):
            src[k], dst[k], inliers[k] = a, b, keep
        # the rows' fits stacked as one padded `Se2Fit`
        pad = lambda *values: np.concatenate([np.stack(values), np.zeros((padded - n,) + np.shape(values[0]), np.asarray(values[0]).dtype)])
        fit = jax.tree_util.tree_map(pad, *[r[1] for r in rows]) if rows else None
        return _fit_and_fuse(self.stream, ended, ([r[0] for r in rows], src, dst, inliers), self.singles, self.config.fusion, fit,
                             covariances)

    def _started(self, starting: list[Tracklet], centres: list, covariances: np.ndarray, first: dict[int, np.ndarray]) -> None:
        """The tracklets starting now as an online tracker knows them (`fusion.first_frame_centres`): their first
        frame's centre, covariance and points (which are a one-frame tracklet's fused points)."""
        from .merging import TrackletEnds

        for tr, (_, centre), cov in zip(starting, centres, covariances):
            self.singles[tr.id] = first[tr.id]
            self.starts[tr.id] = first_frame_end(tr.start, centre, cov, first[tr.id], self.config.merging)
            self.merge.ends[tr.id] = TrackletEnds(tr.id, tr.class_id, self.starts[tr.id], None)

    def _frame(self, t: int, fills: list) -> None:
        """Frame t's entries made non-overlapping (`output.separated_rles`, as `output.to_tracks`) and numbered."""
        h, w = self.stream.image_size
        entries = []
        for tr in sorted(self.builder.active, key=lambda tr: (tr.start, tr.id)):
            if tr.frames[-1] == t:
                entries.append(_Entry(tr.scores[-1], self.merge.track_of[tr.id], tr.class_id, tr.masks[-1], tr.boxes[-1]))
        for track, (frame, box, mask, centre, features) in sorted(fills, key=lambda f: f[0].root):
            entries.append(_Entry(0.0, track.root, track.last.class_id, mask, tuple(float(v) for v in box), features))
        for key in sorted({e.key for e in entries if e.key not in self.ids}, key=str):
            self.ids[key] = len(self.ids) + 1
        frame = self.frames.setdefault(t, _Frame())
        entries.sort(key=lambda e: -e.score)
        for e, mask in zip(entries, separated_rles([e.mask for e in entries], (h, w), self.stream.depth, t)):
            tid = self.ids[e.key]
            if e.fill is None:
                evidence = self.evidence.setdefault(tid, [e.class_id, [], [], []])
                evidence[1].append(t)
                evidence[2].append(e.score)
                evidence[3].append(np.nan if e.mask is None else mask_area(e.mask))
            if mask is None:
                continue  # every pixel went to other masks
            frame.records.append(TrackRecord(t, tid, e.class_id, e.score, e.box, mask, (h, w)))
            if e.fill is not None:
                frame.fills[tid] = e.fill
        frame.records.sort(key=lambda r: r.track_id)

    def _emit(self, last: int) -> list[TrackRecord]:
        """The records of frames ``emitted .. last`` under the output policy, judged on what is known now."""
        out = []
        evidence = {}  # the evidence of the tracks in these frames (a track whose every detection lost its pixels has some)
        for t in range(self.emitted, last + 1):
            frame = self.frames.pop(t, _Frame())
            records = frame.records
            for r in records:
                if r.track_id not in evidence:
                    c, f, s, a = self.evidence.get(r.track_id, (r.class_id, [], [], []))
                    evidence[r.track_id] = TrackEvidence(c, np.asarray(f, int), np.asarray(s, float), np.asarray(a, float))
            if records:
                is_fill = np.array([r.track_id in frame.fills for r in records], bool)
                features = np.full((len(records), len(FILL_FEATURES)), np.nan)
                for i in np.flatnonzero(is_fill):
                    features[i] = frame.fills[records[i].track_id]
                keep = reported(np.full(len(records), t), np.array([r.track_id for r in records]), evidence,
                                self.config.confirmation, online=True, recovered=is_fill, features=features,
                                areas=mask_areas(records))
                out += [r for r, k in zip(records, keep) if k]
            self.emitted = t + 1
        return out
