"""Turn a `Scene` into what the tracker reads: in memory (lazily) or as a sequence folder.

Every frame's noise comes from its own generator seeded by (seed, frame,
stream), so a frame's data does not depend on the order frames are asked for,
and the same seed writes byte-identical files.
"""

from __future__ import annotations

import functools
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..host.formats.kitti import TrackingLabel, read_pointrcnn
from ..host.formats.mots import CAR, IGNORE_CLASS, IGNORE_ID, PEDESTRIAN, DetectionRecord, MotsRecord
from ..host.rle import encode_mask
from ..host.sequence import Depth, Detections, Flow, FrameMasks, Sequence
from .render import Box3D, FrameRender, PinholeCamera, image_crop, ray_box_depth, render_frame, scene_flow
from .scene import Scene, class_of
from .sensors import DepthModel, FlowModel, SimulatedDetector, box_mask

_STREAM_DEPTH, _STREAM_FLOW_FWD, _STREAM_FLOW_BWD, _STREAM_DETECT = 1, 2, 3, 4
SEQMAP_NAME = "evaluate_mots.seqmap.train"
DETECTION_SOURCES = ("simulated", "pointrcnn")
_POINTRCNN_TO_MOTS = {2: CAR, 1: PEDESTRIAN}  # PointRCNN numbers pedestrians 1, cars 2
MIN_MASK_PX = 20


@dataclass(frozen=True)
class SensorConfig:
    """Which sensors render the scene, and their seed."""

    depth: DepthModel = field(default_factory=DepthModel)
    flow: FlowModel = field(default_factory=FlowModel)
    detector: SimulatedDetector = field(default_factory=SimulatedDetector)
    detections: str = "simulated"  # or "pointrcnn" (KITTI replay only)
    seed: int = 0

    def __post_init__(self):
        if self.detections not in DETECTION_SOURCES:
            raise ValueError(f"detections must be one of {', '.join(DETECTION_SOURCES)}, got {self.detections!r}")


