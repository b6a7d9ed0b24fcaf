"""Scenes to track, rendered: the synthetic street and crowd, and the KITTI replay (NumPy; imports only `core` and `host`).

There are no camera images here, so the tracker's inputs (depth, flow,
detections with masks, ego-motion, ground truth) are ray-cast from 3D boxes:
`synth_street` builds a procedural street, `synth_crowd` a street of
pedestrians in groups, `replay_kitti` the real KITTI trajectories;
`generate` turns any of them into a lazily rendered `Sequence`, and
`write_sequence` into a sequence folder (docs/data.md).
"""

from .generate import SensorConfig, generate
from .render import Box3D, PinholeCamera, render_frame, scene_flow
from .replay import replay_kitti
from .scene import Scene
from .sensors import DepthModel, FlowModel, SimulatedDetector
from .synth import synth_crowd, synth_street
from .write import expected_bytes, write_sequence

__all__ = [
    "Box3D",
    "DepthModel",
    "FlowModel",
    "PinholeCamera",
    "Scene",
    "SensorConfig",
    "SimulatedDetector",
    "expected_bytes",
    "generate",
    "render_frame",
    "replay_kitti",
    "scene_flow",
    "synth_crowd",
    "synth_street",
    "write_sequence",
]
