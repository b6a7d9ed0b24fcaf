"""The track-level output policy: which tracks a run reports.

A detector's isolated false positives (one- and two-frame blobs on the
background, low-scoring boxes) become tracks of their own, and a MOTS result
that writes every detection passing the per-frame score threshold counts each
of them as a false positive.  Trackers that report only *confirmed* tracks
(SORT, ByteTrack and their descendants wait for a few consecutive matches)
avoid most of them.  Here a track is reported when the evidence over its
detections says it is an object: at least ``min_detections`` detections whose
mean score is at least ``min_mean_score`` (per class).  Inside a reported track,
an entry is left out when its detection scored under ``min_detection_score``
or its mask covers fewer than ``min_mask_area`` pixels (a far or mostly hidden
object, whose mask rarely overlaps it at IoU 0.5).  An *entry model* weighs
those signs together instead of one threshold each (the mask-area floor then
holds for fills only): a logistic model
(``entry_model``, `entry_inputs`) of the probability that a detected entry
matches an object, from its detection's score, its mask's pixels, the share of
the detection's mask it kept where masks overlapped, its track's evidence and
its distance from the track's ends, fitted on the entries of the training
sequences' tracks (`entry_rows`, ``experiments/tune.py``).  An entry is
reported when that probability is at least ``min_entry_confidence``.

Offline modes judge the whole track (they can look ahead).  The online mode
judges each frame ``t`` on what it knows at frame ``t + delay``: the track's
detections up to that frame.  Its delay is ``min_detections - 1`` frames, the
shortest wait after which a track detected in consecutive frames is reported
from its first frame on: the online mode reports frame ``t`` once frame
``t + min_detections - 1`` has been seen.  What it judges early in a track is
its first few detections, whose scores run lower than a whole track's, so it
may have thresholds of its own (``online_min_detections``,
``online_min_mean_score``) and wait ``online_extra_delay`` more frames: a
track then needs ``online_min_detections`` of the detections up to ``t +
delay``, ``delay = online_min_detections - 1 + online_extra_delay``.

Recovered entries (stage 5's fills) can be held to stricter evidence: the
track needs ``min_detections_to_fill`` detections, and a fill at most
``max_fill_gap`` frames from the track's nearest detection (online: its last
one so far) is kept (by default neither limits: the fill model below judges).
A fill far from any measurement, or on a track the detector barely saw, is
more often wrong than right.

Each fill also has a *confidence*, the probability that it is right (matches
its object), from what the tracker knew when it made it: the fill's own
`FILL_FEATURES` (recorded by stage 5) and its track's evidence (mean detection
score and detections; online: those known when the fill is reported), through a logistic model
(``*_fill_model``, `fill_confidence`) fitted on audited fills of the training
sequences (`fit_fill_model`).  A fill is reported only when its confidence is
at least ``*_min_fill_confidence``: at 0.5, where a fill is more likely right
than wrong, so that it is expected to remove a false negative more often than
it adds a false positive.  An empty model gives every fill confidence 1.

The thresholds were chosen by cross-validation over the training sequences
(``experiments/tune.py``; docs/tracking.md gives the held-out figures).  Recovered
entries never count as evidence: they are made from the track itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..host.rle import mask_area
from ..host.sequence import Tracks

# the output policy's settings live with every other setting; named here too, where they are used
from .config import CAR_FILL_MODEL, ENTRY_INPUTS, FILL_INPUTS, NO_GAP_LIMIT, PEDESTRIAN_FILL_MODEL, ConfirmationConfig  # noqa: F401
from .records import FILL_FEATURES

_SCALE = np.array([10.0, 5.0, 1.0, 1.0, 1.0, 1.0, 1.0])

@dataclass(frozen=True)
class TrackEvidence:
    """What the detector saw of one track: its detections' frames, scores and mask pixels (sorted by frame)."""

    class_id: int
    frames: np.ndarray  # (n,) int
    scores: np.ndarray  # (n,) float
    areas: np.ndarray | None = None  # (n,) float: each detection's own mask's pixels (NaN: no mask); None: unknown

    @property
    def detections(self) -> int:
        return len(self.frames)

    @property
    def mean_score(self) -> float:
        return float(self.scores.mean()) if len(self.scores) else 0.0

    def average_score(self, how: str = "mean") -> float:
        """The scores' average (`ConfirmationConfig.score_average`): their mean, or the probability of their mean log-odds."""
        if how == "mean":
            return self.mean_score
        return float(_logistic(np.mean(log_odds(self.scores)))) if len(self.scores) else 0.0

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

    def scores_at(self, frames: np.ndarray) -> np.ndarray:
        """The score of the track's detection at each of ``frames`` (inf where it has none there)."""
        return self._at(self.scores, frames, np.inf)

    def areas_at(self, frames: np.ndarray) -> np.ndarray:
        """The pixels of the track's detected mask at each of ``frames`` (NaN where it has none, or none known)."""
        return self._at(self.areas, frames, np.nan)

    def _at(self, values: np.ndarray | None, frames: np.ndarray, missing: float) -> np.ndarray:
        frames = np.asarray(frames, int)
        if not len(self.frames) or values is None:
            return np.full(len(frames), missing)
        i = np.minimum(np.searchsorted(self.frames, frames), len(self.frames) - 1)
        return np.where(self.frames[i] == frames, np.asarray(values, float)[i], missing)

    def known_at(self, frames: np.ndarray, how: str = "mean") -> tuple[np.ndarray, np.ndarray]:
        """Detections and their average score (`average_score`) counting only the detections up to each of ``frames``."""
        n = np.searchsorted(self.frames, frames, side="right")
        values = self.scores if how == "mean" else log_odds(self.scores)
        average = np.concatenate([[0.0], np.cumsum(values)])[n] / np.maximum(n, 1)
        if how != "mean":
            average = _logistic(average)
        return n, np.where(n > 0, average, 0.0)


