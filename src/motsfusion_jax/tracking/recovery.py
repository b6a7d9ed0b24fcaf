"""Stage 5: missing-detection recovery (MOTSFusion paper, Sec. III "Missing Detection Recovery"; docs/tracking.md).

For every frame between two merged tracklets, and frame by frame beyond both ends of every track, the
evidence's `Recoverer` predicts the object from its extrapolated 3D motion and checks what it would add:

* depth evidence (`evidence.depth.DepthRecoverer`): the centre (between merged tracklets, the forward
  prediction of the earlier and the backward prediction of the later blended linearly in time), a 3D box of
  the class's fixed size there, heading along the motion when the object moves more than
  ``heading_min_motion`` per frame, else along the main axis of its bird's-eye points (PCA); a 2D box from the
  projected 3D box combined with the box interpolated between the tracklets and the previous box moved by the
  median flow inside it (released weights 0.5 / 0.4 / 0.1 for interpolated / flow / projected; the weights of
  missing terms are shared out among the others); a mask from a `segmenters.Segmenter`; and the depth check:
  the mask's depth taken back to 3D must lie near the predicted centre (median bird's-eye distance under
  min(``check_max``, ``check_factor`` x the same spread on the real detections at the tracklet ends);
  ``check_end`` at track ends).  An occluder puts the points far in front, so an occluded frame is not filled.
* box evidence (`evidence.boxes.BoxRecoverer`): the end's detected size and heading (turned as predicted) at
  the predicted centre, an amodal box projected into the image, kept when it lies in front of the camera
  and at least half inside the image.

Every accepted fill is a `records.FillEntry` carrying what the tracker knew when it made it
(`records.FILL_FEATURES`); the output policy turns them into the fill's confidence
(`confirmation.fill_confidence`).

At track ends the fill goes on frame by frame until the check fails, the box leaves the image,
``max_extension`` frames have been filled, or the sequence ends.  Tracks with fewer than
``min_track_length`` detected frames are not filled at all: a detector's one-frame false positive would
otherwise be extended into many.  Nor are tracks none of whose tracklets spans ``min_tracklet_length``
frames: on the KITTI replay such tracks are, almost all, false-positive blobs on the static background, one
frame each, chained by the stationary fall-back of stage 4, and filling their gaps only adds false
positives (docs/tracking.md).  For the same reason a track is extended beyond an end only when the tracklet
at that end spans ``min_tracklet_length`` frames.
"""

from __future__ import annotations

from typing import Protocol

from ..host.progress import Progress
from .config import RecoveryConfig
from .records import FillEntry, MergeResult, RecoveredTracklet, Tracklet


class Recoverer(Protocol):
    """Predicts a sequence's missing detections (each evidence has one: `evidence.Evidence.recoverer`)."""

    def fill_chains(self, chains: list[list[Tracklet]], progress: Progress = False) -> list[list[FillEntry]]:
        """Every gap of every chain (merged tracklets in time order) and beyond both its ends: each chain's fills."""

    def extend_one(self, tracklet: Tracklet, frame_from: int, frame_to: int, prev_box, reference_box) -> FillEntry | None:
        """The fill of ``frame_to``, next to ``frame_from`` beyond the track's last (or first) tracklet ``tracklet``
        (``prev_box``: the box at ``frame_from``; ``reference_box``: the tracklet's real one there), or None."""

    def fill_between(self, earlier: Tracklet, later: Tracklet, frames: range) -> list[FillEntry]:
        """The fills of ``frames`` (inside the gap between two merged tracklets) that pass the check, as
        `fill_chains` fills that gap (the online mode's fills of the gap a link closes within its delay)."""


def recover(tracklets: list[Tracklet], merge: MergeResult, recoverer: Recoverer, config: RecoveryConfig, *,
            progress: Progress = False) -> list[RecoveredTracklet]:
    """Offline stage 5: every filled track's recovered entries as one `RecoveredTracklet` (ids after the
    tracklets'), added to ``merge.track_of``; ``progress`` (`host.progress.steps`) follows the recoverer's work."""
    by_id = {tr.id: tr for tr in tracklets}
    chains = [[by_id[t] for t in chain] for chain in merge.chains()]
    chains = [chain for chain in chains if config.fills(chain)]
    next_id = max((tr.id for tr in tracklets), default=0) + 1
    out = []
    for chain, entries in zip(chains, recoverer.fill_chains(chains, progress)):
        if not entries:
            continue
        tr = RecoveredTracklet.of(next_id, chain[0].class_id, entries)
        merge.track_of[tr.id] = merge.track_of[chain[0].id]
        out.append(tr)
        next_id += 1
    return out
