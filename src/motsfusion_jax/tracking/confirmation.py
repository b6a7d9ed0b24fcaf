"""The track-level output policy: which tracks a run reports.

A detector's isolated false positives (one- and two-frame blobs on the
background, low-scoring boxes) become tracks of their own, and a MOTS result
that writes every detection passing the per-frame score threshold counts each
of them as a false positive.  Trackers that report only *confirmed* tracks
(SORT, ByteTrack and their descendants wait for a few consecutive matches)
avoid most of them.  Here a track is reported when the evidence over its
detections says it is an object: at least ``min_detections`` detections whose
mean score is at least ``min_mean_score`` (per class).

Offline modes judge the whole track (they can look ahead).  The online mode
judges each frame ``t`` on what it knows at frame ``t + delay``: the track's
detections up to that frame.  Its delay is ``min_detections - 1`` frames, the
shortest wait after which a track detected in consecutive frames is reported
from its first frame on: the online mode reports frame ``t`` once frame
``t + min_detections - 1`` has been seen.

Recovered entries (stage 5's fills) are reported under stricter evidence:
the track needs ``min_detections_to_fill`` detections, and a fill at most
``max_fill_gap`` frames from the track's nearest detection (online: its last
one so far) is kept.  A fill far from any measurement, or on a track the
detector barely saw, is more often wrong than right.

The thresholds were chosen by cross-validation over the training sequences
(``experiments/tune.py``; docs/tracking.md gives the held-out figures).  Recovered
entries never count as evidence: they are made from the track itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..host.formats.mots import CAR, PEDESTRIAN
from ..host.sequence import Tracks

#: ``max_fill_gap`` without a limit (recovery's own reach, ``RecoveryConfig``, bounds the fills)
NO_GAP_LIMIT = 1_000_000


@dataclass(frozen=True)
class ConfirmationConfig:
    """Output policy: which tracks are reported (chosen by cross-validation, docs/tracking.md)."""

    # Defaults: chosen on the twelve KITTI training sequences (simulated detections, scores in [0, 1]);
    # 1 / 0.0 / 1 / NO_GAP_LIMIT reports every track and every fill.
    car_min_detections: int = 3
    pedestrian_min_detections: int = 3
    car_min_mean_score: float = 0.9  # in the detector's score units
    pedestrian_min_mean_score: float = 0.0
    car_min_detections_to_fill: int = 1  # recovered entries need this many detections in their track
    pedestrian_min_detections_to_fill: int = 1
    car_max_fill_gap: int = 2  # frames from a recovered entry to the track's nearest detection
    pedestrian_max_fill_gap: int = 2

    def __post_init__(self):
        for name in ("car_min_detections", "pedestrian_min_detections", "car_min_detections_to_fill",
                     "pedestrian_min_detections_to_fill", "car_max_fill_gap", "pedestrian_max_fill_gap"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")

    def min_detections(self, class_id: int) -> int:
        return {CAR: self.car_min_detections, PEDESTRIAN: self.pedestrian_min_detections}[class_id]

    def min_mean_score(self, class_id: int) -> float:
        return {CAR: self.car_min_mean_score, PEDESTRIAN: self.pedestrian_min_mean_score}[class_id]

    def min_detections_to_fill(self, class_id: int) -> int:
        return {CAR: self.car_min_detections_to_fill, PEDESTRIAN: self.pedestrian_min_detections_to_fill}[class_id]

    def max_fill_gap(self, class_id: int) -> int:
        return {CAR: self.car_max_fill_gap, PEDESTRIAN: self.pedestrian_max_fill_gap}[class_id]

    def online_delay(self, class_id: int) -> int:
        """Frames the online mode waits before it reports a frame of this class."""
        return self.min_detections(class_id) - 1


@dataclass(frozen=True)
class TrackEvidence:
    """What the detector saw of one track: its detections' frames and scores (sorted by frame)."""

    class_id: int
    frames: np.ndarray  # (n,) int
    scores: np.ndarray  # (n,) float

    @property
    def detections(self) -> int:
        return len(self.frames)

    @property
    def mean_score(self) -> float:
        return float(self.scores.mean()) if len(self.scores) else 0.0

    def gap_to_detection(self, frames: np.ndarray, online: bool = False) -> np.ndarray:
        """Frames from each of ``frames`` to the nearest detection (``online``: the last one at or before it)."""
        if not len(self.frames):
            return np.full(len(frames), NO_GAP_LIMIT + 1)
        i = np.searchsorted(self.frames, frames, side="right")
        before = np.where(i > 0, frames - self.frames[np.maximum(i - 1, 0)], NO_GAP_LIMIT + 1)
        if online:
            return before
        after = np.where(i < len(self.frames), self.frames[np.minimum(i, len(self.frames) - 1)] - frames, NO_GAP_LIMIT + 1)
        return np.minimum(before, after)

    def known_at(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detections and their mean score counting only the detections up to each of ``frames``."""
        n = np.searchsorted(self.frames, frames, side="right")
        total = np.concatenate([[0.0], np.cumsum(self.scores)])[n]
        return n, np.where(n > 0, total / np.maximum(n, 1), 0.0)


def track_evidence(tracklets, track_ids: dict[int, int]) -> dict[int, TrackEvidence]:
    """Each reported track id's evidence, from the detector's entries of its tracklets (recovered ones excluded)."""
    frames: dict[int, list] = {}
    scores: dict[int, list] = {}
    classes: dict[int, int] = {}
    for tr in tracklets:
        tid = track_ids.get(tr.id)
        if tid is None:
            continue
        classes.setdefault(tid, tr.class_id)
        if not tr.recovered:
            frames.setdefault(tid, []).extend(tr.frames)
            scores.setdefault(tid, []).extend(tr.scores)
    out = {}
    for tid, cls in classes.items():
        f = np.asarray(frames.get(tid, []), int)
        s = np.asarray(scores.get(tid, []), float)
        order = np.argsort(f, kind="stable")
        out[tid] = TrackEvidence(cls, f[order], s[order])
    return out


def reported(frames: np.ndarray, track_ids: np.ndarray, evidence: dict[int, TrackEvidence], config: ConfirmationConfig,
             online: bool = False, recovered: np.ndarray | None = None) -> np.ndarray:
    """Which result entries ``(frames[i], track_ids[i])`` the policy reports (a bool per entry).

    Offline, a track's detected entries are reported all or none; ``online``,
    entry ``i`` is judged on the track's detections up to ``frames[i]`` plus
    the class's delay.  ``recovered`` marks stage 5's fills, which also need
    the fill thresholds.
    """
    frames, track_ids = np.asarray(frames, int), np.asarray(track_ids, int)
    recovered = np.zeros(len(frames), bool) if recovered is None else np.asarray(recovered, bool)
    keep = np.zeros(len(frames), bool)
    for tid in np.unique(track_ids):
        at = np.flatnonzero(track_ids == tid)
        ev = evidence[int(tid)]
        cls = ev.class_id
        if online:
            n, mean = ev.known_at(frames[at] + config.online_delay(cls))
        else:
            n, mean = np.full(len(at), ev.detections), np.full(len(at), ev.mean_score)
        keep[at] = (n >= config.min_detections(cls)) & (mean >= config.min_mean_score(cls))
        fill = recovered[at]
        if fill.any():
            gap = ev.gap_to_detection(frames[at][fill], online)
            keep[at[fill]] &= (n[fill] >= config.min_detections_to_fill(cls)) & (gap <= config.max_fill_gap(cls))
    return keep


def confirmed_tracks(tracks: Tracks, evidence: dict[int, TrackEvidence], config: ConfirmationConfig, online: bool = False,
                     recovered: set[tuple[int, int]] = frozenset()) -> Tracks:
    """``tracks`` with only the entries the policy reports; ``recovered`` holds the (frame, track id) of the fills."""
    records = tracks.records
    keep = reported(np.array([r.frame for r in records], int), np.array([r.track_id for r in records], int), evidence, config,
                    online, np.array([(r.frame, r.track_id) in recovered for r in records], bool))
    return Tracks(tracks.sequence, tracks.num_frames, tuple(r for r, k in zip(records, keep) if k))
