"""KITTI tracking files: labels and results, calibration, camera poses, seqmaps, PointRCNN detections.

* Labels (``label_02/SEQ.txt``): ``frame track_id type truncated occluded alpha x1 y1 x2
  y2 h w l x y z rotation_y``, results add a ``score`` column.  ``track_id -1`` and
  ``DontCare`` are ignore regions; ``x y z`` is the bottom centre of the box in the
  rectified camera frame.
* Calibration (``calib/SEQ.txt``): lines ``P0:`` .. ``P3:`` (3x4 row-major), ``R_rect``
  (3x3), ``Tr_velo_cam`` and ``Tr_imu_velo`` (3x4); the KITTI object spellings
  ``R0_rect``, ``Tr_velo_to_cam``, ``Tr_imu_to_velo`` are read as the same keys.
* Poses (KITTI odometry, ORB-SLAM2/3): one row of 12 numbers per frame, the 3x4
  camera-to-world matrix ``T_world_cam``.
* Seqmap: ``SEQ empty START END`` per line (TrackEval's ``evaluate_mots.seqmap.*``).
* PointRCNN (``detections/pointrcnn/CLASS/SEQ.txt``): comma separated ``frame, class
  (1 pedestrian, 2 car, 3 cyclist), x1, y1, x2, y2, score, h, w, l, x, y, z,
  rotation_y, alpha``.
* Per-frame 3D detections (``detections/NAME/SEQ/FRAME.txt``, OpenPCDet's KITTI output):
  KITTI's object format with a score, ``type truncated occluded alpha x1 y1 x2 y2 h w l
  x y z rotation_y score``, one object per line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..textfile import Line, format_number, lines, write_text_atomic

KITTI_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")
ROTATION_TOLERANCE = 1e-4  # max |R^T R - I| and |det R - 1| accepted for a pose's rotation


@dataclass(frozen=True)
class TrackingLabel:
    """One object in one frame of a KITTI tracking label (or result) file."""

    frame: int
    track_id: int
    type: str
    truncated: float
    occluded: int
    alpha: float
    box: tuple[float, float, float, float]  # x1, y1, x2, y2
    dimensions: tuple[float, float, float]  # h, w, l (metres)
    location: tuple[float, float, float]  # x, y, z: bottom centre, camera frame
    rotation_y: float
    score: float | None = None  # results only

    @property
    def is_ignore(self) -> bool:
        return self.track_id < 0 or self.type == "DontCare"


def read_tracking_labels(path: str | Path, *, results: bool | None = None, num_frames: int | None = None) -> list[TrackingLabel]:
    """Read KITTI tracking labels (17 columns) or results (18, with score).

    ``results=None`` accepts either per line; True / False require one.
    Checks the column count, numbers (finite), the object type, frames inside
    ``num_frames`` and that no track id repeats within a frame.
    """
    allowed = {None: (17, 18), True: (18,), False: (17,)}[results]
    out: list[TrackingLabel] = []
    seen: set[tuple[int, int]] = set()
    for number, fields in lines(path):
        line = Line(path, number, fields)
        n = line.expect_columns(*allowed, what="a KITTI tracking line")
        frame = line.int(0, "frame", minimum=0)
        track_id = line.int(1, "track_id", minimum=-1)
        kind = fields[2]
        if kind not in KITTI_TYPES:
            raise line.error(f"column 3 (type) must be one of {', '.join(KITTI_TYPES)}, got {kind!r}")
        truncated = line.float(3, "truncated")
        occluded = line.int(4, "occluded", minimum=-1)
        alpha = line.float(5, "alpha")
        box = tuple(line.floats(6, 4, "box"))
        dims = tuple(line.floats(10, 3, "dimensions"))
        loc = tuple(line.floats(13, 3, "location"))
        rot = line.float(16, "rotation_y")
        score = line.float(17, "score") if n == 18 else None
        if num_frames is not None and frame >= num_frames:
            raise line.error(f"frame {frame} is outside the sequence (frames 0..{num_frames - 1})")
        if track_id >= 0:
            if (frame, track_id) in seen:
                raise line.error(f"track id {track_id} appears twice in frame {frame}")
            seen.add((frame, track_id))
        out.append(TrackingLabel(frame, track_id, kind, truncated, occluded, alpha, box, dims, loc, rot, score))
    return out


def tracking_labels_text(labels: list[TrackingLabel]) -> str:
    """KITTI tracking label lines (17 columns, 18 with scores), sorted by frame (stable within a frame)."""

    def row(lab: TrackingLabel) -> str:
        values = [lab.frame, lab.track_id, lab.type, format_number(lab.truncated), lab.occluded, format_number(lab.alpha)]
        values += [format_number(v) for v in (*lab.box, *lab.dimensions, *lab.location, lab.rotation_y)]
        if lab.score is not None:
            values.append(format_number(lab.score))
        return " ".join(str(v) for v in values)

    return "".join(row(lab) + "\n" for lab in sorted(labels, key=lambda l: l.frame))


def write_tracking_labels(path: str | Path, labels: list[TrackingLabel]) -> None:
    """`tracking_labels_text`, written atomically."""
    write_text_atomic(path, tracking_labels_text(labels))


# ------------------------------------------------------------ calibration

_CALIB_KEYS = {
    "P0": ("P0", 12), "P1": ("P1", 12), "P2": ("P2", 12), "P3": ("P3", 12),
    "R_rect": ("R_rect", 9), "R0_rect": ("R_rect", 9),
    "Tr_velo_cam": ("Tr_velo_cam", 12), "Tr_velo_to_cam": ("Tr_velo_cam", 12),
    "Tr_imu_velo": ("Tr_imu_velo", 12), "Tr_imu_to_velo": ("Tr_imu_velo", 12),
}


@dataclass(frozen=True)
class Calibration:
    """Stereo calibration of a sequence (KITTI conventions; the left colour camera is P2)."""

    P2: np.ndarray  # (3, 4) left colour camera
    P3: np.ndarray  # (3, 4) right colour camera
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # P0, P1, R_rect, Tr_velo_cam, Tr_imu_velo

    @property
    def K(self) -> np.ndarray:
        return self.P2[:, :3]

    @property
    def left_projection(self) -> np.ndarray:
        """``[K | 0]``: the left colour camera's projection of points in its own frame.

        The depth maps, the poses and so every point of the tracker are in
        that frame (not KITTI's rectified reference frame, which P2 maps).
        """
        return np.concatenate([self.K, np.zeros((3, 1))], axis=1)

    @property
    def right_projection(self) -> np.ndarray:
        """The right colour camera's projection of points in the left colour camera's frame."""
        return np.concatenate([self.P3[:, :3], (self.P3[:, 3] - self.P2[:, 3])[:, None]], axis=1)

    @property
    def reference_offset(self) -> np.ndarray:
        """``K^-1 P2[:, 3]``: what a point in KITTI's rectified reference frame (where labels and 3D
        detections live) adds to become a point of the left colour camera's frame (about 6 cm in x)."""
        return np.linalg.solve(self.P2[:, :3], self.P2[:, 3])

    @property
    def focal(self) -> float:
        return float(self.P2[0, 0])

    @property
    def baseline(self) -> float:
        """Distance between the two colour cameras in metres."""
        return float((self.P2[0, 3] - self.P3[0, 3]) / self.P2[0, 0])

    def __eq__(self, other) -> bool:
        if not isinstance(other, Calibration):
            return NotImplemented
        return (
            np.array_equal(self.P2, other.P2)
            and np.array_equal(self.P3, other.P3)
            and self.extra.keys() == other.extra.keys()
            and all(np.array_equal(v, other.extra[k]) for k, v in self.extra.items())
        )

    __hash__ = None


