"""How well 3D merging bridged occlusions: links and gaps judged against the ground truth.

Each tracklet gets the ground-truth identity its masks match (mask IoU >= 0.5)
in most of its frames, or none.  A link is *correct* when both tracklets have
the same identity, *wrong* when both have identities and they differ, and
*unjudged* when one has none (a false-positive tracklet).  A full-occlusion gap
of an object (`scenes.write.occlusion_gaps`) is *bridged* when its last
detection before the gap and its first after it lie in the same result track.
`bridged_gaps` judges any result file the same way (a peer tracker's too), from
the masks it reports.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from ..host.masks import MaskStack, mask_iou
from ..host.rle import rle_pixels
from ..host.sequence import Sequence


def detection_identities(seq: Sequence, tracklets, min_iou: float = 0.5) -> dict[tuple[int, int], int]:
    """(tracklet id, frame) -> ground-truth object id its mask matches (IoU >= ``min_iou``)."""
    out = {}
    by_frame: dict[int, list] = {}
    for tr in tracklets:
        for f, m in zip(tr.frames, tr.masks):
            by_frame.setdefault(f, []).append((tr.id, m))
    stack = None
    for f, entries in by_frame.items():
        gt = seq.ground_truth(f)
        if gt is None:
            continue
        if stack is None:
            stack = MaskStack(int(np.prod(seq.image_size)))
        iou = mask_iou([rle_pixels(m) for _, m in entries], [rle_pixels(m) for m in gt.masks], stack, seq.image_size[0])
        for (tid, _), row in zip(entries, iou):
            hits = np.flatnonzero(row >= min_iou)
            if hits.size:  # the first, as masks of one frame do not overlap there is at most one
                out[(tid, f)] = int(gt.obj_ids[hits[0]])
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
    gap_counts = _judge_gaps(seen, gaps)
    judged, bridged, missed = gap_counts["detected_both_sides"], gap_counts["bridged"], gap_counts["missed"]
    return {
        "links": len(links), "correct_links": correct, "wrong_links": wrong, "unjudged_links": unjudged,
        "gaps": len(gaps), "gaps_detected_both_sides": judged, "gaps_bridged": bridged,
        "bridged_fraction": bridged / judged if judged else float("nan"),
        "wrong": wrong_links, "missed_gaps": missed,
    }


def _judge_gaps(seen: dict[int, dict[int, int]], gaps: list[dict]) -> dict:
    """``seen[object][frame]`` = the result track holding that object's detection in that frame."""
    bridged = judged = 0
    missed = []
    for gap in gaps:
        oid = next((o for o in seen if o % 1000 == gap["track"]), None)
        frames = seen.get(oid, {})
        before = [f for f in frames if f <= gap["last_visible"]]
        after = [f for f in frames if f >= gap["reappears"]]
        if not before or not after:
            continue
        judged += 1
        if frames[max(before)] == frames[min(after)]:
            bridged += 1
        else:
            missed.append(gap)
    return {"gaps": len(gaps), "detected_both_sides": judged, "bridged": bridged, "missed": missed}


def bridged_gaps(frames, gaps: list[dict], class_id: int | None = None, min_iou: float = 0.5) -> dict:
    """Occlusion gaps a result bridges, judged on its reported masks.

    ``frames`` is `evaluation.mots.load_sequence`'s (or `selected`'s) output; a
    ground-truth object is held by the result entry whose mask IoU with it is
    >= ``min_iou`` (at most one: result masks do not overlap).  ``class_id``
    keeps the gaps of one class (object ids are ``class * 1000 + track``).
    Returns counts of gaps, gaps detected right before and after (judged),
    and bridged ones (the same result id on both sides).
    """
    seen: dict[int, dict[int, int]] = {}
    for t, f in enumerate(frames):
        if not len(f.gt_ids) or not len(f.tr_ids):
            continue
        rows, cols = np.nonzero(np.asarray(f.similarity) >= min_iou)
        for r, c in zip(rows, cols):
            seen.setdefault(int(f.gt_ids[r]), {})[t] = int(f.tr_ids[c])
    if class_id is not None:
        objects = {int(o) for f in frames for o, c in zip(f.gt_ids, f.gt_classes) if c == class_id}
        tracks = {o % 1000 for o in objects}
        gaps = [g for g in gaps if g["track"] in tracks]
        seen = {o: v for o, v in seen.items() if o in objects}
    counts = _judge_gaps(seen, gaps)
    return {k: counts[k] for k in ("gaps", "detected_both_sides", "bridged")}
