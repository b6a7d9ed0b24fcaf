"""Write a generated scene as a sequence folder (docs/data.md) and measure its sensors.

Files: ``calib/``, ``poses/``, ``detections/``, ``flow/`` and ``flow_backward/``
(KITTI flow PNGs), ``disparity/`` (stereo) or ``depth/`` (LiDAR, mono),
``instances_txt/`` (KITTI MOTS ground truth), ``label_02/`` (KITTI tracking
labels), the seqmap ``evaluate_mots.seqmap.train`` (merged with sequences
already there) and ``generator/SEQ.json`` (settings and measured statistics).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..host.formats.dense import write_depth_png, write_disparity_png, write_kitti_flow_png
from ..host.formats.kitti import (POINTRCNN_CLASSES, SeqmapEntry, read_seqmap, write_calibration, write_pointrcnn, write_poses,
                                  write_seqmap, write_tracking_labels)
from ..host.formats.mots import DetectionRecord, ObjectClass, write_detections_txt, write_mots_txt
from ..host.errors import FormatError
from ..host.textfile import write_text_atomic
from .generate import MIN_MASK_PX, SEQMAP_NAME, SceneSource, SensorConfig
from .scene import Scene
from .sensors import depth_error

CLASS_NAMES = {c: c.label for c in ObjectClass}


def occlusion_gaps(visible: dict[int, list[int]], in_view: dict[int, list[int]], min_px: int = MIN_MASK_PX) -> list[dict]:
    """Full-occlusion gaps: runs of frames where a track is in view but shows fewer than
    ``min_px`` pixels (nothing a detector could find), visible right before and after."""
    gaps = []
    for track, vis in visible.items():
        frames = sorted(vis)
        seen = [t for t in frames if vis[t] >= min_px]
        for a, b in zip(seen, seen[1:]):
            if b - a > 1:
                between = range(a + 1, b)
                if all(in_view[track].get(t, 0) > 0 and vis.get(t, 0) < min_px for t in between):
                    gaps.append({"track": track, "last_visible": a, "reappears": b, "length": b - a - 1})
    return gaps


#: Per-frame folders a sequence may have; a new render of a sequence replaces all of them.
_FRAME_PARTS = ("flow", "flow_backward", "depth", "disparity")


#: bytes a pixel of a frame's PNG takes, compressed at OpenCV's default zlib level, and uncompressed (level 0): a KITTI
#: flow (forward or backward) and each depth sensor's map, measured on replays of KITTI 0001 and the street (their
#: content changes them by a few per cent; docs/scenes.md)
PNG_BYTES_PER_PIXEL = {"flow": (2.6, 6.0), "stereo": (1.5, 2.0), "mono": (1.7, 2.0), "lidar": (0.2, 2.0), "none": (0.0, 0.0)}


def expected_bytes(scene: Scene, config: SensorConfig, png_compression: int | None = None) -> int:
    """About how many bytes `write_sequence` writes for ``scene``: its per-frame PNGs (forward and backward flow
    of every frame but one, the depth sensor's map of every frame) and 1 % more for the text files."""
    level = 1 if png_compression == 0 else 0
    pixels = scene.image_size[0] * scene.image_size[1]
    maps = (2 * (scene.num_frames - 1) * PNG_BYTES_PER_PIXEL["flow"][level]
            + scene.num_frames * PNG_BYTES_PER_PIXEL[config.depth.kind][level])
    return int(1.01 * maps * pixels)


def write_sequence(scene: Scene, config: SensorConfig, out: str | Path, *, kitti_root: Path | None = None, progress: bool = True,
                   png_compression: int | None = None) -> dict:
    """Render ``scene`` into the sequence folder ``out``; returns the measured statistics (those of
    ``generator/NAME.json``, and the run's ``seconds``, ``cpu_seconds`` and ``bytes`` written).

    The sequence is rendered into a hidden folder of this process inside ``out``
    (``.rendering-NAME.PID``) and moved into place when complete, its ``generator/NAME.json`` last
    (the mark of a finished render): an interrupted render leaves the previous sequence of that name
    (or none) and the hidden folder, never a part-written sequence.  A new render replaces every part
    of the old one.  Renders running at once into one root (worker processes, two commands) each
    stage on their own and move into place one at a time, under a lock on the root: the sequence in
    place is always one render whole, and the seqmap keeps every sequence.  ``png_compression``
    (0 .. 9, None: OpenCV's default) is the flow and depth PNGs' zlib level: 0 writes and reads
    fastest for 2.3 times the disk (docs/scenes.md).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _remove_stale_staging(out, scene.name)
    staging = out / f".rendering-{scene.name}.{os.getpid()}"
    start, cpu = time.perf_counter(), time.process_time()
    stats = _render(scene, config, staging, kitti_root, progress, png_compression)
    written = sum(f.stat().st_size for f in staging.rglob("*") if f.is_file())
    with _root_lock(out):
        _move_into_place(staging, out, scene.name)
        _merge_seqmap(out / SEQMAP_NAME, SeqmapEntry(scene.name, 0, scene.num_frames - 1))
    # what this run cost; returned, not written (the folder is the same for a seed, whatever the machine)
    return {**stats, "seconds": time.perf_counter() - start, "cpu_seconds": time.process_time() - cpu, "bytes": written}


def _remove_stale_staging(out: Path, name: str) -> None:
    """Staging folders of ``name`` left by interrupted renders: this process's own, or one whose process is gone."""
    for folder in out.glob(f".rendering-{name}*"):
        owner = folder.name[len(f".rendering-{name}"):]
        if owner == "":
            stale = True  # no owner recorded
        elif owner[0] == "." and owner[1:].isdigit():
            stale = int(owner[1:]) == os.getpid() or not _process_alive(int(owner[1:]))
        else:
            continue  # another sequence whose name starts with ``name``
        if stale:
            shutil.rmtree(folder, ignore_errors=True)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, another user's
    return True


@contextmanager
def _root_lock(out: Path):
    """An exclusive lock on the sequence root ``out`` itself (``flock`` on the folder: advisory, POSIX
    only; no lock file is left in the root)."""
    try:
        import fcntl
    except ImportError:  # Windows: no lock, renders into one root must not overlap there
        yield
        return
    handle = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield
    finally:
        os.close(handle)  # closing releases the lock


def _move_into_place(staging: Path, out: Path, name: str) -> None:
    for part in _FRAME_PARTS:  # parts of an older render that this one does not have (another depth model)
        if (out / part / name).exists() and not (staging / part / name).exists():
            shutil.rmtree(out / part / name)
    boxes = Path("detections") / "pointrcnn"  # one file per class and sequence, beside other sequences' files
    for cls in POINTRCNN_CLASSES.values():
        if (out / boxes / cls / f"{name}.txt").exists() and not (staging / boxes / cls / f"{name}.txt").exists():
            (out / boxes / cls / f"{name}.txt").unlink()  # an older render's 3D boxes (this one has other detections)
    if (staging / boxes).is_dir():
        for src in sorted((staging / boxes).glob("*/*.txt")):
            dest = out / src.relative_to(staging)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dest)
        shutil.rmtree(staging / boxes)
    entries = sorted((p for part in staging.iterdir() for p in part.iterdir()), key=lambda p: p.parent.name == "generator")
    for src in entries:
        dest = out / src.parent.name / src.name
        dest.parent.mkdir(parents=True, exist_ok=True)
        if dest.is_dir() and not dest.is_symlink():
            shutil.rmtree(dest)
        os.replace(src, dest)
    shutil.rmtree(staging)