class SceneSource:
    """Renders frames on demand and derives every sensor's output from them (a `FrameSource`)."""

    def __init__(self, scene: Scene, config: SensorConfig, pointrcnn_root: Path | None = None):
        self.scene, self.config = scene, config
        self.camera = PinholeCamera(scene.calib.P2, scene.image_size)
        self.classes = [np.array([class_of(b.kind) for b in boxes], int) for boxes in scene.boxes]
        self.render = functools.lru_cache(maxsize=6)(self._render)
        self._pointrcnn = self._load_pointrcnn(pointrcnn_root) if config.detections == "pointrcnn" else None
        self.detection_truth: dict[int, list[int]] = {}  # frame -> ground-truth box index per detection (-1 false)
        self.pointrcnn_used: dict[int, list] = {}  # frame -> the PointRCNN line of each of its detections

    def available(self) -> set[str]:
        """What the rendered sequence has (`Sequence.inputs`): masks, flow, depth unless its sensor is none, and
        PointRCNN's 3D boxes with its detections."""
        found = {"masks", "flow"} | ({"depth"} if self.config.depth.kind != "none" else set())
        return found | ({"boxes3d"} if self._pointrcnn is not None else set())

    def _rng(self, t: int, stream: int) -> np.random.Generator:
        return np.random.default_rng([self.config.seed, self.scene.first_frame + t, stream])

    def _render(self, t: int) -> FrameRender:
        return render_frame(self.scene.boxes[t], self.camera, float(self.scene.ground_y[t]))

    # ------------------------------------------------------------ sensors
    def detections(self, t: int) -> Detections:
        if self._pointrcnn is not None:
            found = self._pointrcnn_detections(t)
        else:
            render = self.render(t)
            distances = np.array([b.location[2] for b in self.scene.boxes[t]])
            dropped = self.scene.forced_misses.get(t, set())
            forced = {k for k, b in enumerate(self.scene.boxes[t]) if b.track_id in dropped}
            found = self.config.detector.detect(render, self.classes[t], distances, self._rng(t, _STREAM_DETECT), forced)
        self.detection_truth[t] = [d[4] for d in found]
        records = [DetectionRecord(t, d[2], d[1], d[0], *self.scene.image_size, d[3]) for d in found]
        dets = Detections.from_records(records, self.scene.image_size)
        if self._pointrcnn is None:
            return dets
        lines = [d[5] for d in found]
        self.pointrcnn_used[t] = lines
        boxes3d = np.array([(*d.dimensions, *(np.asarray(d.location) + self.scene.camera_offset()), d.rotation_y) for d in lines],
                           float).reshape(-1, 7)
        return Detections(dets.class_ids, dets.scores, dets.boxes, dets.masks, dets.image_size, boxes3d)

    def _flow(self, t: int, u: int, stream: int) -> Flow:
        render = self.render(t)
        exact, valid = scene_flow(render, self.scene.boxes[t], self.scene.boxes[u], self.camera, self.scene.poses[t], self.scene.poses[u])
        uv, valid = self.config.flow.measure(exact, valid, render.instance, self._rng(t, stream))
        return Flow(uv, valid)

    def flow_forward(self, t: int) -> Flow | None:
        return self._flow(t, t + 1, _STREAM_FLOW_FWD) if t + 1 < self.scene.num_frames else None

    def flow_backward(self, t: int) -> Flow | None:
        return self._flow(t, t - 1, _STREAM_FLOW_BWD) if t > 0 else None

    def depth(self, t: int) -> Depth | None:
        measured = self.config.depth.measure(self.render(t), self.scene.calib.focal, self.scene.calib.baseline, self._rng(t, _STREAM_DEPTH))
        return None if measured is None else Depth(*measured)

    def ground_truth(self, t: int) -> FrameMasks:
        return FrameMasks.from_records(self.mots_records(t), self.scene.image_size)

    # ----------------------------------------------------- ground truth
    def mots_records(self, t: int) -> list[MotsRecord]:
        """KITTI MOTS ground truth of frame t: visible cars and pedestrians, one ignore region."""
        render, boxes = self.render(t), self.scene.boxes[t]
        h, w = self.scene.image_size
        records = []
        ignore = np.zeros((h, w), bool)
        for k, box in enumerate(boxes):
            if render.visible_area[k] == 0:
                continue
            mask = render.instance == k
            cls = self.classes[t][k]
            if cls == IGNORE_CLASS:
                ignore |= mask
            else:
                records.append(MotsRecord(t, cls * 1000 + box.track_id, int(cls), h, w, encode_mask(mask)))
        for x1, y1, x2, y2 in self.scene.dontcare[t]:
            region = np.zeros((h, w), bool)
            region[int(max(y1, 0)) : int(np.ceil(min(y2, h))), int(max(x1, 0)) : int(np.ceil(min(x2, w)))] = True
            ignore |= region & (render.instance < 0)
        if ignore.any():
            records.append(MotsRecord(t, IGNORE_ID, IGNORE_CLASS, h, w, encode_mask(ignore)))
        return records

    def tracking_labels(self, t: int) -> list[TrackingLabel]:
        """KITTI tracking labels of frame t (reference-camera coordinates, as KITTI writes them)."""
        render, boxes = self.render(t), self.scene.boxes[t]
        offset = self.scene.camera_offset()
        out = []
        for k, box in enumerate(boxes):
            if box.is_background or render.full_area[k] == 0:
                continue
            loc = np.asarray(box.location) - offset
            ratio = render.visible_area[k] / max(render.full_area[k], 1)
            occluded = 0 if ratio >= 0.9 else 1 if ratio >= 0.5 else 2
            alpha = float(np.arctan2(np.sin(box.rotation_y - np.arctan2(loc[0], loc[2])), np.cos(box.rotation_y - np.arctan2(loc[0], loc[2]))))
            out.append(TrackingLabel(t, box.track_id, box.kind, round(float(render.truncation[k]), 3), occluded, round(alpha, 6),
                                     tuple(float(v) for v in render.box2d[k]), box.dimensions, tuple(round(float(v), 6) for v in loc), round(box.rotation_y, 6)))
        for x1, y1, x2, y2 in self.scene.dontcare[t]:
            out.append(TrackingLabel(t, -1, "DontCare", -1.0, -1, -10.0, (x1, y1, x2, y2), (-1000.0, -1000.0, -1000.0), (-10.0, -1.0, -1.0), -10.0))
        return out

    # ------------------------------------------------------ PointRCNN
    def _load_pointrcnn(self, root: Path | None):
        if root is None:
            raise ValueError("PointRCNN detections need the KITTI root (they exist for the KITTI replay only)")
        by_frame = defaultdict(list)
        for cls in ("Car", "Pedestrian"):
            path = Path(root) / "detections" / "pointrcnn" / cls / f"{self.scene.name}.txt"
            for det in read_pointrcnn(path):
                t = det.frame - self.scene.first_frame
                if 0 <= t < self.scene.num_frames:
                    by_frame[t].append(det)
        return by_frame

    def _pointrcnn_detections(self, t: int):
        """Real PointRCNN detections with a mask: the visible part of the detected 3D box."""
        render = self.render(t)
        offset = self.scene.camera_offset()
        h, w = self.scene.image_size
        out = []
        for det in self._pointrcnn.get(t, []):
            box = Box3D(-2, "Detection", det.dimensions, tuple(np.asarray(det.location) + offset), det.rotation_y)
            crop = image_crop(box, self.camera)
            if crop is None:
                continue
            u0, v0, u1, v1, _ = crop
            mask = np.zeros((h, w), bool)
            mask[v0:v1, u0:u1] = box_mask(ray_box_depth(self.camera.rays[v0:v1, u0:u1], box), render.depth[v0:v1, u0:u1])
            if mask.sum() < MIN_MASK_PX:
                continue
            x1, y1 = max(det.box[0], 0.0), max(det.box[1], 0.0)
            x2, y2 = min(det.box[2], float(w)), min(det.box[3], float(h))
            covered = render.instance[mask]
            truth = np.bincount(covered[covered >= 0], minlength=1)
            k = int(np.argmax(truth)) if truth.max() > 0.5 * mask.sum() else -1  # the box it mostly shows
            out.append((_POINTRCNN_TO_MOTS[det.class_id], float(1.0 / (1.0 + np.exp(-det.score))), (x1, y1, x2, y2), encode_mask(mask), k,
                        det))
        return out


def generate(scene: Scene, config: SensorConfig | None = None, *, kitti_root: Path | None = None) -> tuple[Sequence, SceneSource]:
    """The scene as an in-memory `Sequence` (frames rendered lazily) and its source."""
    config = config or SensorConfig()
    source = SceneSource(scene, config, kitti_root)
    seq = Sequence(scene.name, scene.num_frames, tuple(scene.image_size), scene.calib, scene.poses, source)
    return seq, source
