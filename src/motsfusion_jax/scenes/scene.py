"""What a scene is: per-frame 3D boxes in the camera frame, camera poses, calibration.

Both sources produce a `Scene`: the procedural street (`synth_street`) and the
KITTI replay (`replay_kitti`).  Everything downstream (rendering, sensors,
files) reads only this.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..host.formats.kitti import Calibration
from ..host.formats.mots import CAR, IGNORE_CLASS, PEDESTRIAN
from .render import Box3D

#: KITTI types that are tracked; every other type is an ignore region that still occludes.
TRACKED_CLASSES = {"Car": CAR, "Pedestrian": PEDESTRIAN}


def class_of(kind: str) -> int:
    """KITTI MOTS class of a KITTI type: 1 car, 2 pedestrian, 10 ignore."""
    return TRACKED_CLASSES.get(kind, IGNORE_CLASS)


@dataclass(frozen=True, eq=False)
class Scene:
    """Boxes, poses and calibration of a sequence, before rendering.

    Attributes:
        name: sequence name.
        calib: stereo calibration; the rendered camera is P2's.
        image_size: (height, width).
        poses: (frames, 4, 4) camera-to-world poses of the P2 camera.
        boxes: per frame, the boxes in that frame's camera coordinates.
        ground_y: per frame, the road's height (y) in the camera frame.
        dontcare: per frame, DontCare 2D boxes (x1, y1, x2, y2): ignore regions.
        forced_misses: frame -> track ids the simulated detector must miss
            (scripted detector drop-outs).
        first_frame: index of frame 0 in the source (replay of a frame range).
    """

    name: str
    calib: Calibration
    image_size: tuple[int, int]
    poses: np.ndarray
    boxes: list[list[Box3D]]
    ground_y: np.ndarray
    dontcare: list[list[tuple[float, float, float, float]]]
    forced_misses: dict[int, set[int]] = field(default_factory=dict)
    first_frame: int = 0

    @property
    def num_frames(self) -> int:
        return len(self.poses)

    def __post_init__(self):
        n = len(self.poses)
        if not (len(self.boxes) == len(self.ground_y) == len(self.dontcare) == n):
            raise ValueError("poses, boxes, ground_y and dontcare must have one entry per frame")

    def camera_offset(self) -> np.ndarray:
        """Position of the P2 camera in KITTI's rectified reference frame (label coordinates)."""
        return self.calib.reference_offset
