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
from typing import Literal

import numpy as np

from ..host.formats.mots import CAR, PEDESTRIAN
from ..host.sequence import Tracks
from .config import NO_GAP_LIMIT, check_choices  # ``max_fill_gap`` without a limit (recovery's own reach, ``RecoveryConfig``, bounds the fills)

#: what stage 5 records of every fill it makes (`recovery.fill_features`): frames from the track's nearest
#: detection; bird's-eye metres from the nearest measured centre; the predicted centre's standard deviation
#: (metres, the motion model's covariance); whether that prediction extrapolates a motion (1) or is the
#: stationary fall-back (0); the mask's share of its box; the depth check's distance over its limit; the
#: IoU of the projected 3D box with the interpolated / flow-warped box
FILL_FEATURES = ("gap", "reach", "sigma", "moving", "visible", "check", "agreement")
#: the logistic model's inputs: the fill's features, scaled to about unit range, and its track's evidence
FILL_INPUTS = ("gap / 10", "reach / 5 m", "sigma / 1 m", "moving", "visible", "check", "agreement", "mean score",
               "log(detections) / 3")
_SCALE = np.array([10.0, 5.0, 1.0, 1.0, 1.0, 1.0, 1.0])

#: the fill models `experiments/tune.py` fitted on the fills of all twelve training sequences (simulated
#: detections), bias first, then one weight per `FILL_INPUTS`
CAR_FILL_MODEL = (
    -2.7006051432375537, -3.0380709651565985, -3.4360208820489526,
    -2.1048019581732746, 2.41423056631682, 4.273534901102543,
    0.31556931812346417, 1.9960414877368926, 0.7363187583377419,
    0.40750161414953345,
)
PEDESTRIAN_FILL_MODEL = (
    -1.2362172062552232, -4.933531344124949, -0.3792405502303548,
    -3.674235681563728, 1.0453641913176426, 3.8707955511486,
    1.190945229194828, 1.0335472168557218, 0.02523583848977332,
    1.3229461016500224,
)


@dataclass(frozen=True)
class ConfirmationConfig:
    """Output policy: which tracks are reported (chosen by cross-validation, docs/tracking.md)."""

    # Defaults: chosen on the twelve KITTI training sequences (simulated detections, scores in [0, 1]);
    # 1 / 0.0 / 1 / NO_GAP_LIMIT / () reports every track and every fill.
    car_min_detections: int = 3
    pedestrian_min_detections: int = 2
    car_min_mean_score: float = 0.9  # in the detector's score units
    pedestrian_min_mean_score: float = 0.0
    car_min_detections_to_fill: int = 1  # recovered entries need this many detections in their track
    pedestrian_min_detections_to_fill: int = 1
    car_max_fill_gap: int = NO_GAP_LIMIT  # frames from a recovered entry to the track's nearest detection
    pedestrian_max_fill_gap: int = NO_GAP_LIMIT  # (the fill model judges the distance, among the rest)
    car_fill_model: tuple[float, ...] = CAR_FILL_MODEL  # logistic weights, bias first, over FILL_INPUTS; (): confidence 1
    pedestrian_fill_model: tuple[float, ...] = PEDESTRIAN_FILL_MODEL
    car_min_fill_confidence: float = 0.5  # a fill is reported when its confidence is at least this
    pedestrian_min_fill_confidence: float = 0.5
    # How a track's detection scores are averaged: "mean" of the scores, or "logit": the mean of their log-odds
    # mapped back to a probability (naive Bayes over the detections; one confident detection outweighs a doubtful
    # one as the detector's own logits do; AB3DMOT's track filter averages PointRCNN's logits).
    score_average: Literal["mean", "logit"] = "mean"
    # Frames the online mode waits beyond ``min_detections - 1`` before it reports a frame: more of the track's
    # detections judged (its average score above all), for a longer delay.
    online_extra_delay: int = 0

    def __post_init__(self):
        check_choices(self)
        for name in ("car_min_detections", "pedestrian_min_detections", "car_min_detections_to_fill",
                     "pedestrian_min_detections_to_fill", "car_max_fill_gap", "pedestrian_max_fill_gap"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.online_extra_delay < 0:
            raise ValueError(f"online_extra_delay must be at least 0, got {self.online_extra_delay}")
        for name in ("car_fill_model", "pedestrian_fill_model"):
            model = tuple(float(v) for v in getattr(self, name))
            if len(model) not in (0, len(FILL_INPUTS) + 1):
                raise ValueError(f"{name} must hold {len(FILL_INPUTS) + 1} weights (bias, then {', '.join(FILL_INPUTS)}) "
                                 f"or none, got {len(model)}")
            object.__setattr__(self, name, model)

    def min_detections(self, class_id: int) -> int:
        return {CAR: self.car_min_detections, PEDESTRIAN: self.pedestrian_min_detections}[class_id]

    def min_mean_score(self, class_id: int) -> float:
        return {CAR: self.car_min_mean_score, PEDESTRIAN: self.pedestrian_min_mean_score}[class_id]

    def min_detections_to_fill(self, class_id: int) -> int:
        return {CAR: self.car_min_detections_to_fill, PEDESTRIAN: self.pedestrian_min_detections_to_fill}[class_id]

    def max_fill_gap(self, class_id: int) -> int:
        return {CAR: self.car_max_fill_gap, PEDESTRIAN: self.pedestrian_max_fill_gap}[class_id]

    def fill_model(self, class_id: int) -> tuple[float, ...]:
        return {CAR: self.car_fill_model, PEDESTRIAN: self.pedestrian_fill_model}[class_id]

    def min_fill_confidence(self, class_id: int) -> float:
        return {CAR: self.car_min_fill_confidence, PEDESTRIAN: self.pedestrian_min_fill_confidence}[class_id]

    def online_delay(self, class_id: int) -> int:
        """Frames the online mode waits before it reports a frame of this class."""
        return self.min_detections(class_id) - 1 + self.online_extra_delay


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


def _logistic(logit: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(logit, -50, 50)))