def read_calibration(path: str | Path) -> Calibration:
    """Read a KITTI tracking calibration file; P2 and P3 are required."""
    values: dict[str, np.ndarray] = {}
    where: dict[str, int] = {}
    for number, fields in lines(path):
        line = Line(path, number, fields)
        key = fields[0].rstrip(":")
        if key not in _CALIB_KEYS:
            raise line.error(f"unknown calibration key {fields[0]!r} (expected P0: .. P3:, R_rect, Tr_velo_cam, Tr_imu_velo)")
        name, count = _CALIB_KEYS[key]
        if len(fields) - 1 != count:
            raise line.error(f"{key} needs {count} numbers, got {len(fields) - 1}")
        if name in values:
            raise line.error(f"{key} is given twice")
        numbers = np.array(line.floats(1, count, key))
        values[name] = numbers.reshape(3, 3) if count == 9 else numbers.reshape(3, 4)
        where[name] = number
    for required in ("P2", "P3"):
        if required not in values:
            raise FormatError(path, f"calibration has no {required}")
    P2, P3 = values.pop("P2"), values.pop("P3")
    if not P2[0, 0] > 0 or not P2[1, 1] > 0:
        raise FormatError(path, f"P2 must have positive focal lengths (columns 2 and 7), got fx={P2[0, 0]}, fy={P2[1, 1]}", where["P2"])
    if not (P2[0, 3] - P3[0, 3]) > 0:
        raise FormatError(path, f"P3 must be to the right of P2 (a positive baseline: P2's column 5 above P3's), got "
                          f"P2 {P2[0, 3]} and P3 {P3[0, 3]}", where["P3"])
    return Calibration(P2, P3, values)