def log_odds(p: np.ndarray) -> np.ndarray:
    """``log(p / (1 - p))`` of probabilities, clipped to +-36 (float64's last distinguishable odds)."""
    p = np.clip(np.asarray(p, np.float64), 2.3e-16, 1 - 1.2e-16)
    return np.clip(np.log(p) - np.log1p(-p), -36.0, 36.0)


def fill_inputs(features: np.ndarray, mean_score: np.ndarray, detections: np.ndarray) -> np.ndarray:
    """The logistic model's `FILL_INPUTS` of fills with these `FILL_FEATURES` rows, on tracks with this
    mean detection score and number of detections: (m, len(FILL_INPUTS))."""
    features = np.asarray(features, np.float64).reshape(-1, len(FILL_FEATURES))
    n = np.maximum(np.asarray(detections, np.float64), 1.0)
    return np.column_stack([features / _SCALE, mean_score, np.log(n) / 3])


def entry_inputs(scores: np.ndarray, areas: np.ndarray, kept: np.ndarray, mean_score: np.ndarray, detections: np.ndarray,
                 ends: np.ndarray) -> np.ndarray:
    """The entry model's `ENTRY_INPUTS` of detected entries: their detections' scores, their masks' pixels, the
    share of the detection's mask each keeps, their tracks' average score and detections, and frames from the
    track's nearer end (first or last detection): (m, len(ENTRY_INPUTS))."""
    odds = lambda p: np.clip(log_odds(p), -12.0, 12.0) / 6
    return np.column_stack([odds(scores), np.log(np.maximum(np.asarray(areas, np.float64), 1.0)) / 3,
                            np.clip(np.nan_to_num(np.asarray(kept, np.float64), nan=1.0), 0.0, 1.0), odds(mean_score),
                            np.log(np.maximum(np.asarray(detections, np.float64), 1.0)) / 3,
                            np.log1p(np.clip(np.asarray(ends, np.float64), 0, ENDS_CAP)) / 2])


#: frames from a track's end beyond which an entry counts as inside it (`entry_inputs`): as far ahead as the
#: online mode sees under a delay of 9 frames (PointRCNN's policy), so that an entry deep inside a track has
#: the same input in both modes
ENDS_CAP = 9


def _logistic(logit: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(logit, -50, 50)))


def fill_confidence(model: tuple[float, ...], inputs: np.ndarray) -> np.ndarray:
    """The probability that each fill (or detected entry, `entry_inputs`) is right under a logistic ``model``
    (bias first); 1 without a model."""
    inputs = np.asarray(inputs, np.float64)
    if not len(model):
        return np.ones(len(inputs))
    return _logistic(model[0] + inputs @ np.asarray(model[1:], np.float64))


def fit_fill_model(inputs: np.ndarray, right: np.ndarray, ridge: float = 1.0, iterations: int = 50) -> tuple[float, ...]:
    """Logistic regression of ``right`` (bool per fill) on ``inputs`` (`fill_inputs`) by Newton's method
    (iteratively reweighted least squares) with an L2 penalty ``ridge`` on the weights (not the bias):
    the model's weights, bias first.  A handful of fills gives a model near the base rate."""
    x = np.column_stack([np.ones(len(inputs)), np.asarray(inputs, np.float64)])
    y = np.asarray(right, np.float64)
    if not len(y):
        return ()
    penalty = np.full(x.shape[1], float(ridge))
    penalty[0] = 1e-6
    w = np.zeros(x.shape[1])
    for _ in range(iterations):
        p = _logistic(x @ w)
        gradient = x.T @ (p - y) + penalty * w
        hessian = (x * (p * (1 - p))[:, None]).T @ x + np.diag(penalty)
        step = np.linalg.solve(hessian, gradient)
        w -= step
        if np.max(np.abs(step)) < 1e-9:
            break
    return tuple(float(v) for v in w)


