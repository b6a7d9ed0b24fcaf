"""The oracle tracker: each detection takes the identity of the ground-truth mask it overlaps best.

The upper bound every table of the paper shows: the same detections (and the
same score / area filtering) as the tracker, associated perfectly.  Detections
that overlap no ground-truth object of their class get identities of their own.
"""

from __future__ import annotations

from scipy.optimize import linear_sum_assignment

from ..host.formats.mots import CAR, PEDESTRIAN
from ..host.masks import MaskStack, mask_iou
from ..host.rle import rle_pixels
from ..host.sequence import Sequence
from .config import TrackletConfig
from .evidence.depth import filtered_detections
from .records import Tracklet


def detection_owners(dets, gt, stack: MaskStack, height: int, min_iou: float = 0.0) -> list[tuple[int, int] | None]:
    """The ground-truth object ``(class, object id)`` each detection of a frame takes, or None: per class, the
    one-to-one assignment of most mask overlap, where the IoU is over ``min_iou``."""
    owner = [None] * len(dets)
    for c in (CAR, PEDESTRIAN):
        di = [j for j, d in enumerate(dets) if d.class_id == c]
        gi = [k for k in range(len(gt)) if gt.class_ids[k] == c]
        if not di or not gi:
            continue
        iou = mask_iou([dets[j].pixels for j in di], [rle_pixels(gt.masks[k]) for k in gi], stack, height)
        rows, cols = linear_sum_assignment(-iou)
        for r, col in zip(rows, cols):
            if iou[r, col] > min_iou:
                owner[di[r]] = (c, int(gt.obj_ids[gi[col]]))
    return owner


def oracle_tracklets(seq: Sequence, config: TrackletConfig | None = None) -> list[Tracklet]:
    """One tracklet per ground-truth identity (and one per unmatched detection)."""
    config = config or TrackletConfig()
    h, w = seq.image_size
    stack = MaskStack(h * w)
    by_identity: dict[tuple[int, int], Tracklet] = {}
    unmatched = 0
    for t in range(seq.num_frames):
        gt = seq.ground_truth(t)
        if gt is None:
            raise ValueError(f"the oracle needs ground truth, and sequence {seq.name} has none for frame {t}")
        dets = filtered_detections(seq, t, config)
        owner = detection_owners(dets, gt, stack, h)
        for j, d in enumerate(dets):
            key = owner[j]
            if key is None:
                unmatched += 1
                key = (d.class_id, -unmatched)
            if key not in by_identity:
                by_identity[key] = Tracklet(len(by_identity) + 1, d.class_id)
            by_identity[key].add(t, d)
    return sorted(by_identity.values(), key=lambda tr: (tr.start, tr.id))