def write_calibration(path: str | Path, calib: Calibration) -> None:
    entries = {"P0": calib.extra.get("P0"), "P1": calib.extra.get("P1"), "P2": calib.P2, "P3": calib.P3}
    entries.update({k: calib.extra.get(k) for k in ("R_rect", "Tr_velo_cam", "Tr_imu_velo")})
    text = "".join(
        f"{key}{':' if key.startswith('P') else ''} {' '.join(format_number(v) for v in np.ravel(m))}\n"
        for key, m in entries.items()
        if m is not None
    )
    write_text_atomic(path, text)


# ------------------------------------------------------------------ poses


def read_poses(path: str | Path) -> np.ndarray:
    """Camera-to-world poses ``T_world_cam``, ``(frames, 4, 4)``; rotations are checked."""
    poses = []
    for number, fields in lines(path):
        line = Line(path, number, fields)
        line.expect_columns(12, what="a pose (the row-major 3x4 camera-to-world matrix)")
        m = np.array(line.floats(0, 12, "pose")).reshape(3, 4)
        R = m[:, :3]
        off = np.max(np.abs(R.T @ R - np.eye(3)))
        det = np.linalg.det(R)
        if off > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
            raise line.error(f"the 3x3 block is not a rotation (|R^T R - I| = {off:.2g}, det = {det:.6g})")
        pose = np.eye(4)
        pose[:3] = m
        poses.append(pose)
    if not poses:
        raise FormatError(path, "no poses in the file")
    return np.stack(poses)


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must have shape (frames, 4, 4) or (frames, 3, 4), got {poses.shape}")
    write_text_atomic(path, "".join(" ".join(format_number(v) for v in p[:3].ravel()) + "\n" for p in poses))


# ---------------------------------------------------------------- seqmaps


@dataclass(frozen=True)
class SeqmapEntry:
    name: str
    start: int
    end: int  # last frame, inclusive

    @property
    def num_frames(self) -> int:
        return self.end + 1


#: The most frames a seqmap may claim for one sequence (KITTI's longest has 1059); larger is a broken file.
MAX_FRAMES = 100_000


def read_seqmap(path: str | Path) -> list[SeqmapEntry]:
    """``SEQ empty START END`` lines (END the last frame); names unique, START <= END < `MAX_FRAMES`."""
    out, seen = [], set()
    for number, fields in lines(path):
        line = Line(path, number, fields)
        line.expect_columns(4, what="a seqmap line (SEQ empty START END)")
        start = line.int(2, "start", minimum=0, maximum=MAX_FRAMES - 1)
        end = line.int(3, "end", minimum=0, maximum=MAX_FRAMES - 1)
        if end < start:
            raise line.error(f"end frame {end} is before start frame {start}")
        name = fields[0]
        if name in seen:
            raise line.error(f"sequence {name} is listed twice")
        seen.add(name)
        out.append(SeqmapEntry(name, start, end))
    return out


def write_seqmap(path: str | Path, entries: list[SeqmapEntry]) -> None:
    write_text_atomic(path, "".join(f"{e.name} empty {e.start:06d} {e.end:06d}\n" for e in entries))


