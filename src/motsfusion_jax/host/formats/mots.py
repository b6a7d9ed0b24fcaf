"""KITTI MOTS annotations and results, instance-map PNGs and TrackR-CNN-style detections.

* ``SEQ.txt`` (annotations and results): ``frame obj_id class_id height width rle`` per
  line.  Ground truth ids are ``class_id * 1000 + instance``; ``class_id 10`` with
  ``obj_id 10000`` marks ignore regions.  Classes: 1 car, 2 pedestrian.
* Instance PNG (``instances/SEQ/FFFFFF.png``): 16-bit, pixel = obj_id, 0 background,
  10000 ignore.
* Detections (``detections/SEQ.txt``): ``frame x1 y1 x2 y2 score class_id height width rle``.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from ..errors import FormatError
from ..rle import RleError, check_rle, decode_rle, encode_mask, rle_object
from ..textfile import Line, format_number, lines, write_text_atomic
from .dense import read_png, write_png


class ObjectClass(IntEnum):
    """The KITTI MOTS class ids (an int wherever an int is expected: in files, arrays and dictionary keys)."""

    CAR = 1
    PEDESTRIAN = 2

    @property
    def label(self) -> str:
        """``"car"`` / ``"pedestrian"``: the name TrackEval and the per-class settings' keys (`tracking.config.PerClass`) use."""
        return self.name.lower()


CAR, PEDESTRIAN = ObjectClass.CAR, ObjectClass.PEDESTRIAN
IGNORE_CLASS = 10
IGNORE_ID = 10000
EVALUATED_CLASSES = (CAR, PEDESTRIAN)


@dataclass(frozen=True)
class MotsRecord:
    """One object's mask in one frame (a line of a KITTI MOTS file)."""

    frame: int
    obj_id: int
    class_id: int
    height: int
    width: int
    rle: str  # COCO compressed RLE string

    @property
    def is_ignore(self) -> bool:
        return self.class_id == IGNORE_CLASS

    def rle_object(self) -> dict:
        return rle_object(self.rle, self.height, self.width)


@dataclass(frozen=True)
class DetectionRecord:
    """One detection with its mask (a line of a TrackR-CNN-style detection file)."""

    frame: int
    box: tuple[float, float, float, float]  # x1, y1, x2, y2 in pixels
    score: float
    class_id: int
    height: int
    width: int
    rle: str

    def rle_object(self) -> dict:
        return rle_object(self.rle, self.height, self.width)


def _check_size_and_rle(line: Line, counts: str, height: int, width: int, image_size) -> None:
    if image_size is not None and (height, width) != tuple(image_size):
        raise line.error(
            f"mask size {height}x{width} differs from the sequence's image size {image_size[0]}x{image_size[1]}"
        )
    try:
        check_rle(counts, height, width)
    except RleError as err:
        raise line.error(str(err)) from None


def _check_frame(line: Line, frame: int, num_frames: int | None) -> None:
    if num_frames is not None and frame >= num_frames:
        raise line.error(f"frame {frame} is outside the sequence (frames 0..{num_frames - 1})")


def read_mots_txt(
    path: str | Path,
    *,
    ground_truth: bool = False,
    image_size: tuple[int, int] | None = None,
    num_frames: int | None = None,
    check_overlap: bool | None = None,
) -> list[MotsRecord]:
    """Read a KITTI MOTS annotation (``ground_truth=True``) or result file.

    Checks: 6 columns, integer fields, a valid RLE of the line's size (and of
    ``image_size`` = (height, width) when given), frames inside ``num_frames``,
    no object id twice in a frame.  Ground truth additionally: ids follow
    ``class * 1000 + instance`` (10000 for ignore), and masks do not overlap
    (``check_overlap``, default: for ground truth; MOTS results must not
    overlap either, so the evaluation asks for it too).
    """
    records: list[MotsRecord] = []
    seen: set[tuple[int, int]] = set()
    line_of: dict[int, list[tuple[int, MotsRecord]]] = defaultdict(list)
    for number, fields in lines(path):
        line = Line(path, number, fields)
        line.expect_columns(6, what="a KITTI MOTS line (frame obj_id class_id height width rle)")
        frame = line.int(0, "frame", minimum=0)
        obj_id = line.int(1, "obj_id", minimum=0)
        class_id = line.int(2, "class_id", minimum=0)
        height = line.int(3, "height", minimum=1)
        width = line.int(4, "width", minimum=1)
        counts = fields[5]
        _check_frame(line, frame, num_frames)
        _check_size_and_rle(line, counts, height, width, image_size)
        if class_id not in (*EVALUATED_CLASSES, IGNORE_CLASS):
            raise line.error(f"class_id must be 1 (car), 2 (pedestrian) or 10 (ignore), got {class_id}")
        if ground_truth:
            if class_id == IGNORE_CLASS and obj_id != IGNORE_ID:
                raise line.error(f"an ignore region (class 10) must have obj_id 10000, got {obj_id}")
            if class_id != IGNORE_CLASS and obj_id // 1000 != class_id:
                raise line.error(f"ground-truth obj_id must be class_id * 1000 + instance, got obj_id {obj_id} for class {class_id}")
        if (frame, obj_id) in seen:
            raise line.error(f"object id {obj_id} appears twice in frame {frame}")
        seen.add((frame, obj_id))
        record = MotsRecord(frame, obj_id, class_id, height, width, counts)
        records.append(record)
        line_of[frame].append((number, record))
    overlap_matters = ground_truth if check_overlap is None else check_overlap
    if overlap_matters:
        for frame, entries in line_of.items():
            _check_no_overlap(path, entries)
    return records