def _render(scene: Scene, config: SensorConfig, out: Path, kitti_root: Path | None, progress: bool,
            png_compression: int | None = None) -> dict:
    name = scene.name
    source = SceneSource(scene, config, kitti_root)
    calib = scene.calib
    write_calibration(out / "calib" / f"{name}.txt", calib)
    write_poses(out / "poses" / f"{name}.txt", scene.poses)

    detections, gt, labels = [], [], []
    epe, density = [], []
    counts = defaultdict(lambda: {"gt": 0, "tp": 0, "fp": 0})
    visible: dict[int, dict[int, int]] = defaultdict(dict)
    in_view: dict[int, dict[int, int]] = defaultdict(dict)
    frames = range(scene.num_frames)
    with _Writer() as writer:
        for t in tqdm(frames, desc=f"rendering {name}", unit="frame", disable=not progress):
            render = source.render(t)
            dets = source.detections(t)
            truth = source.detection_truth[t]
            classes = source.classes[t]
            for k, box in enumerate(scene.boxes[t]):
                if box.track_id >= 0 and classes[k] in CLASS_NAMES:
                    visible[box.track_id][t] = int(render.visible_area[k])
                    in_view[box.track_id][t] = int(render.full_area[k])
                    if render.visible_area[k] >= MIN_MASK_PX:
                        counts[classes[k]]["gt"] += 1
            for j in range(len(dets)):
                k = truth[j]
                hit = k >= 0 and classes[k] == dets.class_ids[j] and render.visible_area[k] >= MIN_MASK_PX
                counts[int(dets.class_ids[j])]["tp" if hit else "fp"] += 1
                detections.append(DetectionRecord(t, tuple(dets.boxes[j]), float(dets.scores[j]), int(dets.class_ids[j]), *scene.image_size, dets.masks[j]))
            gt += source.mots_records(t)
            labels += source.tracking_labels(t)

            depth = source.depth(t)
            if depth is not None:
                e, d = depth_error(render.depth, depth.depth, depth.valid)
                epe.append(e)
                density.append(d)
                frame_file = f"{t:06d}.png"
                if config.depth.kind == "stereo":
                    writer.submit(write_disparity_png, out / "disparity" / name / frame_file, depth.depth, focal=calib.focal,
                                  baseline=calib.baseline, compression=png_compression)
                else:
                    writer.submit(write_depth_png, out / "depth" / name / frame_file, depth.depth, depth.valid, png_compression)
            forward = source.flow_forward(t)
            if forward is not None:
                writer.submit(write_kitti_flow_png, out / "flow" / name / f"{t:06d}.png", forward.uv, forward.valid, png_compression)
            backward = source.flow_backward(t)
            if backward is not None:
                writer.submit(write_kitti_flow_png, out / "flow_backward" / name / f"{t:06d}.png", backward.uv, backward.valid,
                              png_compression)

    write_detections_txt(out / "detections" / f"{name}.txt", detections)
    if config.detections == "pointrcnn":  # the 3D box of every detection written, frames renumbered as the scene's
        used = defaultdict(list)
        for t, lines in source.pointrcnn_used.items():
            for d in lines:
                used[POINTRCNN_CLASSES[d.class_id]].append(dataclasses.replace(d, frame=t))
        for cls in ("Car", "Pedestrian"):
            write_pointrcnn(out / "detections" / "pointrcnn" / cls / f"{name}.txt", used.get(cls, []))
    write_mots_txt(out / "instances_txt" / f"{name}.txt", gt)
    write_tracking_labels(out / "label_02" / f"{name}.txt", labels)

    gaps = occlusion_gaps(visible, in_view)
    stats = {
        "sequence": name,
        "frames": scene.num_frames,
        "first_source_frame": scene.first_frame,
        "image_size": list(scene.image_size),
        "detections": config.detections,
        "depth": config.depth.kind,
        "seed": config.seed,
        "png_compression": png_compression,
        "detector": {
            CLASS_NAMES[c]: {
                "ground_truth": v["gt"],
                "true_positives": v["tp"],
                "false_positives": v["fp"],
                "recall": v["tp"] / v["gt"] if v["gt"] else None,
                "precision": v["tp"] / (v["tp"] + v["fp"]) if v["tp"] + v["fp"] else None,
            }
            for c, v in sorted(counts.items())
            if c in CLASS_NAMES
        },
        "depth_epe_m": float(np.mean(epe)) if epe else None,
        "depth_density": float(np.mean(density)) if density else None,
        "full_occlusion_gaps": len(gaps),
        "gap_lengths": sorted(g["length"] for g in gaps),
        "gaps": gaps,
        "settings": {"depth_model": asdict(config.depth), "flow_model": asdict(config.flow), "detector": asdict(config.detector)},
    }
    write_text_atomic(out / "generator" / f"{name}.json", json.dumps(stats, indent=2) + "\n")
    return stats