# -------------------------------------------------------------- PointRCNN

POINTRCNN_CLASSES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}


@dataclass(frozen=True)
class PointRcnnDetection:
    frame: int
    class_id: int  # 1 pedestrian, 2 car, 3 cyclist (PointRCNN's numbering)
    box: tuple[float, float, float, float]
    score: float  # unbounded logit
    dimensions: tuple[float, float, float]  # h, w, l
    location: tuple[float, float, float]  # bottom centre, camera frame
    rotation_y: float
    alpha: float


#: The largest box side a 3D detection may have (metres): KITTI's longest objects (trams, trucks) are under 20 m.
MAX_BOX_SIZE = 30.0
#: A box's yaw must lie within +-2 pi (KITTI writes -pi .. pi).
MAX_ANGLE = 2 * math.pi


def check_box3d(line: Line, dimensions, location, rotation_y: float, first_column: int) -> None:
    """FormatError (naming the line and the column) for a 3D box a tracker cannot use as a measurement:
    a size not in (0, `MAX_BOX_SIZE`] metres, a bottom centre at or behind the camera (z <= 0), a yaw
    beyond +-2 pi.  ``first_column`` is the 0-based column of ``h``; ``x y z`` and ``rotation_y`` follow."""
    for k, (name, value) in enumerate(zip(("h", "w", "l"), dimensions)):
        if not 0.0 < value <= MAX_BOX_SIZE:
            raise line.error(f"column {first_column + k + 1} ({name}, metres) must be in (0, {MAX_BOX_SIZE:g}], got {value:g}: "
                             "not a 3D box a tracker can use (a 2D-only detection has no 3D fields to give)")
    if not location[2] > 0.0:
        raise line.error(f"column {first_column + 6} (z, metres) must be positive: the box's centre is "
                         f"{'at' if location[2] == 0 else 'behind'} the camera (z = {location[2]:g})")
    if abs(rotation_y) > MAX_ANGLE:
        raise line.error(f"column {first_column + 7} (rotation_y, radians) must be within +-2 pi, got {rotation_y:g}")


POINTRCNN_COLUMNS = "frame, class, x1, y1, x2, y2, score, h, w, l, x, y, z, rotation_y, alpha"


def read_pointrcnn(path: str | Path, *, num_frames: int | None = None) -> list[PointRcnnDetection]:
    """Read a PointRCNN detection file; every 3D box is checked (`check_box3d`), as is the 2D box's order."""
    out = []
    for number, fields in lines(path, sep=","):
        line = Line(path, number, fields)
        if len(fields) == 7:  # frame, class, the 2D box and the score: a 2D detector's line
            raise line.error(f"the 3D fields are absent: a PointRCNN line has 15 columns ({POINTRCNN_COLUMNS}), "
                             "this one the first 7")
        if 7 < len(fields) < 15:
            missing = POINTRCNN_COLUMNS.split(", ")[len(fields):]
            raise line.error(f"the line is short: {len(fields)} of the 15 columns of a PointRCNN line ({POINTRCNN_COLUMNS}); "
                             f"missing: {', '.join(missing)}")
        line.expect_columns(15, what=f"a PointRCNN line ({POINTRCNN_COLUMNS})")
        frame = line.int(0, "frame", minimum=0)
        class_id = line.int(1, "class")
        if class_id not in POINTRCNN_CLASSES:
            raise line.error(f"column 2 (class) must be 1 (pedestrian), 2 (car) or 3 (cyclist), got {class_id}")
        if num_frames is not None and frame >= num_frames:
            raise line.error(f"frame {frame} is outside the sequence (frames 0..{num_frames - 1})")
        names = ("x1", "y1", "x2", "y2", "score", "h", "w", "l", "x", "y", "z", "rotation_y", "alpha")
        v = [line.float(2 + k, name) for k, name in enumerate(names)]
        if v[2] < v[0] or v[3] < v[1]:
            raise line.error(f"the 2D box must have x1 <= x2 and y1 <= y2, got ({v[0]:g}, {v[1]:g}, {v[2]:g}, {v[3]:g})")
        check_box3d(line, v[5:8], v[8:11], v[11], 7)
        out.append(PointRcnnDetection(frame, class_id, tuple(v[0:4]), v[4], tuple(v[5:8]), tuple(v[8:11]), v[11], v[12]))
    return out