def fill_confidence(model: tuple[float, ...], inputs: np.ndarray) -> np.ndarray:
    """The probability that each fill is right under a logistic ``model`` (bias first); 1 without a model."""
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
             online: bool = False, recovered: np.ndarray | None = None, features: np.ndarray | None = None) -> np.ndarray:
    """Which result entries ``(frames[i], track_ids[i])`` the policy reports (a bool per entry).

    Offline, a track's detected entries are reported all or none; ``online``,
    entry ``i`` is judged on the track's detections up to ``frames[i]`` plus
    the class's delay.  ``recovered`` marks stage 5's fills, which also need
    the fill thresholds and, under a fill model, ``features`` (one
    `FILL_FEATURES` row per entry, read at the fills; the track's evidence
    is the same the other thresholds judge, online what was known when the
    entry is reported).
    """
    frames, track_ids = np.asarray(frames, int), np.asarray(track_ids, int)
    recovered = np.zeros(len(frames), bool) if recovered is None else np.asarray(recovered, bool)
    keep = np.zeros(len(frames), bool)
    for tid in np.unique(track_ids):
        at = np.flatnonzero(track_ids == tid)
        ev = evidence[int(tid)]
        cls = ev.class_id
        if online:
            n, mean = ev.known_at(frames[at] + config.online_delay(cls), config.score_average)
        else:
            n, mean = np.full(len(at), ev.detections), np.full(len(at), ev.average_score(config.score_average))
        keep[at] = (n >= config.min_detections(cls)) & (mean >= config.min_mean_score(cls))
        fill = recovered[at]
        if fill.any():
            gap = ev.gap_to_detection(frames[at][fill], online)
            keep[at[fill]] &= (n[fill] >= config.min_detections_to_fill(cls)) & (gap <= config.max_fill_gap(cls))
            model = config.fill_model(cls)
            if len(model):
                if features is None:
                    raise ValueError("a fill model needs the fills' features (stage 5 records them)")
                inputs = fill_inputs(np.asarray(features)[at[fill]], mean[fill], n[fill])
                keep[at[fill]] &= fill_confidence(model, inputs) >= config.min_fill_confidence(cls)
    return keep


def fill_rows(entries: list[tuple[int, int]], fills: dict[tuple[int, int], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For result entries ``(frame, track id)``: which are fills (keys of ``fills``), and their
    `FILL_FEATURES` rows (NaN for the others), as `reported` takes them."""
    is_fill = np.array([e in fills for e in entries], bool)
    features = np.full((len(entries), len(FILL_FEATURES)), np.nan)
    for i in np.flatnonzero(is_fill):
        features[i] = fills[entries[i]]
    return is_fill, features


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
                    online, is_fill, features)
    return Tracks(tracks.sequence, tracks.num_frames, tuple(r for r, k in zip(records, keep) if k))