class _Writer:
    """The frames' PNGs encoded and written in two threads while the next frame renders (OpenCV's
    encoder releases the GIL); at most ``PENDING`` writes wait, so memory stays a few frames.  A
    write's error is raised by the next `submit` or when the block ends, which waits for every write
    (an exception in the block cancels the writes not started)."""

    PENDING = 6

    def __init__(self):
        from concurrent.futures import ThreadPoolExecutor

        self.pool, self.pending = ThreadPoolExecutor(2, thread_name_prefix="png-write"), []

    def submit(self, write, *args, **kwargs) -> None:
        self.pending.append(self.pool.submit(write, *args, **kwargs))
        while len(self.pending) > self.PENDING:
            self.pending.pop(0).result()

    def __enter__(self):
        return self

    def __exit__(self, kind, error, trace) -> None:
        try:
            if kind is None:
                for job in self.pending:
                    job.result()
        finally:
            self.pool.shutdown(cancel_futures=True)


def _merge_seqmap(path: Path, entry: SeqmapEntry) -> None:
    entries = []
    if path.is_file():
        try:
            entries = [e for e in read_seqmap(path) if e.name != entry.name]
        except FormatError:
            entries = []  # a broken seqmap of ours is rewritten
    write_seqmap(path, sorted(entries + [entry], key=lambda e: e.name))


def summary_lines(stats: dict) -> list[str]:
    """A person-readable summary of `write_sequence`'s statistics."""
    lines = [f"{stats['sequence']}: {stats['frames']} frames, detections {stats['detections']}, depth {stats['depth']}"]
    for cls, d in stats["detector"].items():
        r = "-" if d["recall"] is None else f"{d['recall']:.3f}"
        p = "-" if d["precision"] is None else f"{d['precision']:.3f}"
        lines.append(f"  {cls:<10} recall {r}  precision {p}  ({d['true_positives']} TP, {d['false_positives']} FP, {d['ground_truth']} visible objects)")
    if stats["depth_epe_m"] is not None:
        lines.append(f"  depth      EPE {stats['depth_epe_m']:.2f} m, density {100 * stats['depth_density']:.1f} %")
    lines.append(f"  full-occlusion gaps: {stats['full_occlusion_gaps']} (lengths {stats['gap_lengths']})")
    if "seconds" in stats:
        n = stats["frames"]
        lines.append(f"  written in {stats['seconds']:.1f} s ({stats['seconds'] / n:.2f} s/frame, {stats['cpu_seconds'] / n:.2f} s of CPU), "
                     f"{stats['bytes'] / 1e6:.1f} MB ({stats['bytes'] / 1e6 / n:.2f} MB/frame)")
    return lines
