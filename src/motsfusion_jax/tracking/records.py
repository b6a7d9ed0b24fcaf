"""What travels between the stages (docs/tracking.md, "The layout"): one named type for each record.

* `Detection`: one usable detection of a frame, as stage 1 takes it (an evidence adds what it measured of it).
* `Tracklet`: stage 1's run of consecutive detections of one object.
* `PairToFit`: a frame pair of a tracklet with its corresponding points, what stage 3 fits.
* `TrackletMotion`: stage 3's fused 3D motion of a tracklet.
* `EndMotion`, `TrackletEnds`, `Link`, `MergeResult`: stage 4's ends, links and result.
* `FillEntry`: one recovered detection (stage 5), and `RecoveredTracklet`, a track's recovered entries.

Every evidence (`evidence.DepthEvidence`, `evidence.BoxEvidence`, ...) makes and takes these same types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..host.formats.mots import CAR, PEDESTRIAN
from ..host.rle import mask_area
from .config import LinkKind

CLASSES = (CAR, PEDESTRIAN)  # the tracked classes, in the order the stages visit them

#: what stage 5 records of every fill it makes (`FillEntry.features`): frames from the track's nearest
#: detection; bird's-eye metres from the nearest measured centre; the predicted centre's standard deviation
#: (metres, the motion model's covariance); whether that prediction extrapolates a motion (1) or is the
#: stationary fall-back (0); the mask's share of its box; the depth check's distance over its limit; the
#: IoU of the projected 3D box with the interpolated / flow-warped box
FILL_FEATURES = ("gap", "reach", "sigma", "moving", "visible", "check", "agreement")


def fill_features(gap: int, reach: float, covariance: np.ndarray, moving: float, quality: tuple[float, float, float]) -> np.ndarray:
    """One fill's `FILL_FEATURES` (``quality``: the mask's share of its box, the depth check's margin, the boxes' agreement)."""
    sigma = float(np.sqrt(max(np.trace(covariance), 0.0) / 2))
    out = np.array([gap, reach, sigma, moving, *quality], np.float64)
    assert len(out) == len(FILL_FEATURES)
    return out


@dataclass(frozen=True, eq=False)
class Detection:
    """One usable detection of a frame (its class tracked, its score over the class's threshold)."""

    index: int  # its row in the frame's `host.sequence.Detections`
    class_id: int
    score: float
    box: tuple[float, float, float, float]  # x1, y1, x2, y2 pixels
    mask: str | None  # COCO RLE, None for a 3D box without a mask
    box3d: np.ndarray | None = None  # (7,) h, w, l, x, y, z, rotation_y in the left colour camera, where the evidence keeps it


@dataclass(eq=False)
class Tracklet:
    """One object's run of consecutive detections (stage 1)."""

    id: int
    class_id: int
    frames: list[int] = field(default_factory=list)
    masks: list[str | None] = field(default_factory=list)  # RLE strings (None: a box without a mask)
    scores: list[float] = field(default_factory=list)
    boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    detections: list[int] = field(default_factory=list)  # index of each entry in its frame's Detections
    #: each entry's 3D box (h, w, l, x, y, z, rotation_y) in its frame's left colour camera, where the evidence keeps them
    boxes3d: list = field(default_factory=list)

    recovered: ClassVar[bool] = False  # made by a detector (`RecoveredTracklet`: by stage 5)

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

    def add(self, frame: int, detection: Detection) -> None:
        """Append a detection of ``frame``."""
        self.frames.append(frame)
        self.detections.append(detection.index)
        self.masks.append(detection.mask)
        self.scores.append(detection.score)
        self.boxes.append(tuple(float(v) for v in detection.box))
        if detection.box3d is not None:
            self.boxes3d.append(np.array(detection.box3d, copy=True))


@dataclass(frozen=True, eq=False)
class PairToFit:
    """A frame pair of a tracklet and its corresponding world points (stage 3 fits their motion)."""

    tracklet: Tracklet
    index: int  # the pair links tracklet.frames[index] and tracklet.frames[index + 1]
    points_t: np.ndarray  # (k, 3) world points at the first frame
    points_u: np.ndarray  # (k, 3) the same points at the second


@dataclass(eq=False)
class TrackletMotion:
    """The fused 3D motion of one tracklet (world frame; pair i links frames[i] and frames[i+1])."""

    tracklet_id: int
    frames: list[int]
    xi: np.ndarray  # (pairs, 3) se(2) motion from frame i to i+1, bird's-eye (x, z)
    rms: np.ndarray  # (pairs,) metres
    residual_norm: np.ndarray  # (pairs,) released code's residual measure
    reduced_chi2: np.ndarray  # (pairs,) the fit's objective per degree of freedom (whitened: about 1 for a rigid fit)
    num_points: np.ndarray  # (pairs,)
    covariance: np.ndarray  # (pairs, 3, 3)
    valid: np.ndarray  # (pairs,) bool: a fit with at least 3 points
    centres: np.ndarray  # (frames, 3) median of the filtered points, world; NaN where none
    centre_covariance: np.ndarray  # (frames, 3, 3) position covariance at the centre (the evidence's model)
    points: list[np.ndarray]  # per frame, the filtered world points (k, 3)
    cumulative: np.ndarray  # (frames, 3) `core.cumulative_poses`: (x, z, theta) of the motions composed from frame 0 on
    #: each centre measures a whole object (a 3D box's middle) with its own covariance, not a median of depth
    #: points (so merging neither shrinks the covariance by their number nor adds a partial view's noise)
    from_boxes: bool = False

    def near_sources(self, index: int, inward: int, count: int, trusted: np.ndarray) -> list[int]:
        """Up to ``count`` frame indices from ``index`` going ``inward`` (+1 or -1), ``index`` first,
        stopping at the first untrusted pair: the frames whose points an end is fused from."""
        sources = [index]
        i = index
        while len(sources) < count:
            nxt = i + inward
            if nxt < 0 or nxt >= len(self.frames) or not trusted[min(i, nxt)]:
                break
            sources.append(nxt)
            i = nxt
        return sources


@dataclass(eq=False)
class EndMotion:
    """What merging and recovery use of one end of a tracklet."""

    frame: int  # the reference frame: the last (first) frame with a 3D centre
    centre: np.ndarray  # (2,) bird's-eye (x, z) world centre there
    height: float  # world y of the centre there
    covariance: np.ndarray  # (2, 2) its covariance in (x, z)
    step: np.ndarray | None  # (3,) the motion model's summary of the TMR (constant turn: the median step), None without a TMR
    tmr: tuple[int, int] | None  # first and last pair index of the TMR
    spread: float  # median bird's-eye distance of the points to the centre (metres)
    points: np.ndarray  # (n, 3) the fused points near this end, in this frame (world coordinates)
    features: np.ndarray | None = None  # what else the motion model keeps of the TMR (`MotionState.features`)


@dataclass(eq=False)
class TrackletEnds:
    tracklet_id: int
    class_id: int
    start: EndMotion | None  # None until the online mode knows it
    end: EndMotion | None  # None for a tracklet without a 3D centre, or (online) one not ended yet


@dataclass(frozen=True)
class Link:
    earlier: int  # tracklet ids
    later: int
    distance: float  # average Mahalanobis distance
    kind: LinkKind  # which sides were extrapolated


@dataclass(eq=False)
class MergeResult:
    """Stage 4's result: the links chosen, every candidate scored, the ends and their predictions."""

    links: list[Link] = field(default_factory=list)
    candidates: list[Link] = field(default_factory=list)  # every candidate scored, merged or not
    ends: dict[int, TrackletEnds] = field(default_factory=dict)
    track_of: dict[int, int] = field(default_factory=dict)  # tracklet id -> id of its track's first tracklet
    #: (tracklet id, "end" or "start") -> the end's prediction away from its tracklet: (centres (steps + 1, 2),
    #: turns (steps + 1,), covariances (steps + 1, 2, 2)), reused by recovery
    extrapolations: dict = field(default_factory=dict)
    model: object | None = None  # the motion model that predicted them (a `core.motion_model.MotionModel`)

    def chains(self) -> list[list[int]]:
        """The merged tracks as lists of tracklet ids in time order."""
        out: dict[int, list[int]] = {}
        for tid, root in self.track_of.items():
            out.setdefault(root, []).append(tid)
        nxt = {link.earlier: link.later for link in self.links}
        chains = []
        for root in sorted(out):
            chain = [root]
            while chain[-1] in nxt:
                chain.append(nxt[chain[-1]])
            chains.append(chain)
        return chains


@dataclass(frozen=True, eq=False)
class FillEntry:
    """One recovered detection (stage 5): where and how the tracker filled a frame a track was not detected in."""

    frame: int
    box: tuple[float, float, float, float]
    mask: str | None  # RLE; None for a box without a mask (box evidence on boxes alone)
    centre: np.ndarray  # (3,) the predicted world centre
    features: np.ndarray  # (len(FILL_FEATURES),) what the tracker knew when it made the fill
    box3d: np.ndarray | None = None  # (7,) the predicted 3D box in the frame's left colour camera (box evidence)

    def __post_init__(self):
        assert len(self.features) == len(FILL_FEATURES)


@dataclass(frozen=True, eq=False)
class RecoveredTracklet:
    """A track's recovered entries (stage 5) under an id of their own, read as a tracklet's are."""

    id: int
    class_id: int
    entries: tuple[FillEntry, ...]  # in frame order

    recovered: ClassVar[bool] = True

    @staticmethod
    def of(new_id: int, class_id: int, entries) -> "RecoveredTracklet":
        return RecoveredTracklet(new_id, class_id, tuple(sorted(entries, key=lambda e: e.frame)))

    @property
    def frames(self) -> list[int]:
        return [e.frame for e in self.entries]

    @property
    def start(self) -> int:
        return self.entries[0].frame

    @property
    def end(self) -> int:
        return self.entries[-1].frame

    @property
    def masks(self) -> list[str | None]:
        return [e.mask for e in self.entries]

    @property
    def boxes(self) -> list[tuple[float, float, float, float]]:
        return [tuple(float(v) for v in e.box) for e in self.entries]

    @property
    def scores(self) -> list[float]:
        return [0.0] * len(self.entries)

    @property
    def detections(self) -> list[int]:
        return [-1] * len(self.entries)

    @property
    def boxes3d(self) -> list:
        """Each entry's 3D box where box evidence made them (else none)."""
        return [e.box3d for e in self.entries] if self.entries and self.entries[0].box3d is not None else []

    @property
    def centres(self) -> list[list[float]]:
        return [[float(v) for v in e.centre] for e in self.entries]

    @property
    def fill_features(self) -> list[np.ndarray]:
        return [e.features for e in self.entries]