def _check_no_overlap(path, entries: list[tuple[int, MotsRecord]]) -> None:
    if len(entries) < 2:
        return
    merged = entries[0][1].rle_object()
    for number, record in entries[1:]:
        obj = record.rle_object()
        if obj["size"] != merged["size"]:
            raise FormatError(path, f"mask size {record.height}x{record.width} differs from the frame's other masks", number)
        if mask_utils.area(mask_utils.merge([merged, obj], intersect=True)) > 0:
            raise FormatError(path, f"mask of object {record.obj_id} overlaps another mask in frame {record.frame}", number)
        merged = mask_utils.merge([merged, obj], intersect=False)


def mots_text(records: list[MotsRecord]) -> str:
    """KITTI MOTS lines (``frame obj_id class_id height width rle``) sorted by frame (stable within a frame)."""
    ordered = sorted(records, key=lambda r: r.frame)
    return "".join(f"{r.frame} {r.obj_id} {r.class_id} {r.height} {r.width} {r.rle}\n" for r in ordered)


def write_mots_txt(path: str | Path, records: list[MotsRecord]) -> None:
    """`mots_text`, written atomically."""
    write_text_atomic(path, mots_text(records))


def read_detections_txt(
    path: str | Path, *, image_size: tuple[int, int] | None = None, num_frames: int | None = None
) -> list[DetectionRecord]:
    """Read TrackR-CNN-style detections: ``frame x1 y1 x2 y2 score class_id height width rle``."""
    records = []
    for number, fields in lines(path):
        line = Line(path, number, fields)
        line.expect_columns(10, what="a detection line (frame x1 y1 x2 y2 score class_id height width rle)")
        frame = line.int(0, "frame", minimum=0)
        box = tuple(line.floats(1, 4, "box"))
        if not (box[0] <= box[2] and box[1] <= box[3]):
            raise line.error(f"box must have x1 <= x2 and y1 <= y2, got {box}")
        score = line.float(5, "score")
        class_id = line.int(6, "class_id", minimum=0)
        height = line.int(7, "height", minimum=1)
        width = line.int(8, "width", minimum=1)
        _check_frame(line, frame, num_frames)
        _check_size_and_rle(line, fields[9], height, width, image_size)
        records.append(DetectionRecord(frame, box, score, class_id, height, width, fields[9]))
    return records


def write_detections_txt(path: str | Path, records: list[DetectionRecord]) -> None:
    ordered = sorted(records, key=lambda r: r.frame)
    text = "".join(
        f"{r.frame} {' '.join(format_number(v) for v in r.box)} {format_number(r.score)} "
        f"{r.class_id} {r.height} {r.width} {r.rle}\n"
        for r in ordered
    )
    write_text_atomic(path, text)


# ----------------------------------------------------------- instance PNGs


def read_instance_png(path: str | Path, *, image_size: tuple[int, int] | None = None) -> np.ndarray:
    """A KITTI MOTS instance map: ``(height, width)`` uint16 of object ids."""
    image = read_png(path, channels=1, dtype=np.uint16)
    if image_size is not None and image.shape != tuple(image_size):
        raise FormatError(path, f"image is {image.shape[0]}x{image.shape[1]}, the sequence's is {image_size[0]}x{image_size[1]}")
    ids = np.unique(image)
    bad = [int(i) for i in ids if i != 0 and i != IGNORE_ID and (i // 1000) not in EVALUATED_CLASSES]
    if bad:
        raise FormatError(path, f"pixel values must be 0, 10000 or class * 1000 + instance (class 1 or 2), found {bad[:5]}")
    return image


def write_instance_png(path: str | Path, ids: np.ndarray) -> None:
    ids = np.asarray(ids)
    if ids.ndim != 2 or ids.min(initial=0) < 0 or ids.max(initial=0) > 65535:
        raise ValueError("ids must be a 2-D array of values in 0..65535")
    write_png(path, ids.astype(np.uint16))


def instance_map_to_records(frame: int, ids: np.ndarray) -> list[MotsRecord]:
    """The MOTS records of one instance map (ignore pixels become one class-10 record)."""
    height, width = ids.shape
    out = []
    for obj_id in np.unique(ids):
        if obj_id == 0:
            continue
        class_id = IGNORE_CLASS if obj_id == IGNORE_ID else int(obj_id) // 1000
        out.append(MotsRecord(frame, int(obj_id), class_id, height, width, encode_mask(ids == obj_id)))
    return out


def records_to_instance_map(records: list[MotsRecord], height: int, width: int) -> np.ndarray:
    """Instance map of one frame's (non-overlapping) records."""
    ids = np.zeros((height, width), np.uint16)
    for r in records:
        ids[decode_rle(r.rle, r.height, r.width)] = r.obj_id
    return ids
