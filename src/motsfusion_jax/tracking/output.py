"""From tracklets or tracks to a MOTS result: masks made non-overlapping, ids renumbered."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..host.rle import mask_area, pixels_to_rle, rle_pixels
from ..host.sequence import TrackRecord, Tracks


def to_tracks(tracklets, seq_name: str, num_frames: int, image_size: tuple[int, int], track_of=None, ids_out: dict | None = None,
              reference_offset: np.ndarray | None = None, depth_of=None) -> Tracks:
    """A `Tracks` result where no two masks of a frame share a pixel.

    ``track_of`` maps a tracklet to its final track key (merged tracklets share
    one); by default each tracklet is its own track.  Contested pixels are shared
    out by `separate_masks` (`separated_rles`) (by depth where ``depth_of(frame)`` gives the frame's
    `Depth`, else by score); masks left empty are dropped.  An entry without a
    mask (box evidence) is kept as its box, with its 3D box moved into KITTI's
    reference frame by ``reference_offset`` (`Calibration.reference_offset`, which
    box evidence needs).  Track ids become 1, 2, ... in order of first
    appearance; ``ids_out``, when given, receives the map from track key to that id.
    """
    height, width = image_size
    key = track_of or (lambda tr: tr.id)
    per_frame = defaultdict(list)
    first_seen: dict = {}
    for tr in tracklets:
        k = key(tr)
        boxes3d = tr.boxes3d if tr.boxes3d else [None] * len(tr.frames)
        for frame, mask, score, box, box3d in zip(tr.frames, tr.masks, tr.scores, tr.boxes, boxes3d):
            per_frame[frame].append((score, k, tr.class_id, mask, box, box3d))
            first_seen[k] = min(first_seen.get(k, frame), frame)
    new_id = {k: i + 1 for i, k in enumerate(sorted(first_seen, key=lambda k: (first_seen[k], str(k))))}
    if ids_out is not None:
        ids_out.update(new_id)
    records = []
    for frame in sorted(per_frame):
        entries = sorted(per_frame[frame], key=lambda e: -e[0])
        kept = separated_rles([e[3] for e in entries], image_size, depth_of, frame)
        for (score, k, class_id, mask, box, box3d), rle in zip(entries, kept):
            if mask is not None and rle is None:
                continue  # every pixel went to other masks
            records.append(TrackRecord(frame, new_id[k], class_id, score, box, rle, (height, width),
                                       reference_box3d(box3d, reference_offset)))
    return Tracks(seq_name, num_frames, tuple(sorted(records, key=lambda r: (r.frame, r.track_id))))


def reference_box3d(box3d, reference_offset: np.ndarray) -> tuple | None:
    """A 3D box ``h, w, l, x, y, z, rotation_y`` of the left colour camera's frame in KITTI's reference frame, as a
    record carries it (`Calibration.reference_offset`); None stays None."""
    if box3d is None:
        return None
    box3d = np.array(box3d, float)
    box3d[3:6] -= reference_offset
    return tuple(float(v) for v in box3d)


def separate_masks(masks: list, image_size: tuple[int, int], depth_of=None, frame: int = 0) -> list:
    """The pixels (sorted column-major indices) each of one frame's ``masks`` keeps once no two share one
    (None for an entry without a mask); ``masks`` are RLE strings in decreasing order of score.

    Where two masks overlap, the pixels they share go to one of them, the one the depth map
    sees there: the shared pixels' median measured depth is compared with each mask's own
    depth (the median over the pixels it alone claims, or over all its pixels where it claims
    none alone), and the mask whose depth is nearer wins them all.  So a mask's edge spilling
    over its neighbour, or a mask made from a 3D box covering the corner of the object behind
    it (where the box is larger than its object), gives those pixels back to the object the
    depth map sees.  Two masks sharing more than `DUPLICATE` of the smaller one's pixels are
    two detections of one object, and the higher-scoring one wins, as it does without
    ``depth_of`` or where a depth is unknown.  A pixel that several masks claim goes to the
    one that wins against each of the others in turn (in order of score).  ``depth_of(frame)``
    (a `Depth` or None) is called only for a frame with shared pixels.
    """
    height, width = image_size
    pixels = [None if m is None else rle_pixels(m) for m in masks]
    sized = [i for i, p in enumerate(pixels) if p is not None and p.size]
    if len(sized) < 2:
        return pixels
    taken, hot = np.zeros(height * width, bool), np.zeros(height * width, bool)
    for i in sized:
        p = pixels[i]
        hot[p[taken[p]]] = True
        taken[p] = True
    if not hot.any():
        return pixels
    n = len(sized)
    sizes = np.array([pixels[i].size for i in sized])
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    everything = np.concatenate([pixels[i] for i in sized])
    owner = np.repeat(np.arange(n), sizes)
    contested = hot[everything]
    # the claims on each contested pixel, grouped by pixel (within a pixel, higher score first)
    claims = np.flatnonzero(contested)
    claims = claims[np.argsort(everything[claims], kind="stable")]
    pixel, who = everything[claims], owner[claims]
    starts = np.flatnonzero(np.r_[True, pixel[1:] != pixel[:-1]])
    count = np.diff(np.r_[starts, len(pixel)])
    # every pair (i, j) of masks claiming a pixel, i scoring higher, with one claim of each pixel they share
    firsts, seconds, where = [], [], []
    for x in range(int(count.max())):
        for y in range(x + 1, int(count.max())):
            at = starts[count > y]
            firsts.append(who[at + x])
            seconds.append(who[at + y])
            where.append(claims[at])
    codes, inverse = np.unique(np.concatenate(firsts) * n + np.concatenate(seconds), return_inverse=True)
    shared = np.bincount(inverse, minlength=len(codes))
    where = np.concatenate(where)[np.argsort(inverse, kind="stable")]
    depth = depth_of(frame) if depth_of is not None else None
    beats = np.ones((n, n), bool)  # beats[i, j], i < j: whether i (the higher score) wins the pixels i and j share
    if depth is not None:
        column, row = np.divmod(everything, height)
        at = row * width + column  # row-major, as the depth map is stored
        z, valid = depth.at(at)
        measured = np.where(valid, z, np.nan)
        own = np.full(n, np.nan)
        known = np.zeros(n, bool)

        def own_depth(j: int) -> float:
            """Mask j's depth: the median measured depth of the pixels it alone claims (all its pixels where none)."""
            if not known[j]:
                mine = measured[bounds[j]:bounds[j + 1]]
                alone = mine[~contested[bounds[j]:bounds[j + 1]]]
                alone = alone[np.isfinite(alone)]
                if not alone.size:
                    alone = mine[np.isfinite(mine)]
                own[j], known[j] = (np.median(alone) if alone.size else np.nan), True
            return own[j]

        for code, a, b in zip(codes.tolist(), np.r_[0, np.cumsum(shared)[:-1]].tolist(), np.cumsum(shared).tolist()):
            i, j = divmod(code, n)
            if b - a > DUPLICATE * min(sizes[i], sizes[j]):
                continue  # one object's two detections
            d = measured[where[a:b]]
            d = d[np.isfinite(d)]
            if d.size and np.isfinite(own_depth(i)) and np.isfinite(own_depth(j)):
                middle = np.median(d)
                beats[i, j] = not abs(middle - own[j]) < abs(middle - own[i])
    # each contested pixel to the mask that wins against each of the others in turn (in order of score)
    champion = who[starts].copy()
    for y in range(1, int(count.max())):
        sel = count > y
        challenger = who[starts[sel] + y]
        champion[sel] = np.where(beats[champion[sel], challenger], champion[sel], challenger)
    keep = ~contested
    keep[claims[who == np.repeat(champion, count)]] = True
    out = list(pixels)
    for j, i in enumerate(sized):
        mine = keep[bounds[j]:bounds[j + 1]]
        if not mine.all():
            out[i] = pixels[i][mine]
    return out


def separated_rles(masks: list, image_size: tuple[int, int], depth_of=None, frame: int = 0) -> list:
    """`separate_masks` as RLE strings: each mask as it was where it kept every pixel, encoded anew where it
    lost some, None where it kept none (or had none)."""
    height, width = image_size
    out = []
    for mask, pixels in zip(masks, separate_masks(masks, image_size, depth_of, frame)):
        if pixels is None or pixels.size == 0:
            out.append(None)
        else:
            out.append(mask if pixels.size == mask_area(mask) else pixels_to_rle(pixels, height, width))
    return out


def depth_reader(seq):
    """What `separate_masks` reads a frame's depth with: ``seq.depth`` where the sequence has depth, else None."""
    return seq.depth if "depth" in seq.inputs else None


#: two masks sharing more than this fraction of the smaller one's pixels are taken for one object's two detections
DUPLICATE = 0.8
