"""AB3DMOT (Weng et al., IROS 2020), the standard tracker for PointRCNN's boxes, as a peer.

Runs ``pure-ab-3d-mot`` (PyPI, in the ``[peers]`` extra: AB3DMOT's core, the same
results as its original code without its ego-motion correction) on the PointRCNN
files of a KITTI folder with AB3DMOT's published KITTI settings per class
(`SETTINGS`: association, 3D GIoU threshold, ``min_hits``, ``max_age``).  Its
ego-motion correction is given back here as the original does it, by tracking in
a world frame: each frame's boxes are moved by the camera pose before ``track``
and back after (``ego=True``).  Its post-hoc filter (``trk_conf_threshold.py``)
drops the tracks whose mean PointRCNN logit is under the class's threshold
(``thresholds=True``).

`run_sequence` returns, per frame, the reported entries with the PointRCNN line
they came from (``None`` where AB3DMOT reports its prediction of an object it
did not detect in that frame); `result_labels` writes them as KITTI tracking
results, and the MOTS peer (``peers.py``) takes each detected entry's mask.

    python experiments/ab3dmot.py --kitti-root DIR --out DIR [--ego] [--thresholds]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: AB3DMOT's published KITTI settings for PointRCNN (its AB3DMOT_libs/model.py and scripts/post_processing/
#: trk_conf_threshold.py): association, affinity threshold (3D GIoU), min_hits, max_age, mean-logit threshold
SETTINGS = {"Car": ("hungarian", -0.2, 3, 2, 3.240738), "Pedestrian": ("greedy", -0.4, 1, 4, 2.683133)}


@dataclass
class Entry:
    frame: int
    track_id: int
    box3d: np.ndarray  # h, w, l, x, y, z, rotation_y (KITTI's reference frame)
    detection: int | None  # index of the PointRCNN line of this frame it was matched to; None: a prediction
    box: tuple  # the 2D box of its detection (the last one matched, for a prediction)
    alpha: float
    score: float  # PointRCNN logit of its detection


def _yaw(T: np.ndarray) -> float:
    """The camera's rotation about the vertical axis in the world frame (the y axis points down)."""
    return float(np.arctan2(T[0, 2], T[2, 2]))


def run_sequence(kitti_root: Path, seq: str, cls: str, ego: bool, thresholds: bool) -> tuple[list[Entry], float, int]:
    """AB3DMOT on one sequence and class: its entries, the seconds of its ``track`` calls and the frames."""
    from pure_ab_3d_mot.matching import MatchingAlgorithm
    from pure_ab_3d_mot.tracker import Ab3DMot

    from motsfusion_jax.host.formats.kitti import read_pointrcnn, read_poses

    poses = read_poses(kitti_root / "poses" / f"{seq}.txt")
    by_frame: dict[int, list] = {}
    for d in read_pointrcnn(kitti_root / "detections" / "pointrcnn" / cls / f"{seq}.txt", num_frames=len(poses)):
        by_frame.setdefault(d.frame, []).append(d)
    association, affinity, min_hits, max_age, logit = SETTINGS[cls]
    tracker = Ab3DMot()
    tracker.algorithm = MatchingAlgorithm.HUNGARIAN if association == "hungarian" else MatchingAlgorithm.GREEDY
    tracker.threshold, tracker.min_hits, tracker.max_age = affinity, min_hits, max_age
    entries, seconds = [], 0.0
    for t, T in enumerate(poses):
        found = by_frame.get(t, [])
        boxes = np.array([[*d.dimensions, *d.location, d.rotation_y] for d in found], float).reshape(-1, 7)
        if ego and len(boxes):
            boxes[:, 3:6] = boxes[:, 3:6] @ T[:3, :3].T + T[:3, 3]
            boxes[:, 6] -= _yaw(T)
        # what AB3DMOT carries along with each track: this frame, the detection's index, its 2D box, alpha and logit
        info = np.array([[t, k, *d.box, d.alpha, d.score] for k, d in enumerate(found)], float).reshape(-1, 8)
        start = time.perf_counter()
        rows = tracker.track({"dets": boxes, "info": info})[0]
        seconds += time.perf_counter() - start
        for row in rows:
            box3d = np.array(row[:7], float)
            if ego:
                inverse = np.linalg.inv(T)
                box3d[3:6] = inverse[:3, :3] @ box3d[3:6] + inverse[:3, 3]
                box3d[6] += _yaw(T)
            box3d[6] = (box3d[6] + np.pi) % (2 * np.pi) - np.pi
            frame, k = int(row[8]), int(row[9])
            entries.append(Entry(t, int(row[7]), box3d, k if frame == t else None, tuple(row[10:14]), float(row[14]), float(row[15])))
    if thresholds:
        logits: dict[int, list] = {}
        for e in entries:
            logits.setdefault(e.track_id, []).append(e.score)
        keep = {tid for tid, v in logits.items() if np.mean(v) >= logit}
        entries = [e for e in entries if e.track_id in keep]
    return entries, seconds, len(poses)


def result_labels(entries_by_class: dict[str, list[Entry]]):
    """KITTI tracking result labels of both classes (ids kept apart by class)."""
    from motsfusion_jax.host.formats.kitti import TrackingLabel

    out = []
    for k, (cls, entries) in enumerate(sorted(entries_by_class.items())):
        for e in entries:
            h, w, l, x, y, z, ry = (float(v) for v in e.box3d)
            out.append(TrackingLabel(e.frame, e.track_id + 100_000 * k, cls, 0.0, 0, e.alpha, tuple(float(v) for v in e.box),
                                     (h, w, l), (x, y, z), ry, float(1.0 / (1.0 + np.exp(-e.score)))))
    return out


def track_folder(kitti_root: Path, seqs: list[str], out: Path, ego: bool, thresholds: bool) -> dict[str, dict]:
    """AB3DMOT on every sequence, KITTI tracking results in ``out/SEQ.txt``; per sequence its frames and seconds."""
    from motsfusion_jax.host.formats.kitti import write_tracking_labels

    timings = {}
    for seq in seqs:
        found, seconds, frames = {}, 0.0, 0
        for cls in SETTINGS:
            found[cls], s, frames = run_sequence(kitti_root, seq, cls, ego, thresholds)
            seconds += s
        write_tracking_labels(out / f"{seq}.txt", result_labels(found))
        timings[seq] = {"frames": frames, "seconds": seconds}
    return timings


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti-root", type=Path, required=True)
    p.add_argument("--seqs", default="0000,0001,0003,0004,0005,0009,0011,0012,0015,0017,0019,0020")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--ego", action="store_true", help="track in the world frame (AB3DMOT's ego-motion correction)")
    p.add_argument("--thresholds", action="store_true", help="drop tracks under the published mean-logit thresholds")
    args = p.parse_args(argv)
    timings = track_folder(args.kitti_root, args.seqs.split(","), args.out, args.ego, args.thresholds)
    frames = sum(t["frames"] for t in timings.values())
    print(f"{1e3 * sum(t['seconds'] for t in timings.values()) / frames:.1f} ms/frame in AB3DMOT's track calls, both classes; "
          f"results in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
