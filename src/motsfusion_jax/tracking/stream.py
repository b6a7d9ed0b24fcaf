"""A streaming tracker: one frame of plain arrays in, each frame's reported tracks out (docs/api.md).

`OnlineTracker` is the online mode (``track --mode online``, docs/tracking.md) fed a frame at a time:
`step` gives it a frame's detections (masks, 3D boxes, or both), depth (or disparity), optical flow and
camera pose as NumPy arrays, and returns the frames the output policy has decided.  The online mode reports
frame ``t`` once it has seen frame ``t + d`` (``d``, `ConfirmationConfig.online_delay`, the larger of the two
classes'), so `step` returns nothing for the first ``d`` frames and then one frame per call; `finish` returns
the last ``d``.  It is `pipeline.OnlineRun`, the same object ``track --mode online`` feeds from a sequence
folder: this class checks the arrays and keeps the last few frames for it, so the records equal the online
mode's on the same frames by construction.

The evidence is chosen from the first frame, as ``[fusion] evidence`` chooses it for a folder: masks with
depth (the paper's), 3D boxes (with or without masks: box evidence), or an `evidence.Evidence` of your own.
"""

from __future__ import annotations

import numpy as np

from ..core.compilation import enable_compilation_cache
from ..host.formats.kitti import ROTATION_TOLERANCE, Calibration
from ..host.sequence import DEFAULT_IMAGE_SIZE, Depth, Detections, Flow, TrackRecord
from .config import TrackerConfig
from .evidence import chosen_evidence, evidence_for, resolve
from .pipeline import OnlineRun
from .segmenters import Segmenter


class FrameBuffer:
    """The frames an `OnlineTracker` has been given, behind the `host.sequence.Sequence` interface the stages
    read: every frame's pose, the detections and dense inputs of the last ``keep`` frames (at least `KEEP`; the
    tracker keeps its delay's frames and one more, which the fills of a gap a link closes read)."""

    KEEP = 3

    def __init__(self, name: str, calib: Calibration, image_size: tuple[int, int], inputs: frozenset[str]):
        self.name, self.calib, self.image_size, self.inputs = name, calib, tuple(image_size), inputs
        self.keep = self.KEEP
        self._poses = np.zeros((64, 4, 4))
        self.num_frames = 0
        self._detections: dict[int, Detections] = {}
        self._flow_forward: dict[int, Flow] = {}
        self._flow_backward: dict[int, Flow] = {}
        self._depth: dict[int, Depth] = {}
        self.source = None  # no folder: results say "in memory"

    @property
    def poses(self) -> np.ndarray:
        return self._poses[: self.num_frames]

    def add(self, detections: Detections, pose: np.ndarray, depth: Depth | None, flow: Flow | None,
            flow_backward: Flow | None) -> int:
        t = self.num_frames
        if t == len(self._poses):
            self._poses = np.concatenate([self._poses, np.zeros_like(self._poses)])
        self._poses[t] = pose
        self.num_frames = t + 1
        self._detections[t] = detections
        if depth is not None:
            self._depth[t] = depth
        if flow is not None:
            self._flow_forward[t - 1] = flow
        if flow_backward is not None:
            self._flow_backward[t] = flow_backward
        for store in (self._detections, self._flow_forward, self._flow_backward, self._depth):
            for old in [k for k in store if k < t - self.keep]:
                del store[old]
        return t

    def detections(self, t: int) -> Detections:
        return self._detections[t]

    def flow_forward(self, t: int) -> Flow | None:
        return self._kept(t, self._flow_forward)

    def flow_backward(self, t: int) -> Flow | None:
        return self._kept(t, self._flow_backward)

    def depth(self, t: int) -> Depth | None:
        return self._kept(t, self._depth)

    def _kept(self, t: int, store: dict):
        """Frame t's entry of ``store`` (None: not given); a frame no longer kept is an error, not a missing input."""
        if t < self.num_frames - 1 - self.keep:
            raise LookupError(f"frame {t} is no longer kept (the buffer holds frames {self.num_frames - 1 - self.keep} "
                              f"to {self.num_frames - 1})")
        return store.get(t)

    def ground_truth(self, t: int):
        return None


