"""One clean in-memory model of a sequence, read lazily from a folder or built from arrays.

A `Sequence` knows its name, length, image size, calibration and camera poses
up front; detections, optical flow, depth and ground truth are fetched per
frame, so a 1000-frame sequence never sits in memory at once.  The folder
layout is documented in ``docs/data.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections import defaultdict
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from .errors import FormatError
from .formats.dense import read_depth, read_flow
from .formats.kitti import POINTRCNN_CLASSES as KITTI_CLASS_IDS
from .formats.kitti import (Calibration, PointRcnnDetection, frame_of_file, read_calibration, read_kitti_objects, read_pointrcnn,
                            read_poses)
from .formats.mots import (
    CAR,
    IGNORE_CLASS,
    PEDESTRIAN,
    DetectionRecord,
    MotsRecord,
    read_detections_txt,
    read_instance_png,
    read_mots_txt,
    instance_map_to_records,
    write_mots_txt,
)
from .rle import rle_box, rle_object

#: Image size (height, width) used when nothing in a sequence folder states one.
DEFAULT_IMAGE_SIZE = (375, 1242)
FRAME_NAME = "{frame:06d}"


# ------------------------------------------------------------- per-frame data


@dataclass(frozen=True, eq=False)
class Detections:
    """The detections of one frame (n of them): masks, 3D boxes, or both."""

    class_ids: np.ndarray  # (n,) int: 1 car, 2 pedestrian
    scores: np.ndarray  # (n,) float
    boxes: np.ndarray  # (n, 4) float: x1, y1, x2, y2 pixels
    masks: tuple[str, ...] | None  # n COCO compressed RLE strings; None: a 3D detector's boxes without masks
    image_size: tuple[int, int]  # (height, width)
    #: (n, 7) float or None: each detection's 3D box ``h, w, l, x, y, z, rotation_y`` in the left colour camera's
    #: frame (x y z its bottom centre, KITTI's convention); a row of NaN where a detection has no 3D box
    boxes3d: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.class_ids)

    @property
    def has_masks(self) -> bool:
        return self.masks is not None

    @staticmethod
    def empty(image_size: tuple[int, int], *, masks: bool = True, boxes3d: bool = False) -> "Detections":
        return Detections(np.zeros(0, int), np.zeros(0), np.zeros((0, 4)), () if masks else None, tuple(image_size),
                          np.zeros((0, 7)) if boxes3d else None)

    @staticmethod
    def from_records(records: list[DetectionRecord], image_size: tuple[int, int]) -> "Detections":
        if not records:
            return Detections.empty(image_size)
        return Detections(
            np.array([r.class_id for r in records], int),
            np.array([r.score for r in records], float),
            np.array([r.box for r in records], float).reshape(-1, 4),
            tuple(r.rle for r in records),
            tuple(image_size),
        )

    @staticmethod
    def of(masks, class_ids, scores, image_size: tuple[int, int], *, boxes=None, boxes3d=None, where: str = "") -> "Detections":
        """Detections from plain arrays, checked: ``masks`` an ``(n, h, w)`` boolean array, or n COCO RLE strings or
        ``(h, w)`` boolean arrays (None: 3D boxes without masks); ``class_ids`` ``(n,)`` integers; ``scores`` ``(n,)``
        finite; ``boxes`` ``(n, 4)`` (default: the masks' boxes); ``boxes3d`` ``(n, 7)`` camera-frame KITTI boxes.
        ValueError naming the argument (after ``where``, e.g. ``"frame 3: "``) for anything else."""
        from .rle import RleError, check_rle, encode_mask, rle_box

        h, w = image_size
        class_ids = np.asarray(class_ids)
        if class_ids.ndim != 1 or (len(class_ids) and not np.issubdtype(class_ids.dtype, np.integer)):
            raise ValueError(f"{where}class_ids must be a 1-D array of integers (1 car, 2 pedestrian), got {class_ids!r:.80}")
        n = len(class_ids)
        scores = np.asarray(scores, float)
        if scores.shape != (n,) or not np.all(np.isfinite(scores)):
            raise ValueError(f"{where}scores must be {n} finite numbers (one per class id), got shape {scores.shape}")
        rles = None
        if isinstance(masks, np.ndarray) and masks.dtype == bool:
            if masks.shape != (n, h, w):
                raise ValueError(f"{where}masks must be a ({n}, {h}, {w}) boolean array (one {h}x{w} mask per detection), "
                                 f"got shape {masks.shape}")
            rles = tuple(encode_mask(m) for m in masks)
        elif masks is not None:
            masks = list(masks)
            if len(masks) != n:
                raise ValueError(f"{where}masks has {len(masks)} entries, class_ids {n}")
            rles = []
            for j, m in enumerate(masks):
                if isinstance(m, str):
                    try:
                        check_rle(m, h, w)
                    except RleError as err:
                        raise ValueError(f"{where}masks[{j}] is not an RLE of a {h}x{w} mask: {err}") from None
                    rles.append(m)
                elif isinstance(m, np.ndarray) and m.dtype == bool and m.shape == (h, w):
                    rles.append(encode_mask(m))
                else:
                    shape = getattr(m, "shape", None)
                    raise ValueError(f"{where}masks[{j}] must be an RLE string or a ({h}, {w}) boolean array, got "
                                     f"{type(m).__name__}{'' if shape is None else ' of shape ' + str(shape)}")
            rles = tuple(rles)
        if boxes is None:
            if rles is None:
                raise ValueError(f"{where}boxes are needed without masks")
            boxes = np.array([rle_box(m, h, w) for m in rles], float).reshape(-1, 4)
        else:
            boxes = np.asarray(boxes, float)
            if boxes.shape != (n, 4) or not np.all(np.isfinite(boxes)):
                raise ValueError(f"{where}boxes must be ({n}, 4) finite x1, y1, x2, y2, got shape {boxes.shape}")
        if boxes3d is not None:
            boxes3d = np.asarray(boxes3d, float)
            if boxes3d.shape != (n, 7):
                raise ValueError(f"{where}boxes3d must be ({n}, 7) h, w, l, x, y, z, rotation_y, got shape {boxes3d.shape}")
        return Detections(class_ids.astype(int), scores, boxes, rles, (h, w), boxes3d)

    def rle_objects(self) -> list[dict]:
        if self.masks is None:
            raise ValueError("these detections are 3D boxes without masks")
        return [rle_object(m, *self.image_size) for m in self.masks]


#: The PointRCNN files a sequence's 3D detections are read from (``detections/pointrcnn/CLASS/SEQ.txt``),
#: and the KITTI MOTS class of each (PointRCNN's cyclists are not tracked)
POINTRCNN_CLASSES = {"Car": CAR, "Pedestrian": PEDESTRIAN}


KITTI_CLASS_NAMES = frozenset(KITTI_CLASS_IDS.values())  # PointRCNN's class folders (detections/pointrcnn/CLASS/)
#: PointRCNN's class numbers of the tracked classes -> their KITTI MOTS class
TRACKED_CLASSES = {2: CAR, 1: PEDESTRIAN}
_PROBABILITY_FLOOR = 1e-12  # a probability of 0 or 1 is read as this far inside (0, 1) to have a logit


def scores_as_logits(found: list[PointRcnnDetection]) -> list[PointRcnnDetection]:
    """A sequence's per-frame detections with logit scores, as PointRCNN's files have them: scores that all lie in
    [0, 1] are probabilities (OpenPCDet writes those) and are turned into logits; any score outside says they are
    logits already (PointRCNN's own KITTI output), kept as they are."""
    scores = np.array([d.score for d in found], float)
    if len(scores) == 0 or scores.min() < 0 or scores.max() > 1:
        return found
    p = np.clip(scores, _PROBABILITY_FLOOR, 1 - _PROBABILITY_FLOOR)
    logits = np.log(p) - np.log1p(-p)
    return [dataclasses.replace(d, score=float(v)) for d, v in zip(found, logits)]


def _sigmoid(logit: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(logit, -60.0, 60.0)))


def pointrcnn_detections(found: list[tuple[int, PointRcnnDetection]], image_size: tuple[int, int],
                         offset: np.ndarray) -> Detections:
    """A frame's 3D detections ``(KITTI MOTS class, PointRCNN line)`` as box detections: the score as the
    sigmoid of PointRCNN's logit (a probability, like every other source's), the 2D box clipped to the
    image, the 3D box moved from KITTI's reference frame into the left colour camera's (``offset``,
    `Calibration.reference_offset`)."""
    if not found:
        return Detections.empty(image_size, masks=False, boxes3d=True)
    h, w = image_size
    boxes = np.clip(np.array([d.box for _, d in found], float), 0.0, [w, h, w, h])
    boxes3d = np.array([(*d.dimensions, *d.location, d.rotation_y) for _, d in found], float)
    boxes3d[:, 3:6] += offset
    return Detections(np.array([c for c, _ in found], int), _sigmoid(np.array([d.score for _, d in found], float)), boxes,
                      None, tuple(image_size), boxes3d)


def attach_boxes3d(dets: Detections, boxes: Detections) -> Detections:
    """Mask detections with the 3D box of the box detection of the same class and the same 2D box (to
    1e-3 px; the replay writes each PointRCNN detection's mask under its clipped 2D box), NaN where none."""
    out = np.full((len(dets), 7), np.nan)
    used = np.zeros(len(boxes), bool)
    for j in range(len(dets)):
        same = (~used) & (boxes.class_ids == dets.class_ids[j]) & np.all(np.abs(boxes.boxes - dets.boxes[j]) < 1e-3, axis=1)
        if same.any():
            k = int(np.argmax(same))
            used[k] = True
            out[j] = boxes.boxes3d[k]
    return Detections(dets.class_ids, dets.scores, dets.boxes, dets.masks, dets.image_size, out)


@dataclass(frozen=True, eq=False)
class FrameMasks:
    """Object masks of one frame: ground truth, or a tracker's output."""

    obj_ids: np.ndarray  # (n,) int
    class_ids: np.ndarray  # (n,) int
    masks: tuple[str, ...]  # RLE strings
    image_size: tuple[int, int]
    ignore: tuple[str, ...] = ()  # ignore regions (class 10), ground truth only

    def __len__(self) -> int:
        return len(self.masks)

    @staticmethod
    def from_records(records: list[MotsRecord], image_size: tuple[int, int]) -> "FrameMasks":
        objects = [r for r in records if r.class_id != IGNORE_CLASS]
        return FrameMasks(
            np.array([r.obj_id for r in objects], int),
            np.array([r.class_id for r in objects], int),
            tuple(r.rle for r in objects),
            tuple(image_size),
            tuple(r.rle for r in records if r.class_id == IGNORE_CLASS),
        )


class _PixelMap:
    """A per-pixel map held as ``(values, valid)``, or as one array marked where unknown (`marked`) whose
    pixels are converted only as they are read (`at`, `window`); the dense form on first use only."""

    __slots__ = ("_values", "_valid", "_marked")

    def __init__(self, values: np.ndarray, valid: np.ndarray):
        self._values, self._valid, self._marked = values, valid, None

    @classmethod
    def marked(cls, values: np.ndarray):
        """The map of ``values`` that are marked where unknown as the class says (not copied)."""
        out = cls.__new__(cls)
        out._values = out._valid = None
        out._marked = values
        return out

    @staticmethod
    def _known(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(values, valid)`` of marked values: the class's conversion."""
        raise NotImplementedError

    def _dense(self) -> None:
        if self._valid is None:
            self._values, self._valid = self._known(self._marked)

    @property
    def valid(self) -> np.ndarray:
        self._dense()
        return self._valid

    def at(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(values, valid)`` at row-major flat pixel indices, the values zero where invalid."""
        if self._marked is None:
            return self._gather(self._values, index), self._valid.reshape(-1)[index]
        return self._known(self._gather(self._marked, index))

    def window(self, y0: int, y1: int, x0: int, x1: int) -> tuple[np.ndarray, np.ndarray]:
        """``(values, valid)`` of the pixels ``[y0:y1, x0:x1]``, as `at`."""
        if self._marked is None:
            return self._values[y0:y1, x0:x1], self._valid[y0:y1, x0:x1]
        return self._known(self._marked[y0:y1, x0:x1])

    @staticmethod
    def _gather(values: np.ndarray, index: np.ndarray) -> np.ndarray:
        return values.reshape(-1)[index]


class Flow(_PixelMap):
    """Optical flow of one frame: pixel (u, v) of frame t moves to (u + du, v + dv).

    ``Flow(uv, valid)``: ``uv`` ``(h, w, 2)`` float32, zero wherever ``valid`` ``(h, w)`` is False (every reader
    and generator keeps this).  `Flow.marked` holds one ``(h, w, 2)`` array that is NaN (or infinite) where the
    flow is unknown, as a program hands its flow network's output over: the stages read it only at the pixels
    they need (`at`: ``(n, 2)`` and ``(n,)``; `window`), so the whole image is converted only if ``uv`` or
    ``valid`` is asked for.
    """

    __slots__ = ()

    @property
    def uv(self) -> np.ndarray:
        self._dense()
        return self._values

    @staticmethod
    def _known(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Float32 flow zero where either channel is not finite, and where both are."""
        # the two channels tested apart: a reduction over a last axis of 2 is many times slower in NumPy
        ok = np.isfinite(values[..., 0])
        ok &= np.isfinite(values[..., 1])
        uv = values.astype(np.float32, copy=True)
        uv[~ok] = 0.0
        return uv, ok

    @staticmethod
    def _gather(uv: np.ndarray, index: np.ndarray) -> np.ndarray:
        # a contiguous float32 (du, dv) read as one 8-byte element: a 1-D gather, several times faster than a gather of rows
        if uv.dtype == np.float32 and uv.flags.c_contiguous:
            return uv.reshape(-1, 2).view(np.uint64)[:, 0][index].view(np.float32).reshape(-1, 2)
        return uv.reshape(-1, 2)[index]


class Depth(_PixelMap):
    """Depth of one frame's pixels (z in metres), dense or sparse.

    ``Depth(depth, valid)``: ``depth`` ``(h, w)`` float32, 0 wherever ``valid`` ``(h, w)`` is False.  `Depth.marked`
    holds one ``(h, w)`` array that is NaN, infinite or not positive where the depth is unknown, read at the
    pixels the stages need (`at`, `window`, `measured`) as `Flow.marked` is.
    """

    __slots__ = ()

    @property
    def depth(self) -> np.ndarray:
        self._dense()
        return self._values

    @property
    def density(self) -> float:
        return float(self.valid.mean())

    @staticmethod
    def _known(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Float32 depth, valid where finite and above 0, 0 elsewhere."""
        z, valid = Depth._positive(values)
        return np.where(valid, z, np.float32(0)), valid

    @staticmethod
    def _positive(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marked values as float32, and where they are finite and above 0."""
        z = values.astype(np.float32, copy=False)
        valid = z > 0  # False at NaN
        valid &= z < np.inf
        return z, valid

    def measured(self) -> np.ndarray:
        """``(h, w)`` bool: where the map has a depth above 0 (``valid`` and ``depth > 0``)."""
        if self._marked is None:
            return self._valid & (self._values > 0)
        return self._positive(self._marked)[1]  # no dense depth made for this


class FrameSource(Protocol):
    """Where a `Sequence` gets its per-frame data (a folder, arrays, a generator)."""

    def detections(self, t: int) -> Detections: ...
    def flow_forward(self, t: int) -> Flow | None: ...
    def flow_backward(self, t: int) -> Flow | None: ...
    def depth(self, t: int) -> Depth | None: ...
    def ground_truth(self, t: int) -> FrameMasks | None: ...


def evidence_for(requested: str, inputs: set[str] | frozenset[str]) -> str:
    """The evidence a sequence with these inputs (`Sequence.inputs`) is tracked from: ``depth`` or ``boxes``
    as requested, or for ``auto`` boxes where the detections carry 3D boxes (held out on the KITTI
    training sequences, a 3D detector's boxes measure its objects better than the depth under its
    masks: docs/tracking.md), else depth (the tracker's ``FusionConfig.evidence``)."""
    if requested != "auto":
        return requested
    return "boxes" if "boxes3d" in inputs else "depth"


# ------------------------------------------------------------------ sequence


@dataclass(frozen=True, eq=False)
class Sequence:
    """A sequence to track.

    Attributes:
        name: e.g. ``"0001"``.
        num_frames: number of frames.
        image_size: ``(height, width)`` of the left colour camera.
        calib: stereo calibration (P2, P3, K, baseline).
        poses: ``(num_frames, 4, 4)`` camera-to-world ``T_world_cam`` per frame.
    """

    name: str
    num_frames: int
    image_size: tuple[int, int]
    calib: Calibration
    poses: np.ndarray
    source: FrameSource = field(repr=False)

    def __post_init__(self):
        if self.poses.shape != (self.num_frames, 4, 4):
            raise ValueError(f"poses must have shape ({self.num_frames}, 4, 4), got {self.poses.shape}")
        object.__setattr__(self, "_recent", OrderedDict())

    RECENT = 12  # decoded per-frame inputs kept (several stages revisit the frames near the current one)

    def _cached(self, kind: str, t: int, read):
        key = (kind, t)
        recent = self._recent
        if key in recent:
            recent.move_to_end(key)
            return recent[key]
        value = read(t)
        recent[key] = value
        if len(recent) > self.RECENT:
            recent.popitem(last=False)
        return value

    def _check(self, t: int) -> int:
        if not 0 <= t < self.num_frames:
            raise IndexError(f"frame {t} is outside sequence {self.name} (frames 0..{self.num_frames - 1})")
        return int(t)

    def detections(self, t: int) -> Detections:
        return self.source.detections(self._check(t))

    @property
    def inputs(self) -> frozenset[str]:
        """What the sequence has of ``masks`` (detections with masks), ``boxes3d`` (detections with 3D boxes),
        ``depth`` and ``flow``: its source's ``available()``, else what frames 0 and 1 hold."""
        available = getattr(self.source, "available", None)
        if available is not None:
            return frozenset(available())
        found = set()
        for t in range(min(self.num_frames, 2)):
            dets = self.detections(t)
            found |= {"masks"} if dets.has_masks and len(dets) else set()
            found |= {"boxes3d"} if dets.boxes3d is not None else set()
            found |= {"depth"} if self.depth(t) is not None else set()
        found |= {"flow"} if self.num_frames > 1 and self.flow_forward(0) is not None else set()
        return frozenset(found)

    def flow_forward(self, t: int) -> Flow | None:
        """Flow from frame t to t+1 (None for the last frame or when there is none)."""
        return self._cached("flow_forward", self._check(t), self.source.flow_forward) if t < self.num_frames - 1 else None

    def flow_backward(self, t: int) -> Flow | None:
        """Flow from frame t to t-1 (None for frame 0 or when there is none)."""
        return self._cached("flow_backward", self._check(t), self.source.flow_backward) if t > 0 else None

    def depth(self, t: int) -> Depth | None:
        return self._cached("depth", self._check(t), self.source.depth)

    def ground_truth(self, t: int) -> FrameMasks | None:
        return self.source.ground_truth(self._check(t))

    # ------------------------------------------------------ constructors
    @staticmethod
    def from_arrays(
        name: str,
        calib: Calibration,
        poses: np.ndarray,
        image_size: tuple[int, int],
        *,
        detections: list[Detections] | None = None,
        flow_forward: list[Flow | None] | None = None,
        flow_backward: list[Flow | None] | None = None,
        depth: list[Depth | None] | None = None,
        ground_truth: list[FrameMasks] | None = None,
    ) -> "Sequence":
        """A sequence held in memory (e.g. straight from the scene generator); each frame's detections from
        plain arrays (boolean masks, class ids, scores) by `Detections.of`."""
        poses = np.asarray(poses, float)
        n = len(poses)
        for label, items in (("detections", detections), ("flow_forward", flow_forward), ("flow_backward", flow_backward), ("depth", depth), ("ground_truth", ground_truth)):
            if items is not None and len(items) != n:
                raise ValueError(f"{label} has {len(items)} frames, poses {n}")
        source = _ArraySource(tuple(image_size), detections, flow_forward, flow_backward, depth, ground_truth)
        return Sequence(name, n, tuple(image_size), calib, poses, source)

    def in_memory(self) -> "Sequence":
        """The same sequence with every frame's inputs read once and held in memory.

        Trackers that visit frames several times (fusion, recovery, several
        modes) then decode each file once; costs about 25 MB per KITTI frame.
        """
        n = self.num_frames
        return Sequence.from_arrays(
            self.name, self.calib, self.poses, self.image_size,
            detections=[self.detections(t) for t in range(n)],
            flow_forward=[self.flow_forward(t) for t in range(n)],
            flow_backward=[self.flow_backward(t) for t in range(n)],
            depth=[self.depth(t) for t in range(n)],
            ground_truth=[self.ground_truth(t) for t in range(n)] if self.ground_truth(0) is not None else None,
        )

    @staticmethod
    def load(root: str | Path, name: str, *, image_size: tuple[int, int] | None = None) -> "Sequence":
        """Open sequence ``name`` of a sequence folder (layout in docs/data.md); reads lazily.

        Calibration and poses are read (and checked) now; everything else per
        frame when asked for.  Raises FormatError for a missing or invalid file.
        """
        layout = SequenceFolder(Path(root), name)
        calib = read_calibration(layout.require(layout.calib))
        if not layout.poses.exists() and layout.boxes_only:
            # 3D detections alone and no ego-motion: tracked in the camera frame, the camera standing still
            poses = np.tile(np.eye(4), (layout.frames_of_detections(), 1, 1))
        else:
            poses = read_poses(layout.require(layout.poses))
        size = tuple(image_size) if image_size is not None else layout.infer_image_size()
        return Sequence(name, len(poses), size, calib, poses, _FolderSource(layout, calib, size, len(poses)))


class _ArraySource:
    def __init__(self, image_size, detections, flow_forward, flow_backward, depth, ground_truth):
        self.image_size = image_size
        self._det, self._ff, self._fb, self._depth, self._gt = detections, flow_forward, flow_backward, depth, ground_truth

    def available(self) -> set[str]:
        found = set()
        if self._det is not None:
            found |= {"masks"} if any(d.has_masks and len(d) for d in self._det) else set()
            found |= {"boxes3d"} if any(d.boxes3d is not None for d in self._det) else set()
        found |= {"depth"} if self._depth is not None and any(d is not None for d in self._depth) else set()
        found |= {"flow"} if self._ff is not None and any(f is not None for f in self._ff) else set()
        return found

    def detections(self, t):
        return self._det[t] if self._det is not None else Detections.empty(self.image_size)

    def flow_forward(self, t):
        return self._ff[t] if self._ff is not None else None

    def flow_backward(self, t):
        return self._fb[t] if self._fb is not None else None

    def depth(self, t):
        return self._depth[t] if self._depth is not None else None

    def ground_truth(self, t):
        return self._gt[t] if self._gt is not None else None


# ------------------------------------------------------------ folder layout

_FRAME_FILE = re.compile(r"^(\d{6})\.(png|flo|npy|npz)$")


def path_problem(path: Path, want: str = "file") -> str | None:
    """What is wrong with ``path`` standing where a regular ``want`` ("file" or "folder") should be;
    None when it is one, or when nothing is there at all (absence is the caller's to judge)."""
    import errno
    import os

    path = Path(path)
    if not os.path.lexists(path):
        return None
    try:
        path.stat()
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "a symbolic link loop"
        if err.errno == errno.ENOENT:
            return f"a dangling symbolic link (to {os.readlink(path)})"
        return f"cannot be read: {err.strerror or err}"
    if want == "file" and not path.is_file():
        return "a folder, where a file should be" if path.is_dir() else "not a regular file"
    if want == "folder" and not path.is_dir():
        return "a file, where a folder should be"
    if not os.access(path, os.R_OK | (os.X_OK if want == "folder" else 0)):
        return "not readable (permissions)"
    return None


#: Frames each per-frame input must cover when present, ``(first, last - num_frames)``: flow from t to t+1,
#: backward flow from t to t-1, depth every frame (from ``depth/`` where it has the frame, else ``disparity/``).
FRAME_COVERAGE = {"flow": (0, -1), "flow_backward": (1, 0), "depth": (0, 0)}


def frame_ranges(frames: list[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    out, start = [], None
    for k, f in enumerate(frames):
        if start is None:
            start = f
        if k + 1 == len(frames) or frames[k + 1] != f + 1:
            out.append(f"{start}" if start == f else f"{start}-{f}")
            start = None
    return ", ".join(out)


class SequenceFolder:
    """Paths of one sequence inside a sequence root (see docs/data.md)."""

    def __init__(self, root: Path, name: str):
        self.root, self.name = Path(root), name
        self.calib = self.root / "calib" / f"{name}.txt"
        self.poses = self.root / "poses" / f"{name}.txt"
        self.detections = self.root / "detections" / f"{name}.txt"
        self.pointrcnn = {cls: self.root / "detections" / "pointrcnn" / cls / f"{name}.txt" for cls in POINTRCNN_CLASSES}
        self.gt_txt = self.root / "instances_txt" / f"{name}.txt"
        self.gt_png = self.root / "instances" / name
        self.labels = self.root / "label_02" / f"{name}.txt"
        self.flow = self.root / "flow" / name
        self.flow_backward = self.root / "flow_backward" / name
        self.depth = self.root / "depth" / name
        self.disparity = self.root / "disparity" / name

    @functools.cached_property
    def frame_detections(self) -> Path | None:
        """The folder of the sequence's per-frame 3D detection files (``detections/NAME/SEQ/FRAME.txt``, any
        detector NAME), None without one; FormatError where two detectors have one, or a sequence has them
        and PointRCNN's per-sequence files too (which one is meant is not ours to guess)."""
        folder = self.root / "detections"
        found = sorted(p for p in folder.glob(f"*/{self.name}") if p.is_dir()) if folder.is_dir() and self.name not in KITTI_CLASS_NAMES else []
        if len(found) > 1:
            raise FormatError(found[1], f"sequence {self.name} has per-frame detections from two detectors, "
                                        f"{found[0].parent.name} and {found[1].parent.name}: keep one")
        if found and any(p.is_file() for p in self.pointrcnn.values()):
            raise FormatError(found[0], f"sequence {self.name} has per-frame detections here and PointRCNN's "
                                        f"per-sequence files ({self.root / 'detections' / 'pointrcnn'}/CLASS/{self.name}.txt): keep one")
        return found[0] if found else None

    def detection_files(self) -> dict[int, Path]:
        """Frame -> file of the per-frame 3D detections (`frame_detections`); FormatError for a file not named by
        its frame number."""
        folder = self.frame_detections
        if folder is None:
            return {}
        out = {}
        for path in sorted(folder.iterdir()):
            if path.name.startswith("."):
                continue
            out[frame_of_file(path)] = path
        return out

    def require(self, path: Path) -> Path:
        problem = path_problem(path)
        if problem:
            raise FormatError(path, problem)
        if not path.is_file():
            raise FormatError(path, f"missing: sequence {self.name} needs this file (see docs/data.md)")
        return path

    @staticmethod
    def frame_files(folder: Path) -> dict[int, Path]:
        """Frame index -> file for the ``FFFFFF.ext`` files of a per-frame folder (empty when it is absent).

        FormatError when the folder is not one, or two files claim one frame
        (``000005.flo`` and ``000005.png``): which one is meant is not ours to guess."""
        problem = path_problem(folder, "folder")
        if problem:
            raise FormatError(folder, problem)
        out: dict[int, Path] = {}
        if folder.is_dir():
            for p in sorted(folder.iterdir()):
                m = _FRAME_FILE.match(p.name)
                if m:
                    frame = int(m.group(1))
                    if frame in out:
                        raise FormatError(p, f"frame {frame} has two files, {out[frame].name} and {p.name}: keep one")
                    out[frame] = p
        return out

    def inputs(self) -> set[str]:
        """What the sequence's folder holds of ``masks`` (a detection file with masks), ``boxes3d`` (PointRCNN
        files), ``depth`` (a depth or disparity folder) and ``flow`` (a forward flow folder): `Sequence.inputs`."""
        found = {"masks"} if self.detections.is_file() else set()
        found |= {"boxes3d"} if self.has_boxes3d else set()
        found |= {"depth"} if self.depth.is_dir() or self.disparity.is_dir() else set()
        found |= {"flow"} if self.flow.is_dir() else set()
        return found

    @property
    def has_boxes3d(self) -> bool:
        """Whether the sequence has 3D detections (a PointRCNN file of a tracked class, or per-frame files)."""
        if any(p.is_file() for p in self.pointrcnn.values()):
            return True
        try:
            return self.frame_detections is not None
        except FormatError:
            return True  # two sources: reported by whoever reads them

    @property
    def boxes_only(self) -> bool:
        """Whether the sequence has 3D detections and no mask detections (tracked from its boxes alone)."""
        return self.has_boxes3d and not self.detections.is_file()

    def frames_of_detections(self) -> int:
        """The frame count of a sequence without poses, from its 3D detections: the last frame with a per-frame
        file, or with a line in a PointRCNN file, plus one."""
        files = self.detection_files()
        if files:
            return max(files) + 1
        frames = [d.frame for path in self.pointrcnn.values() if path.is_file() for d in read_pointrcnn(path)]
        if not frames:
            raise FormatError(self.poses, f"missing: sequence {self.name} has no poses and no 3D detection to count its frames by")
        return max(frames) + 1

    def input_folders(self, kind: str) -> list[Path]:
        """The folders a per-frame input (`FRAME_COVERAGE`) is read from."""
        return [self.depth, self.disparity] if kind == "depth" else [getattr(self, kind)]

    def missing_frames(self, num_frames: int) -> dict[str, list[int]]:
        """Per present per-frame input (`FRAME_COVERAGE`), the frames it has no file for."""
        out = {}
        for kind, (first, last) in FRAME_COVERAGE.items():
            folders = [f for f in self.input_folders(kind) if f.is_dir()]
            if folders:
                have = set().union(*(self.frame_files(f) for f in folders))
                missing = [t for t in range(first, num_frames + last) if t not in have]
                if missing:
                    out[kind] = missing
        return out

    def infer_image_size(self) -> tuple[int, int]:
        """The size most of the sequence's files agree on, else the default.

        Candidates: the first PNG of the flow / depth / disparity / instance
        folders (its header), the first line of the ground truth and of the
        detections; the most common wins, ties going to the earlier source.
        A file that disagrees is then reported by the readers.
        """
        candidates = []
        for folder in (self.flow, self.depth, self.disparity, self.gt_png):
            try:
                files = self.frame_files(folder)
            except FormatError:
                continue  # reported by whoever reads the folder
            pngs = [p for p in files.values() if p.suffix == ".png"]
            if pngs:
                size = _png_size(pngs[0])
                if size:
                    candidates.append(size)
        for path in (self.gt_txt, self.detections):
            size = _first_mask_size(path)
            if size:
                candidates.append(size)
        if not candidates:
            return DEFAULT_IMAGE_SIZE
        return max(candidates, key=lambda c: (candidates.count(c), -candidates.index(c)))


def _png_size(path: Path) -> tuple[int, int] | None:
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[12:16] != b"IHDR":
        return None
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    return (height, width) if height > 0 and width > 0 else None


def _first_mask_size(path: Path) -> tuple[int, int] | None:
    if not path.is_file():
        return None
    with open(path, "rb") as fh:
        for raw in fh:
            fields = raw.split()
            if len(fields) in (6, 10):
                try:
                    size = (int(fields[-3]), int(fields[-2]))
                except ValueError:
                    return None
                return size if size[0] > 0 and size[1] > 0 else None
    return None


_POOLS: dict[int, object] = {}


def _decoder_pool():
    """The threads every folder sequence of this process decodes its per-frame files in (OpenCV's PNG
    decoder and NumPy's conversions release the GIL, so decoding overlaps the tracker's own work).
    One pool per process id: a forked worker must not inherit a pool whose threads it does not have."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    pid = os.getpid()
    if pid not in _POOLS:
        _POOLS.clear()
        _POOLS[pid] = ThreadPoolExecutor(max_workers=2, thread_name_prefix="decode")
    return _POOLS[pid]


class _Ahead:
    """One per-frame input read through a window: when frames are asked for in order (going up, or
    going down, perhaps skipping fewer than ``AHEAD`` frames), the next ``AHEAD`` in that direction
    are decoded in the background; at most ``AHEAD + KEEP`` decoded frames are held, so memory does
    not grow with the sequence.  Any read's FormatError is raised to the caller that asks for that
    frame, as a plain read would."""

    AHEAD, KEEP = 3, 4

    def __init__(self, read, pool, num_frames: int):
        self.read, self.pool, self.num_frames = read, pool, num_frames
        self.futures: OrderedDict = OrderedDict()
        self.last: int | None = None
        self.direction = 1

    def _submit(self, t: int):
        future = self.futures.get(t)
        if future is None:
            future = self.futures[t] = self.pool.submit(self.read, t)
        return future

    def __call__(self, t: int):
        future = self._submit(t)
        self.futures.move_to_end(t)
        if self.last is not None and 0 < abs(t - self.last) <= self.AHEAD:  # in order, perhaps skipping a few
            self.direction = 1 if t > self.last else -1
            for k in range(1, self.AHEAD + 1):
                if 0 <= t + k * self.direction < self.num_frames:
                    self._submit(t + k * self.direction)
        self.last = t
        ahead = {t + k * self.direction for k in range(self.AHEAD + 1)}
        while len(self.futures) > self.AHEAD + self.KEEP:  # least recently asked first, never t or what is ahead of it
            victim = next((k for k in self.futures if k not in ahead), None)
            if victim is None:
                break
            self.futures.pop(victim).cancel()
        return future.result()


class _FolderSource:
    def __init__(self, layout: SequenceFolder, calib: Calibration, image_size, num_frames: int):
        self.layout, self.calib, self.image_size, self.num_frames = layout, calib, image_size, num_frames
        self._flow = layout.frame_files(layout.flow)
        self._flow_back = layout.frame_files(layout.flow_backward)
        self._depth = layout.frame_files(layout.depth)
        self._disparity = layout.frame_files(layout.disparity)
        self._gt_png = layout.frame_files(layout.gt_png)
        # decoded in threads ahead of a reader going frame by frame (the stages do), a bounded window of frames
        self._pool = _decoder_pool()
        self.flow_forward = _Ahead(self._flow_forward, self._pool, num_frames)
        self.flow_backward = _Ahead(self._flow_backward, self._pool, num_frames)
        self.depth = _Ahead(self._depth_frame, self._pool, num_frames)

    @functools.cached_property
    def _detections_by_frame(self) -> dict[int, list[DetectionRecord]]:
        grouped: dict[int, list[DetectionRecord]] = defaultdict(list)
        if self.layout.detections.is_file():
            for r in read_detections_txt(self.layout.detections, image_size=self.image_size, num_frames=self.num_frames):
                grouped[r.frame].append(r)
        return grouped

    @functools.cached_property
    def _gt_by_frame(self) -> dict[int, list[MotsRecord]] | None:
        if not self.layout.gt_txt.is_file():
            return None
        grouped: dict[int, list[MotsRecord]] = defaultdict(list)
        for r in read_mots_txt(self.layout.gt_txt, ground_truth=True, image_size=self.image_size, num_frames=self.num_frames):
            grouped[r.frame].append(r)
        return grouped

    def available(self) -> set[str]:
        return self.layout.inputs()

    @functools.cached_property
    def _boxes_by_frame(self) -> dict[int, list[tuple[int, PointRcnnDetection]]] | None:
        """Frame -> its 3D detections ``(KITTI MOTS class, line)`` from the PointRCNN files; None without any."""
        if not self.layout.has_boxes3d:
            return None
        grouped: dict[int, list] = defaultdict(list)
        files = self.layout.detection_files()
        if files:
            found = [d for path in files.values() for d in read_kitti_objects(path, num_frames=self.num_frames)]
            for d in scores_as_logits(found):
                if d.class_id in TRACKED_CLASSES:
                    grouped[d.frame].append((TRACKED_CLASSES[d.class_id], d))
            return grouped
        for cls, path in self.layout.pointrcnn.items():
            if path.is_file():
                for d in read_pointrcnn(path, num_frames=self.num_frames):
                    grouped[d.frame].append((POINTRCNN_CLASSES[cls], d))
        return grouped

    def detections(self, t):
        boxes = self._boxes_by_frame
        if boxes is not None:
            found = pointrcnn_detections(boxes.get(t, []), self.image_size, self.calib.reference_offset)
            if not self.layout.detections.is_file():
                return found
        dets = Detections.from_records(self._detections_by_frame.get(t, []), self.image_size)
        return dets if boxes is None else attach_boxes3d(dets, found)

    def _read_flow(self, files, t):
        path = files.get(t)
        if path is None:
            return None
        uv, valid = read_flow(path)
        self._check_size(path, uv.shape[:2])
        return Flow(uv, valid)

    def _flow_forward(self, t):
        return self._read_flow(self._flow, t)

    def _flow_backward(self, t):
        return self._read_flow(self._flow_back, t)

    def _depth_frame(self, t):
        if t in self._depth:
            path = self._depth[t]
            depth, valid = read_depth(path)
        elif t in self._disparity:
            path = self._disparity[t]
            depth, valid = read_depth(path, disparity=True, focal=self.calib.focal, baseline=self.calib.baseline)
        else:
            return None
        self._check_size(path, depth.shape)
        return Depth(depth, valid)

    def ground_truth(self, t):
        grouped = self._gt_by_frame
        if grouped is not None:
            return FrameMasks.from_records(grouped.get(t, []), self.image_size)
        if t in self._gt_png:
            ids = read_instance_png(self._gt_png[t], image_size=self.image_size)
            return FrameMasks.from_records(instance_map_to_records(t, ids), self.image_size)
        return None

    def _check_size(self, path, shape):
        if tuple(shape) != tuple(self.image_size):
            raise FormatError(path, f"image is {shape[0]}x{shape[1]}, the sequence's is {self.image_size[0]}x{self.image_size[1]}")


# ------------------------------------------------------------------ results


@dataclass(frozen=True)
class TrackRecord:
    """One tracked object in one frame (a tracker's output)."""

    frame: int
    track_id: int
    class_id: int
    score: float
    box: tuple[float, float, float, float]  # x1, y1, x2, y2
    rle: str | None  # the mask; None for a box without one (box evidence)
    image_size: tuple[int, int]
    #: the 3D box (h, w, l, x, y, z, rotation_y) in KITTI's reference camera frame, as KITTI files write it;
    #: None where the tracker has none
    box3d: tuple[float, ...] | None = None


@dataclass(frozen=True, eq=False)
class Tracks:
    """A tracker's output for one sequence."""

    sequence: str
    num_frames: int
    records: tuple[TrackRecord, ...]

    def frame(self, t: int) -> list[TrackRecord]:
        return [r for r in self.records if r.frame == t]

    def track_ids(self) -> list[int]:
        return sorted({r.track_id for r in self.records})

    @property
    def has_masks(self) -> bool:
        """Whether any record has a mask (a KITTI MOTS file can hold only those)."""
        return any(r.rle is not None for r in self.records)

    def to_mots_records(self) -> list[MotsRecord]:
        """The records with a mask, as KITTI MOTS lines."""
        return [MotsRecord(r.frame, r.track_id, r.class_id, r.image_size[0], r.image_size[1], r.rle) for r in self.records
                if r.rle is not None]

    def write_mots(self, path: str | Path) -> None:
        """KITTI MOTS result file (``frame obj_id class_id height width rle``), written atomically."""
        write_mots_txt(path, self.to_mots_records())

    @staticmethod
    def read_mots(path: str | Path, sequence: str, num_frames: int, *, image_size: tuple[int, int] | None = None) -> "Tracks":
        records = read_mots_txt(path, ground_truth=False, image_size=image_size, num_frames=num_frames)
        return Tracks(
            sequence,
            num_frames,
            tuple(
                TrackRecord(r.frame, r.obj_id, r.class_id, 1.0, rle_box(r.rle, r.height, r.width), r.rle, (r.height, r.width))
                for r in records
            ),
        )
