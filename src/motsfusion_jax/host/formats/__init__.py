"""Readers and writers of the KITTI / KITTI MOTS file formats.

Every reader checks what it reads and raises `FormatError` (file, line, what
was expected) and nothing else, whatever bytes it is given; every writer
writes atomically (temporary name, then rename) and round-trips exactly; the
text writers' ``*_text`` functions give the file's text without writing it.
"""

from .dense import (
    read_depth,
    read_depth_png,
    read_disparity_png,
    read_flo,
    read_flow,
    read_kitti_flow_png,
    read_png,
    write_png,
    write_depth_npy,
    write_depth_png,
    write_disparity_png,
    write_flo,
    write_kitti_flow_png,
)
from .kitti import (
    Calibration,
    PointRcnnDetection,
    SeqmapEntry,
    TrackingLabel,
    read_calibration,
    read_kitti_objects,
    read_pointrcnn,
    read_poses,
    read_seqmap,
    read_tracking_labels,
    tracking_labels_text,
    write_calibration,
    write_kitti_objects,
    write_pointrcnn,
    write_poses,
    write_seqmap,
    write_tracking_labels,
)
from .mots import (
    IGNORE_CLASS,
    IGNORE_ID,
    DetectionRecord,
    MotsRecord,
    instance_map_to_records,
    mots_text,
    read_detections_txt,
    read_instance_png,
    read_mots_txt,
    records_to_instance_map,
    write_detections_txt,
    write_instance_png,
    write_mots_txt,
)