def checked_image_size(image_size, calib: Calibration) -> tuple[int, int]:
    """``(height, width)`` as two positive integers; a pair in the other order (the calibration's principal
    point lies inside the image only with height and width swapped) is refused, naming the order expected."""
    try:
        h, w = (int(v) for v in image_size)
        whole = all(float(v) == int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (height, width), two positive integers; got {image_size!r}") from None
    if not whole or h <= 0 or w <= 0:
        raise ValueError(f"image_size must be (height, width), two positive integers; got {image_size!r}")
    cx, cy = float(calib.K[0, 2]), float(calib.K[1, 2])
    if not (0 <= cx <= w and 0 <= cy <= h) and (0 <= cx <= h and 0 <= cy <= w):
        raise ValueError(f"image_size must be (height, width): the calibration's principal point ({cx:.1f}, {cy:.1f}) "
                         f"lies outside a {w}-wide, {h}-high image but inside a {h}-wide, {w}-high one; "
                         f"give image_size=({w}, {h})")
    return h, w


class OnlineTracker:
    """The online tracker, fed frame by frame with plain arrays.

    Args:
        calib: the stereo calibration (`host.formats.kitti.Calibration`, e.g. ``read_calibration``).
        image_size: ``(height, width)`` of the left colour camera's images.
        config: the settings (`TrackerConfig`, e.g. ``load_config(path)``; defaults when None).
        name: the sequence name the records carry.
        segmenter: replaces the recovered masks' segmenter (`segmenters.Segmenter`).
        model: replaces the motion model ``[merging] motion_model`` names.
        evidence: an evidence of your own instead of the one ``[fusion] evidence`` and the first frame choose: a
            callable ``(frames, config, models) -> evidence.Evidence`` (``frames``: the tracker's `FrameBuffer`).
    """

    def __init__(self, calib: Calibration, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE, config: TrackerConfig | None = None, *,
                 name: str = "stream", segmenter: Segmenter | None = None, model=None, evidence=None):
        enable_compilation_cache()
        if not isinstance(calib, Calibration):
            raise ValueError(f"calib must be a Calibration (host.formats.kitti.read_calibration), got {type(calib).__name__}")
        self.calib, self.image_size, self.name = calib, checked_image_size(image_size, calib), name
        self.config = config or TrackerConfig()
        self.models = resolve(self.config, motion=model)
        self.segmenter, self.make_evidence = segmenter, evidence
        self.delay = max(self.config.confirmation.online_delay(c) for c in (1, 2))  # the policy's (the box policy's, with box evidence)
        self.frames: FrameBuffer | None = None
        self.run: OnlineRun | None = None
        self.finished = False
        self.without_poses = False  # set by the first frame: 3D boxes alone, given no pose

    @property
    def evidence(self) -> str | None:
        """The evidence the tracker measures objects by (None before the first frame)."""
        return None if self.run is None else self.run.evidence.name

    # ------------------------------------------------------------- input
    def _dense(self, t: int, name: str, value, channels: int):
        h, w = self.image_size
        if value is None:
            return None
        value = np.asarray(value)
        shape = (h, w) if channels == 1 else (h, w, channels)
        if value.shape != shape or not np.issubdtype(value.dtype, np.floating):
            raise ValueError(f"frame {t}: {name} must be a {shape} float array, got {value.dtype} of shape {value.shape}")
        return value

    def _pose(self, t: int, pose) -> np.ndarray:
        if pose is None:
            raise ValueError(f"frame {t}: pose is needed, the camera-to-world matrix of the frame")
        pose = np.asarray(pose, float)
        if pose.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(pose)):
            raise ValueError(f"frame {t}: pose must be a finite (4, 4) or (3, 4) camera-to-world matrix, got "
                             f"{'shape ' + str(pose.shape) if pose.shape not in ((4, 4), (3, 4)) else 'NaN or inf'}")
        R = pose[:3, :3]
        if np.max(np.abs(R.T @ R - np.eye(3))) > ROTATION_TOLERANCE or abs(np.linalg.det(R) - 1) > ROTATION_TOLERANCE:
            raise ValueError(f"frame {t}: pose's 3x3 block is not a rotation")
        out = np.eye(4)
        out[:3] = pose[:3]
        return out

    def _boxes3d(self, t: int, boxes3d, n: int) -> np.ndarray | None:
        """The 3D boxes moved from KITTI's reference frame into the left colour camera's (`Calibration.reference_offset`)."""
        if boxes3d is None:
            return None
        boxes3d = np.asarray(boxes3d, float)
        if boxes3d.shape != (n, 7):
            raise ValueError(f"frame {t}: boxes3d must be ({n}, 7) h, w, l, x, y, z, rotation_y, got shape {boxes3d.shape}")
        boxes3d = boxes3d.copy()
        boxes3d[:, 3:6] += self.calib.reference_offset
        return boxes3d

    def _boxes_of(self, boxes3d: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """2D boxes of 3D boxes (camera frame) where none are given: their projected corners' extent, clipped to the image."""
        from ..core.se2 import box_corners

        if not len(boxes3d):
            return np.zeros((0, 4))
        h, w = self.image_size
        centres = boxes3d[:, 3:6] - np.stack([np.zeros(len(boxes3d)), 0.5 * boxes3d[:, 0], np.zeros(len(boxes3d))], 1)
        headings = -boxes3d[:, 6]  # the camera-frame heading of the length axis, bird's-eye (x, z)
        corners = np.asarray(box_corners(centres, headings, boxes3d[:, :3]), float)
        uvw = corners @ self.calib.left_projection[:, :3].T + self.calib.left_projection[:, 3]
        uv = uvw[..., :2] / np.maximum(uvw[..., 2:], 1e-6)
        return np.clip(np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1), 0.0, [w, h, w, h])

    # ------------------------------------------------------------- stages
    def step(self, masks=None, class_ids=None, scores=None, pose=None, *, boxes=None, boxes3d=None, depth=None, disparity=None,
             flow=None, flow_backward=None) -> list[TrackRecord]:
        """Track one frame; the records of the frames that became final (frame ``t - delay``), in order.

        Args:
            masks: the detections' masks: an ``(n, h, w)`` boolean array, or n COCO RLE strings or ``(h, w)``
                boolean arrays; None for 3D boxes without masks.
            class_ids: ``(n,)`` KITTI MOTS classes (1 car, 2 pedestrian; others are not tracked).
            scores: ``(n,)`` the detector's scores, as probabilities (a logit's sigmoid).
            pose: the camera-to-world pose ``T_world_cam`` of this frame, ``(4, 4)`` or ``(3, 4)``.  3D boxes alone
                may go without (None in every frame): they are then tracked in the camera frame, as if the camera
                stood still (as `track` does a folder without poses; docs/data.md says what that costs).
            boxes: ``(n, 4)`` ``x1, y1, x2, y2`` (default: the masks' boxes, or the 3D boxes' projections).
            boxes3d: ``(n, 7)`` 3D boxes ``h, w, l, x, y, z, rotation_y`` in KITTI's rectified reference camera frame
                (as KITTI object files and 3D detectors write them; x y z the bottom centre); their records carry
                their 3D boxes in that frame.
            depth: ``(h, w)`` metres, non-positive or NaN where unknown; or ``disparity`` (pixels) with the
                calibration's focal length and baseline.
            flow: ``(h, w, 2)`` optical flow from the previous frame to this one (pixel (u, v) of the previous
                frame moves by ``flow[v, u]``; NaN where unknown).  None for the first frame.
            flow_backward: ``(h, w, 2)`` flow from this frame to the previous one (optional).
        """
        t = 0 if self.frames is None else self.frames.num_frames
        if self.finished:
            raise ValueError(f"frame {t}: the tracker has finished (finish() was called); make a new OnlineTracker")
        if class_ids is None or scores is None:
            raise ValueError(f"frame {t}: class_ids and scores are needed (one per detection)")
        if masks is None and boxes3d is None:
            raise ValueError(f"frame {t}: give the detections' masks, their 3D boxes (boxes3d), or both")
        if self.frames is not None and ((masks is not None) != ("masks" in self.frames.inputs)
                                        or (boxes3d is not None) != ("boxes3d" in self.frames.inputs)):
            had = " and ".join(sorted({"masks", "boxes3d"} & self.frames.inputs))
            raise ValueError(f"frame {t}: every frame gives what the first gave ({had})")
        if t == 0:
            self.without_poses = pose is None and masks is None
        elif (pose is None) != self.without_poses:
            raise ValueError(f"frame {t}: pose is needed in every frame or in none (frame 0 "
                             f"{'had none' if self.without_poses else 'had one'})")
        pose = np.eye(4) if self.without_poses else self._pose(t, pose)
        n = len(np.asarray(class_ids).reshape(-1))
        boxes3d = self._boxes3d(t, boxes3d, n)
        if boxes is None and masks is None:
            boxes = self._boxes_of(boxes3d, pose)
        detections = Detections.of(masks, class_ids, scores, self.image_size, boxes=boxes, boxes3d=boxes3d, where=f"frame {t}: ")
        if depth is not None and disparity is not None:
            raise ValueError(f"frame {t}: give depth or disparity, not both")
        if disparity is not None:
            d = self._dense(t, "disparity", disparity, 1).astype(np.float32)
            with np.errstate(divide="ignore"):
                depth = np.where(d > 0, self.calib.focal * self.calib.baseline / np.where(d > 0, d, 1), 0.0)
        depth = self._dense(t, "depth", depth, 1)
        # copied (a program may refill its buffers for the next frame) and kept NaN-marked: the stages read
        # the pixels they need (`host.sequence.Depth.marked`, `Flow.marked`)
        depth = None if depth is None else Depth.marked(depth.astype(np.float32))
        flows = []
        for name, value in (("flow", flow), ("flow_backward", flow_backward)):
            value = self._dense(t, name, value, 2)
            if value is not None and t == 0:
                raise ValueError(f"frame {t}: the first frame has no previous frame for {name}")
            flows.append(None if value is None else Flow.marked(value.astype(np.float32)))
        if self.frames is None:
            self._start(masks is not None, boxes3d is not None, depth is not None)
        self.frames.add(detections, pose, depth, *flows)
        return self.run.step(t)

    def _start(self, masks: bool, boxes3d: bool, depth: bool) -> None:
        """The frame buffer and the run, once the first frame says what the frames hold."""
        inputs = frozenset(["masks"] * masks + ["boxes3d"] * boxes3d + ["depth", "flow"] * depth)
        self.frames = FrameBuffer(self.name, self.calib, self.image_size, inputs)
        if self.make_evidence is not None:
            evidence = self.make_evidence(self.frames, self.config, self.models)
        else:
            name = chosen_evidence(self.config.fusion.evidence, inputs)
            if name in ("depth", "both") and not masks:
                raise ValueError(f"frame 0: {name} evidence needs the detections' masks ([fusion] evidence is "
                                 f"{self.config.fusion.evidence!r}); 3D boxes alone are tracked with evidence auto or boxes")
            if name in ("boxes", "both") and not boxes3d:
                raise ValueError(f"frame 0: {name} evidence needs the detections' 3D boxes (boxes3d)")
            evidence = evidence_for(self.frames, self.config, self.models, name)
        config = getattr(evidence, "config", self.config)
        self.run = OnlineRun(self.frames, config, evidence, self.models, segmenter=self.segmenter)
        self.delay = self.run.delay
        self.frames.keep = max(FrameBuffer.KEEP, self.delay + 1)  # the frames a gap's fills may read (the evidence's delay)

    def finish(self) -> list[TrackRecord]:
        """The records of the frames not yet reported (the last ``delay`` frames); the tracker takes no more frames."""
        self.finished = True
        return [] if self.run is None else self.run.finish()
