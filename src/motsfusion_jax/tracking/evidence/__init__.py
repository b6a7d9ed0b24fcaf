"""Evidence: what measures an object in 3D, as a strategy every stage is given (docs/tracking.md, "Evidence").

The stages exist once (`tracklets`, `fusion`, `merging`, `recovery`, `output`); what differs between a
sequence of masks with depth and flow, and one of a 3D detector's boxes, is the handful of operations an
`Evidence` does for them:

* stage 1: a frame's usable `records.Detection` s (`detections`) and the cost of continuing each tracklet with
  each of them (`association`), with what it keeps of a tracklet between frames (`added`, `released`);
* stage 3: the corresponding world points of a tracklet's frame pairs (`pair_points`), padded and filtered
  for the batched fit (`padded`), their weights (`information`), the fit's settings (`fit_config`), and the
  covariance of every fused centre (`centre_covariances`); a new tracklet's start as an online tracker knows
  it (`first_centre`);
* stage 5: a `recovery.Recoverer` that predicts the missing detections (`recoverer`);
* the output: whether its results have masks (`masks`) and whether a fill is an amodal box, as KITTI's are (`amodal_fills`).

`DepthEvidence` is the paper's (masks through the depth map, followed by the optical flow), `BoxEvidence`
a 3D detector's boxes, `BoxCentredDepthEvidence` the paper's with every centre measured by its detection's
box.  A new kind of evidence (a LiDAR point cloud, say) is one new class with these methods, handed to
`tracking.track_sequence(evidence=...)` or `OnlineTracker(evidence=...)`; no stage changes.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ...core.settings import FitConfig
from ...host.sequence import evidence_for as chosen_evidence
from ..config import RecoveryConfig, TrackerConfig
from ..records import Detection, MergeResult, PairToFit, Tracklet, TrackletMotion

#: ``(t, entries)`` of `fusion.pair_groups`: each entry ``(t, tracklet id, tracklet, pair index or None)``
PairGroup = tuple[int, list]


class Evidence(Protocol):
    """What the stages ask of a sequence's measurements (module docstring); one object per sequence."""

    name: str  # what the results say measured them: "depth", "boxes", "both"
    config: TrackerConfig  # the settings a sequence is tracked with under this evidence
    whole_objects: bool  # each centre is a whole object's (a 3D box's middle), so a track's motion shows between centres
    claim_frames: int  # frames a missed tracklet still claims its detections in stage 1 (0: none)
    masks: bool  # the results have masks (KITTI MOTS files)
    amodal_fills: bool  # a fill's box is a whole (amodal) object's, as KITTI's boxes are
    fit_config: FitConfig  # how its pairs are fitted

    def detections(self, t: int) -> list[Detection]:
        """Frame t's usable detections (tracked class, over the class's score threshold, measurable)."""

    def association(self, t: int, tracklets: list[Tracklet], detections: list[Detection]) -> tuple[np.ndarray, np.ndarray]:
        """``(cost, accept)``, both ``(tracklets, detections)``: the assignment's cost of continuing each tracklet
        (of one class, ended before t or at t - 1) with each detection of frame t, and which pairs may be linked."""

    def added(self, tracklet: Tracklet, t: int, detection: Detection) -> None:
        """``detection`` was appended to ``tracklet`` at frame t."""

    def released(self, tracklet: Tracklet) -> None:
        """``tracklet`` takes no more detections (and claims none)."""

    def pair_points(self, groups: Iterable[PairGroup], singles: dict[int, np.ndarray]) -> Iterator[PairToFit]:
        """The corresponding world points of every pair of ``groups`` (in frame order), and in ``singles`` the
        points of every one-frame entry (pair index None) by tracklet id."""

    def padded(self, pairs: Iterable[PairToFit], streaming: bool = False) -> tuple[list[PairToFit], np.ndarray, np.ndarray, np.ndarray]:
        """``(pairs, src, dst, inliers)``: the pairs as a list and their points padded for one batched fit, with
        which of them to fit (``streaming``: a few pairs a frame, padded to small shapes)."""

    def information(self, pairs: list[PairToFit], src: np.ndarray, dst: np.ndarray, inliers: np.ndarray) -> np.ndarray | None:
        """Per-point 2x2 information matrices of the fit's residuals (padded like ``src``), or None (unweighted)."""

    def centre_covariances(self, motions: list[TrackletMotion], starts: list[tuple[Tracklet, np.ndarray]] = (),
                           ends_only: bool = False) -> np.ndarray:
        """Fill every motion's ``centre_covariance`` (``ends_only``: at least that of its last centre, what the online
        mode's ends need); return the covariances ``(len(starts), 3, 3)`` of ``starts``' first-frame centres (a new
        tracklet and its centre)."""

    def first_centre(self, tracklet: Tracklet, points: np.ndarray) -> np.ndarray | None:
        """A new tracklet's centre from its first frame's points (None where they give none)."""

    def whole_object(self, tracklet: Tracklet) -> bool:
        """Whether a new tracklet's first centre is a whole object's, with its own covariance (a 3D box's)."""

    def recoverer(self, tracklets: list[Tracklet], merge: MergeResult, config: RecoveryConfig, segmenter=None):
        """The `recovery.Recoverer` of this sequence's missing detections under ``config``, its masks from ``segmenter``
        (a `segmenters.Segmenter`; None: the evidence's own)."""


@dataclass(frozen=True)
class Models:
    """The objects a configuration names, made once at the entry point (`resolve`) and passed down."""

    motion: object  # `core.motion_model.MotionModel`: how ends are summarised and predicted
    depth: object  # `core.depth_model.DepthModel`: a depth map's point uncertainty
    box: object  # `core.box_model.BoxModel`: a 3D detector's centre uncertainty


def resolve(config: TrackerConfig, motion=None) -> Models:
    """The motion, depth and box models ``config`` names (``motion``, a model object, replaces the first)."""
    from ...core.box_model import RangeBoxNoise
    from ...core.depth_model import depth_model
    from ..motion_files import load

    rows = [config.fusion.box_noise.car, config.fusion.box_noise.pedestrian]
    box = RangeBoxNoise(np.array([r[:2] for r in rows], np.float32), np.array([r[2:] for r in rows], np.float32))
    return Models(load(config.merging.motion_model, config.merging) if motion is None else motion,
                  depth_model(config.fusion.depth_model), box)


def evidence_for(seq, config: TrackerConfig, models: Models, name: str | None = None):
    """The evidence ``config`` asks for on ``seq`` (``name`` overrides it; ``auto``: boxes where the detections carry 3D
    boxes, else depth, `host.sequence.evidence_for`), with the settings it tracks with (``.config``:
    `TrackerConfig.for_evidence`)."""
    name = name or chosen_evidence(config.fusion.evidence, seq.inputs)
    if name == "depth":
        from .depth import DepthEvidence

        return DepthEvidence(seq, config, models)
    if name == "both":
        from .boxes import BoxCentredDepthEvidence

        return BoxCentredDepthEvidence(seq, config, models)
    if name == "boxes":
        from .boxes import BoxEvidence

        return BoxEvidence(seq, config.for_evidence("boxes"), models)
    raise ValueError(f"unknown evidence {name!r} (depth, boxes, both or auto)")


__all__ = ["Evidence", "Models", "PairGroup", "chosen_evidence", "evidence_for", "resolve"]
