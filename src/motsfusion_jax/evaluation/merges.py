"""How well 3D merging bridged occlusions: links and gaps judged against the ground truth.

Each tracklet gets the ground-truth identity its masks match (mask IoU >= 0.5)
in most of its frames, or none.  A link is *correct* when both tracklets have
the same identity, *wrong* when both have identities and they differ, and
*unjudged* when one has none (a false-positive tracklet).  A full-occlusion gap
of an object (`scenes.write.occlusion_gaps`) is *bridged* when its last
detection before the gap and its first after it lie in the same result track.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from ..host.rle import rle_pixels
from ..host.sequence import Sequence


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.intersect1d(a, b, assume_unique=True).size
    return inter / (a.size + b.size - inter) if inter else 0.0


def detection_identities(seq: Sequence, tracklets, min_iou: float = 0.5) -> dict[tuple[int, int], int]:
    """(tracklet id, frame) -> ground-truth object id its mask matches (IoU >= ``min_iou``)."""
    out = {}
    by_frame: dict[int, list] = {}
    for tr in tracklets:
        for f, m in zip(tr.frames, tr.masks):
            by_frame.setdefault(f, []).append((tr.id, m))
    for f, entries in by_frame.items():
        gt = seq.ground_truth(f)
        if gt is None:
            continue
        gts = [(int(o), rle_pixels(m)) for o, m in zip(gt.obj_ids, gt.masks)]
        for tid, m in entries:
            px = rle_pixels(m)
            for oid, gp in gts:
                if _iou(px, gp) >= min_iou:
                    out[(tid, f)] = oid
                    break
    return out


def merge_report(seq: Sequence, tracklets, links, track_of: dict[int, int], gaps: list[dict]) -> dict:
    """Counts of correct / wrong / unjudged links and of bridged gaps, with the wrong ones listed."""
    ids = detection_identities(seq, tracklets)
    identity = {}
    for tr in tracklets:
        votes = Counter(ids[(tr.id, f)] for f in tr.frames if (tr.id, f) in ids)
        identity[tr.id] = votes.most_common(1)[0][0] if votes else None
    correct = wrong = unjudged = 0
    wrong_links = []
    for link in links:
        a, b = identity.get(link.earlier), identity.get(link.later)
        if a is None or b is None:
            unjudged += 1
        elif a == b:
            correct += 1
        else:
            wrong += 1
            wrong_links.append({"earlier": link.earlier, "later": link.later, "objects": [a, b], "distance": link.distance, "kind": link.kind})
    seen: dict[int, dict[int, int]] = {}  # object -> frame -> track
    for (tid, f), oid in ids.items():
        seen.setdefault(oid, {})[f] = track_of.get(tid, tid)
    bridged = undetected = 0
    missed = []
    for gap in gaps:
        oid = next((o for o in seen if o % 1000 == gap["track"]), None)
        frames = seen.get(oid, {})
        before = [f for f in frames if f <= gap["last_visible"]]
        after = [f for f in frames if f >= gap["reappears"]]
        if not before or not after:
            undetected += 1
            continue
        if frames[max(before)] == frames[min(after)]:
            bridged += 1
        else:
            missed.append(gap)
    judged = len(gaps) - undetected
    return {
        "links": len(links), "correct_links": correct, "wrong_links": wrong, "unjudged_links": unjudged,
        "gaps": len(gaps), "gaps_detected_both_sides": judged, "gaps_bridged": bridged,
        "bridged_fraction": bridged / judged if judged else float("nan"),
        "wrong": wrong_links, "missed_gaps": missed,
    }
