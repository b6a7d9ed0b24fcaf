"""The KITTI replay: real trajectories, occlusions and ego-motion from a KITTI tracking folder.

Reads a sequence's ``label_02`` boxes, ORB-SLAM3 ``poses`` and ``calib``
(research-only data: read at run time, never copied).  Labels are in KITTI's
rectified reference frame; the scene is rendered from the left colour camera
P2, whose centre sits ``K^-1 P2[:, 3]`` (about 6 cm) from it, so boxes are
shifted into the P2 frame and the poses become those of the P2 camera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.ndimage import median_filter

from ..host.formats.kitti import read_calibration, read_poses, read_tracking_labels
from .render import CAMERA_HEIGHT, Box3D
from .scene import Scene

#: The KITTI tracking image size most sequences have (the files store none).
KITTI_IMAGE_SIZE = (375, 1242)
_GROUND_KINDS = ("Car", "Van", "Pedestrian", "Truck", "Cyclist")


def parse_frame_range(text: str | None, num_frames: int) -> tuple[int, int]:
    """``"A:B"`` (B exclusive, either may be empty) into a checked ``(start, stop)``."""
    if not text:
        return 0, num_frames
    try:
        a, b = text.split(":")
        start = int(a) if a else 0
        stop = int(b) if b else num_frames
    except ValueError:
        raise ValueError(f"--frames must look like A:B (e.g. 0:100), got {text!r}") from None
    if not 0 <= start < stop <= num_frames:
        raise ValueError(f"frame range {start}:{stop} is not inside the sequence's 0:{num_frames}")
    return start, stop


def replay_kitti(kitti_root: str | Path, seq: str, *, frames: tuple[int, int] | None = None, image_size=KITTI_IMAGE_SIZE) -> Scene:
    """The scene of KITTI sequence ``seq`` over ``frames = (start, stop)`` (renumbered from 0)."""
    root = Path(kitti_root)
    calib = read_calibration(root / "calib" / f"{seq}.txt")
    poses_ref = read_poses(root / "poses" / f"{seq}.txt")
    labels = read_tracking_labels(root / "label_02" / f"{seq}.txt", num_frames=len(poses_ref))
    start, stop = frames if frames is not None else (0, len(poses_ref))
    n = stop - start

    offset = np.linalg.solve(calib.P2[:, :3], calib.P2[:, 3])  # P2 camera in the reference frame
    to_ref = np.eye(4)
    to_ref[:3, 3] = -offset
    poses = poses_ref[start:stop] @ to_ref  # T_world_camP2 = T_world_ref @ T_ref_camP2

    boxes: list[list[Box3D]] = [[] for _ in range(n)]
    dontcare: list[list[tuple]] = [[] for _ in range(n)]
    ground = np.full(n, np.nan)
    bottoms: list[list[float]] = [[] for _ in range(n)]
    for lab in labels:
        t = lab.frame - start
        if not 0 <= t < n:
            continue
        if lab.type == "DontCare":
            dontcare[t].append(lab.box)
            continue
        loc = tuple(float(v) for v in np.asarray(lab.location) + offset)
        boxes[t].append(Box3D(lab.track_id, lab.type, lab.dimensions, loc, lab.rotation_y))
        if lab.type in _GROUND_KINDS and lab.location[2] < 40:
            bottoms[t].append(loc[1])
    for t in range(n):
        if bottoms[t]:
            ground[t] = np.median(bottoms[t])
    ground = np.where(np.isnan(ground), CAMERA_HEIGHT + offset[1], ground)
    ground = median_filter(ground, size=9, mode="nearest")  # the road is smooth; single boxes are not
    return Scene(seq, calib, tuple(image_size), poses, boxes, ground, dontcare, {}, start)