KITTI_OBJECT_COLUMNS = "type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score"
#: the types of a per-frame detection file that are kept, by PointRCNN's class numbers (the rest, vans, trucks,
#: ..., are read, checked and left out)
KITTI_OBJECT_CLASSES = {v: k for k, v in POINTRCNN_CLASSES.items()}


def frame_of_file(path: Path) -> int:
    """The frame a per-frame file is named for (``000042.txt``: 42); FormatError for a name that is no number."""
    stem = Path(path).stem
    if not stem.isdigit() or Path(path).suffix != ".txt":
        raise FormatError(path, "a per-frame detection file must be named by its frame number, FRAME.txt (000042.txt), "
                                f"not {Path(path).name!r}")
    return int(stem)


def read_kitti_objects(path: str | Path, *, num_frames: int | None = None) -> list[PointRcnnDetection]:
    """Read one frame's 3D detections in KITTI's object format (OpenPCDet's and most 3D detectors' output:
    ``detections/NAME/SEQ/FRAME.txt``, one line per object, `KITTI_OBJECT_COLUMNS`), the frame from the file's name.

    Cars, pedestrians and cyclists are returned (as `PointRcnnDetection`, the score as the file gives it); the
    other KITTI types are checked and left out.  Every 3D box is checked (`check_box3d`), as is the 2D box's order."""
    path = Path(path)
    frame = frame_of_file(path)
    if num_frames is not None and frame >= num_frames:
        raise FormatError(path, f"frame {frame} is outside the sequence (frames 0..{num_frames - 1})")
    out = []
    for number, fields in lines(path):
        line = Line(path, number, fields)
        if len(fields) == 15:
            raise line.error(f"no score: a detection line has 16 columns ({KITTI_OBJECT_COLUMNS}), this one 15, "
                             "as a KITTI label has (a label is ground truth, not a detector's output)")
        line.expect_columns(16, what=f"a KITTI object detection line ({KITTI_OBJECT_COLUMNS})")
        kind = fields[0]
        if kind not in KITTI_TYPES:
            raise line.error(f"column 1 (type) must be one of {', '.join(KITTI_TYPES)}, got {kind!r}")
        names = ("truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z", "rotation_y", "score")
        v = [line.float(1 + k, name) for k, name in enumerate(names)]
        if v[5] < v[3] or v[6] < v[4]:
            raise line.error(f"the 2D box must have x1 <= x2 and y1 <= y2, got ({v[3]:g}, {v[4]:g}, {v[5]:g}, {v[6]:g})")
        check_box3d(line, v[7:10], v[10:13], v[13], 8)
        if kind in KITTI_OBJECT_CLASSES:
            out.append(PointRcnnDetection(frame, KITTI_OBJECT_CLASSES[kind], tuple(v[3:7]), v[14], tuple(v[7:10]),
                                          tuple(v[10:13]), v[13], v[2]))
    return out


def write_kitti_objects(path: str | Path, detections: list[PointRcnnDetection]) -> None:
    """One frame's detections as a KITTI object file (`read_kitti_objects`' format; truncation and occlusion 0)."""
    def row(d: PointRcnnDetection) -> str:
        values = (d.alpha, *d.box, *d.dimensions, *d.location, d.rotation_y, d.score)
        return " ".join([POINTRCNN_CLASSES[d.class_id], "0", "0"] + [format_number(v) for v in values])

    write_text_atomic(path, "".join(row(d) + "\n" for d in detections))


def write_pointrcnn(path: str | Path, detections: list[PointRcnnDetection]) -> None:
    def row(d: PointRcnnDetection) -> str:
        values = (*d.box, d.score, *d.dimensions, *d.location, d.rotation_y, d.alpha)
        return ",".join([str(d.frame), str(d.class_id)] + [format_number(v) for v in values])

    write_text_atomic(path, "".join(row(d) + "\n" for d in sorted(detections, key=lambda d: d.frame)))