def track_evidence(tracklets, track_ids: dict[int, int]) -> dict[int, TrackEvidence]:
    """Each reported track id's evidence, from the detector's entries of its tracklets (recovered ones excluded):
    their frames, scores and masks' pixels (NaN for a box without a mask)."""
    frames: dict[int, list] = {}
    scores: dict[int, list] = {}
    areas: dict[int, list] = {}
    classes: dict[int, int] = {}
    for tr in tracklets:
        tid = track_ids.get(tr.id)
        if tid is None:
            continue
        classes.setdefault(tid, tr.class_id)
        if not tr.recovered:
            frames.setdefault(tid, []).extend(tr.frames)
            scores.setdefault(tid, []).extend(tr.scores)
            masks = tr.masks if len(tr.masks) == len(tr.frames) else [None] * len(tr.frames)  # a tracklet of boxes may keep none
            areas.setdefault(tid, []).extend(np.nan if m is None else mask_area(m) for m in masks)
    out = {}
    for tid, cls in classes.items():
        f = np.asarray(frames.get(tid, []), int)
        order = np.argsort(f, kind="stable")
        out[tid] = TrackEvidence(cls, f[order], np.asarray(scores.get(tid, []), float)[order],
                                 np.asarray(areas.get(tid, []), float)[order])
    return out


def _judged(ev: TrackEvidence, frames: np.ndarray, config: ConfirmationConfig, online: bool) -> tuple[np.ndarray, np.ndarray]:
    """A track's detections and their average score as the policy judges its entries at ``frames``: all of
    them offline; online, those up to each frame plus the class's delay."""
    if online:
        return ev.known_at(frames + config.online_delay(ev.class_id), config.score_average)
    return np.full(len(frames), ev.detections), np.full(len(frames), ev.average_score(config.score_average))


def reported(frames: np.ndarray, track_ids: np.ndarray, evidence: dict[int, TrackEvidence], config: ConfirmationConfig,
             online: bool = False, recovered: np.ndarray | None = None, features: np.ndarray | None = None,
             areas: np.ndarray | None = None) -> np.ndarray:
    """Which result entries ``(frames[i], track_ids[i])`` the policy reports (a bool per entry).

    Offline, a track's detected entries are reported all or none (but for those
    whose own score is below ``min_detection_score``); ``online``,
    entry ``i`` is judged on the track's detections up to ``frames[i]`` plus
    the class's delay.  ``recovered`` marks stage 5's fills, which also need
    the fill thresholds and, under a fill model, ``features`` (one
    `FILL_FEATURES` row per entry, read at the fills; the track's evidence
    is the same the other thresholds judge, online what was known when the
    entry is reported).  ``areas`` (pixels of each entry's mask; NaN where it
    has none) is needed under a ``min_mask_area``, where no smaller mask is
    reported (under an entry model: no smaller fill), and under an ``entry_model``, which judges each detected entry
    with a mask (`entry_inputs`; its detection's own mask's pixels come from
    the evidence's ``areas``).
    """
    frames, track_ids = np.asarray(frames, int), np.asarray(track_ids, int)
    recovered = np.zeros(len(frames), bool) if recovered is None else np.asarray(recovered, bool)
    keep = np.zeros(len(frames), bool)
    for tid in np.unique(track_ids):
        at = np.flatnonzero(track_ids == tid)
        ev = evidence[int(tid)]
        cls = ev.class_id
        n, mean = _judged(ev, frames[at], config, online)
        need, floor = config.thresholds(cls, online)
        keep[at] = (n >= need) & (mean >= floor)
        fill = recovered[at]
        detected = at[~fill]
        entry_model = config.entry_model[cls]
        if config.min_mask_area[cls] > 0:
            if areas is None:
                raise ValueError("a minimum mask area needs the entries' mask areas")
            # an entry without a mask stays; under an entry model, which weighs a detected mask's size with the
            # rest, the floor holds for fills only
            floored = at[fill] if len(entry_model) else at
            keep[floored] &= ~(np.asarray(areas, float)[floored] < config.min_mask_area[cls])
        if config.min_detection_score[cls] > 0 and len(detected):
            keep[detected] &= ev.scores_at(frames[detected]) >= config.min_detection_score[cls]
        if len(entry_model) and len(detected):
            if areas is None:
                raise ValueError("an entry model needs the entries' mask areas")
            pixels = np.asarray(areas, float)[detected]
            inputs = _entry_inputs(ev, frames[detected], pixels, n[~fill], mean[~fill], online)
            # an entry without a mask (box evidence) is not judged
            keep[detected] &= (fill_confidence(entry_model, inputs) >= config.min_entry_confidence[cls]) | ~np.isfinite(pixels)
        if fill.any():
            gap = ev.gap_to_detection(frames[at][fill], online)
            keep[at[fill]] &= (n[fill] >= config.min_detections_to_fill[cls]) & (gap <= config.max_fill_gap[cls])
            model = config.fill_model[cls]
            if len(model):
                if features is None:
                    raise ValueError("a fill model needs the fills' features (stage 5 records them)")
                inputs = fill_inputs(np.asarray(features)[at[fill]], mean[fill], n[fill])
                keep[at[fill]] &= fill_confidence(model, inputs) >= config.min_fill_confidence[cls]
    return keep


