"""From tracklets or tracks to a MOTS result: masks made non-overlapping, ids renumbered."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..host.rle import pixels_to_rle, rle_pixels
from ..host.sequence import TrackRecord, Tracks


def to_tracks(tracklets, seq_name: str, num_frames: int, image_size: tuple[int, int], track_of=None, ids_out: dict | None = None,
              reference_offset: np.ndarray | None = None) -> Tracks:
    """A `Tracks` result where no two masks of a frame share a pixel.

    ``track_of`` maps a tracklet to its final track key (merged tracklets share
    one); by default each tracklet is its own track.  A contested pixel goes to
    the higher-scoring mask; masks left empty are dropped.  An entry without a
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
    taken = np.zeros(height * width, bool)
    records = []
    for frame in sorted(per_frame):
        entries = sorted(per_frame[frame], key=lambda e: -e[0])
        used = []
        for score, k, class_id, mask, box, box3d in entries:
            if box3d is not None:
                box3d = np.array(box3d, float)
                box3d[3:6] -= reference_offset
                box3d = tuple(float(v) for v in box3d)
            if mask is not None:
                pixels = rle_pixels(mask)
                free = pixels[~taken[pixels]]
                if free.size == 0:
                    continue
                if free.size != pixels.size:
                    mask = pixels_to_rle(free, height, width)
                taken[free] = True
                used.append(free)
            records.append(TrackRecord(frame, new_id[k], class_id, score, box, mask, (height, width), box3d))
        for px in used:
            taken[px] = False
    return Tracks(seq_name, num_frames, tuple(sorted(records, key=lambda r: (r.frame, r.track_id))))
