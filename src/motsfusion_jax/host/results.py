"""A tracker's result as the files the KITTI tools read: KITTI tracking result files of its boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .formats.kitti import TrackingLabel, tracking_labels_text
from .formats.mots import CAR, PEDESTRIAN
from .sequence import Tracks
from .textfile import write_text_atomic


def tracking_results_text(tracks: Tracks) -> str:
    """A tracker's boxes as the text of a KITTI tracking result file (18 columns): the 3D box where a record
    has one (and its observation angle alpha), else KITTI's unknown values (-1 size, -1000 position, -10 angles)."""
    kinds = {CAR: "Car", PEDESTRIAN: "Pedestrian"}

    def label(r) -> TrackingLabel:
        if r.box3d is None:
            return TrackingLabel(r.frame, r.track_id, kinds[r.class_id], -1.0, -1, -10.0, r.box, (-1.0, -1.0, -1.0),
                                 (-1000.0, -1000.0, -1000.0), -10.0, r.score)
        h, w, l, x, y, z, ry = r.box3d
        alpha = float(np.arctan2(np.sin(ry - np.arctan2(x, z)), np.cos(ry - np.arctan2(x, z))))
        return TrackingLabel(r.frame, r.track_id, kinds[r.class_id], -1.0, -1, alpha, r.box, (h, w, l), (x, y, z), float(ry), r.score)

    return tracking_labels_text([label(r) for r in tracks.records])


def write_tracking_results(path: str | Path, tracks: Tracks) -> None:
    """`tracking_results_text`, written atomically."""
    write_text_atomic(path, tracking_results_text(tracks))