def _entry_inputs(ev: TrackEvidence, frames: np.ndarray, pixels: np.ndarray, n: np.ndarray, mean: np.ndarray, online: bool) -> np.ndarray:
    """`entry_inputs` of one track's detected entries at ``frames`` with masks of ``pixels``, its evidence
    ``n`` detections of average score ``mean`` as the thresholds judge it (online: known when reported)."""
    if not len(ev.frames):
        return entry_inputs(np.full(len(frames), np.inf), pixels, np.ones(len(frames)), mean, n, np.zeros(len(frames)))
    # the track's last detection known when the entry is judged (offline: its last one)
    last = ev.frames[np.maximum(n, 1) - 1] if online else ev.frames[-1]
    ends = np.minimum(frames - ev.frames[0], last - frames)
    return entry_inputs(ev.scores_at(frames), pixels, pixels / ev.areas_at(frames), mean, n, ends)


def entry_rows(frames: np.ndarray, track_ids: np.ndarray, evidence: dict[int, TrackEvidence], config: ConfirmationConfig,
               areas: np.ndarray, online: bool = False) -> np.ndarray:
    """The entry model's `ENTRY_INPUTS` row of each result entry ``(frames[i], track_ids[i])`` as `reported`
    computes it under ``config`` (its track's evidence as the thresholds judge it): what an entry model is fitted on."""
    frames, track_ids = np.asarray(frames, int), np.asarray(track_ids, int)
    rows = np.full((len(frames), len(ENTRY_INPUTS)), np.nan)
    for tid in np.unique(track_ids):
        at = np.flatnonzero(track_ids == tid)
        ev = evidence[int(tid)]
        n, mean = _judged(ev, frames[at], config, online)
        rows[at] = _entry_inputs(ev, frames[at], np.asarray(areas, float)[at], n, mean, online)
    return rows


def fill_rows(entries: list[tuple[int, int]], fills: dict[tuple[int, int], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For result entries ``(frame, track id)``: which are fills (keys of ``fills``), and their
    `FILL_FEATURES` rows (NaN for the others), as `reported` takes them."""
    is_fill = np.array([e in fills for e in entries], bool)
    features = np.full((len(entries), len(FILL_FEATURES)), np.nan)
    for i in np.flatnonzero(is_fill):
        features[i] = fills[entries[i]]
    return is_fill, features


def mask_areas(records) -> np.ndarray:
    """Pixels of each record's mask (NaN for a box without one), as `reported` takes them."""
    return np.array([np.nan if r.rle is None else mask_area(r.rle) for r in records], float)


def confirmed_tracks(tracks: Tracks, evidence: dict[int, TrackEvidence], config: ConfirmationConfig, online: bool = False,
                     recovered: set[tuple[int, int]] | dict[tuple[int, int], np.ndarray] = frozenset()) -> Tracks:
    """``tracks`` with only the entries the policy reports; ``recovered`` holds the (frame, track id) of the
    fills, or maps them to their `FILL_FEATURES` (needed under a fill model)."""
    records = tracks.records
    entries = [(r.frame, r.track_id) for r in records]
    if isinstance(recovered, dict):
        is_fill, features = fill_rows(entries, recovered)
    else:
        is_fill, features = np.array([e in recovered for e in entries], bool), None
    keep = reported(np.array([r.frame for r in records], int), np.array([r.track_id for r in records], int), evidence, config,
                    online, is_fill, features, mask_areas(records))
    return Tracks(tracks.sequence, tracks.num_frames, tuple(r for r, k in zip(records, keep) if k))
