"""PC3T (hailanyi/3D-Multi-Object-Tracker), the strongest open tracker for PointRCNN's 3D boxes, as a peer.

A re-implementation of "3D Multi-Object Tracking in Point Clouds Based on
Prediction Confidence-Guided Data Association" (Wu et al., T-ITS 2021): a
constant-acceleration Kalman filter per object, association guided by each
track's prediction confidence, and a track-level rescoring whose window is its
latency (online 0 s, near-online 2 s, global: the whole sequence).  Its code is
Apache-2.0, pure NumPy, and is run here from a checkout given by ``--pc3t-code``
(never copied into this repository):

    git clone https://github.com/hailanyi/3D-Multi-Object-Tracker PC3T   # its config/ and tracker/
    pip install pyyaml                                                   # its configurations are YAML

It tracks in the LiDAR frame of KITTI's velodyne, so each frame's PointRCNN boxes
(KITTI's rectified camera frame, the same files `box_only.py` reads) are moved
there by the calibration (``R_rect Tr_velo_cam``) and its pose is the camera's
ORB-SLAM3 pose expressed in frame 0's LiDAR frame (z up, as its registration
of headings needs).  Every frame is fed: PC3T's own KITTI loader stops one frame
short of the sequence (``len(velodyne) - 1``).  Its results are written back as
its ``kitti_3DMOT.save_one_seq`` writes them (back through the pose and the
calibration, the 2D box projected with P2, the track's score), as KITTI tracking
results, one class at a time with its shipped PointRCNN settings
(``config/{online,near_online,global}/point_rcnn_mot.yaml``; it ships none for
pedestrians, so they run with those too).

As an experiment (``main``), like every peer: PC3T runs on the twelve KITTI training
sequences in its three modes with its shipped settings, and over a grid of its two
score thresholds (`INIT_SCORES`: the detection logit that starts a track; `POST_SCORES`:
the track score a reported entry needs, around the shipped one), chosen per class on
three folds (`common.FOLDS`, HOTA + MOTA on the other nine sequences) and scored on the
fourth, as `box_only.py` chooses this project's box settings; TrackEval's Kitti2DBox and
AB3DMOT's 3D MOT metrics (`evaluation.mot3d`) score it, and this project's held-out
figures from `results/box_only.json` stand beside it, pooled and per sequence.

    python experiments/pc3t.py --kitti-root DIR --pc3t-code DIR [--work DIR] [--update-results]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

MODES = ("online", "near_online", "global")
CLASSES = ("Car", "Pedestrian")


def load_settings(code: Path, mode: str, **changes) -> SimpleNamespace:
    """PC3T's shipped PointRCNN settings of ``mode`` (its YAML file), with ``changes``."""
    import yaml

    path = code / "config" / mode / "point_rcnn_mot.yaml"
    settings = yaml.safe_load(path.read_text())
    unknown = set(changes) - set(settings)
    if unknown:
        raise KeyError(f"{path} has no setting {sorted(unknown)}")
    return SimpleNamespace(**{**settings, **changes})


def _tracker_modules(code: Path):
    """PC3T's ``tracker`` package (its Kalman filter, association and rescoring), imported from the checkout."""
    if str(code) not in sys.path:
        sys.path.insert(0, str(code))
    if not hasattr(np, "mat"):  # NumPy 2 removed np.mat, which PC3T's code calls; it was np.asmatrix under another name
        np.mat = np.asmatrix
    from tracker import box_op
    from tracker.tracker import Tracker3D

    return Tracker3D, box_op


def velodyne_to_camera(calib) -> np.ndarray:
    """KITTI's 4x4 ``R_rect Tr_velo_cam``: LiDAR points to the rectified reference camera (where the boxes are)."""
    R, V = np.eye(4), np.eye(4)
    R[:3, :3] = calib.extra["R_rect"].reshape(3, 3)
    V[:3, :4] = calib.extra["Tr_velo_cam"].reshape(3, 4)
    return R @ V


def run_sequence(code: Path, kitti_root: Path, seq: str, cls: str, settings: SimpleNamespace) -> tuple[list, float, int]:
    """PC3T on one sequence and class: its KITTI tracking result labels, the seconds of its tracking and
    rescoring calls, and the frames."""
    from motsfusion_jax.host.formats.kitti import TrackingLabel, read_calibration, read_pointrcnn, read_poses

    Tracker3D, box_op = _tracker_modules(code)
    calib = read_calibration(kitti_root / "calib" / f"{seq}.txt")
    poses = read_poses(kitti_root / "poses" / f"{seq}.txt")
    V2C = velodyne_to_camera(calib)
    C2V = np.linalg.inv(V2C)
    class_id = {"Car": 2, "Pedestrian": 1}[cls]
    by_frame: dict[int, list] = {}
    for d in read_pointrcnn(kitti_root / "detections" / "pointrcnn" / cls / f"{seq}.txt", num_frames=len(poses)):
        if d.class_id == class_id:
            by_frame.setdefault(d.frame, []).append(d)
    config = SimpleNamespace(**{**vars(settings), "tracking_type": cls})
    tracker = Tracker3D(box_type="Kitti", tracking_features=False, config=config)
    lidar_poses = [C2V @ T @ V2C for T in poses]  # frame t's LiDAR to frame 0's: z up
    seconds = 0.0
    for t, pose in enumerate(lidar_poses):
        found = [d for d in by_frame.get(t, []) if d.score > config.input_score]
        boxes = np.array([(*d.dimensions, *d.location, d.rotation_y) for d in found], np.float64).reshape(-1, 7)
        boxes[:, 3:6] = boxes[:, 3:6] @ C2V[:3, :3].T + C2V[:3, 3]
        scores = np.array([d.score for d in found], np.float64)
        start = time.perf_counter()
        tracker.tracking(boxes, features=None, scores=scores, pose=pose, timestamp=t)
        seconds += time.perf_counter() - start
    start = time.perf_counter()
    tracks = tracker.post_processing(config)
    seconds += time.perf_counter() - start
    labels = []
    for track_id, track in tracks.items():
        for t, ob in track.trajectory.items():
            if ob.updated_state is None or ob.score < config.post_score:
                continue
            state = np.asarray(ob.updated_state, np.float64).reshape(-1)
            box = np.concatenate([state[0:3], state[9:13]])[None, :]
            box = box_op.register_bbs(box, np.linalg.inv(lidar_poses[t]))
            box[:, 6] = -box[:, 6] - np.pi / 2
            box[:, 2] -= box[:, 5] / 2
            box[:, 0:3] = box[:, 0:3] @ V2C[:3, :3].T + V2C[:3, 3]
            box = box[0]
            x1, y1, x2, y2 = (float(v) for v in np.asarray(box_op.bb3d_2_bb2d(box, calib.P2))[0])
            ry = float((box[6] + np.pi) % (2 * np.pi) - np.pi)
            labels.append(TrackingLabel(int(t), int(track_id), cls, -1.0, -1, -10.0, (x1, y1, x2, y2),
                                        (float(box[5]), float(box[4]), float(box[3])), tuple(float(v) for v in box[0:3]), ry,
                                        float(ob.score)))
    return labels, seconds, len(poses)


def track_folder(code: Path, kitti_root: Path, seqs: list[str], mode: str, out: Path, **changes) -> dict[str, dict]:
    """PC3T in ``mode`` on every sequence, both classes (ids kept apart by class), KITTI tracking results in
    ``out/SEQ.txt``; per sequence its frames and seconds."""
    from motsfusion_jax.host.formats.kitti import write_tracking_labels

    settings = load_settings(code, mode, **changes)
    timings = {}
    for seq in seqs:
        labels, seconds, frames = [], 0.0, 0
        for k, cls in enumerate(CLASSES):
            found, s, frames = run_sequence(code, kitti_root, seq, cls, settings)
            labels += [lab.__class__(**{**lab.__dict__, "track_id": lab.track_id + 100_000 * k}) for lab in found]
            seconds += s
        labels.sort(key=lambda lab: (lab.frame, lab.track_id))
        write_tracking_labels(out / f"{seq}.txt", labels)
        timings[seq] = {"frames": frames, "seconds": seconds}
    return timings


#: the grid chosen on folds: the detection logit that starts a track (PC3T's init_score), and the track score a
#: reported entry needs (its post_score) as offsets from the shipped one of each mode
INIT_SCORES = (0.0, 2.0, 4.0)
POST_OFFSETS = (-1.0, 0.0, 1.0)
COLUMNS = ("HOTA", "DetA", "AssA", "MOTA", "IDS", "IDS*", "FP", "FN")
COLUMNS_3D = ("sAMOTA", "AMOTA", "MOTA", "IDS", "FP", "FN")
OUR_MODES = {"full": "full (the default)", "nofill": "no fill", "online": "online"}
SMALL = 100  # a sequence with fewer ground-truth boxes of a class is not flagged (one object, a few frames)


def _grid_one(code: str, kitti_root: str, seq: str, out: str) -> str:
    """PC3T in every mode and at every `INIT_SCORES` on one sequence, nothing filtered by score; its results at
    every post score of the grid written to ``out/MODE/iINIT-pPOST/SEQ.txt`` (the filter only drops entries)."""
    from motsfusion_jax.host.formats.kitti import write_tracking_labels

    for mode in MODES:
        shipped = load_settings(Path(code), mode)
        for init in INIT_SCORES:
            settings = load_settings(Path(code), mode, init_score=init, post_score=-np.inf)
            labels = []
            for k, cls in enumerate(CLASSES):
                found, _, _ = run_sequence(Path(code), Path(kitti_root), seq, cls, settings)
                labels += [lab.__class__(**{**lab.__dict__, "track_id": lab.track_id + 100_000 * k}) for lab in found]
            labels.sort(key=lambda lab: (lab.frame, lab.track_id))
            for post in POST_OFFSETS:
                kept = [lab for lab in labels if lab.score >= shipped.post_score + post]
                write_tracking_labels(Path(out) / mode / setting_name(init, post) / f"{seq}.txt", kept)
    return seq


def setting_name(init: float, post: float) -> str:
    return f"i{init:g}-p{post:+g}"


def _score_one(kitti_root: str, out: str, seq: str, n: int) -> tuple[str, dict]:
    """Raw per-class box metrics of every grid folder on one sequence."""
    from motsfusion_jax.evaluation.mot import box_sequence_metrics, load_box_sequences

    raw = {}
    for mode in MODES:
        for init in INIT_SCORES:
            for post in POST_OFFSETS:
                name = setting_name(init, post)
                loaded = load_box_sequences(kitti_root, Path(out) / mode / name, {seq: n})[seq]
                for cls in ("car", "pedestrian"):
                    raw[(mode, name, cls)] = box_sequence_metrics(loaded, cls)
    return seq, raw


def main(argv=None) -> int:
    import json
    import shutil

    import common
    from tqdm import tqdm

    from motsfusion_jax.evaluation.mot import combined_boxes
    from motsfusion_jax.evaluation.mot3d import evaluate_boxes_3d
    from motsfusion_jax.host.workers import worker_pool

    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--pc3t-code", type=Path, required=True, help="a checkout of hailanyi/3D-Multi-Object-Tracker")
    args = p.parse_args(argv)
    if not (args.pc3t_code / "tracker" / "tracker.py").is_file():
        sys.exit(f"--pc3t-code {args.pc3t_code}: no tracker/tracker.py there (git clone https://github.com/hailanyi/3D-Multi-Object-Tracker)")
    seqs = args.seqs.split(",")
    if sorted(seqs) != sorted(common.TRAINING):
        sys.exit("the folds need the twelve training sequences (--seqs as default)")
    start = time.perf_counter()
    out = args.work / "results" / "pc3t"
    code, root = str(args.pc3t_code.resolve()), str(args.kitti_root.resolve())
    lengths = {s: len((args.kitti_root / "poses" / f"{s}.txt").read_text().splitlines()) for s in seqs}
    names = [setting_name(i, q) for i in INIT_SCORES for q in POST_OFFSETS]
    done = {s for s in seqs if all((out / m / n / f"{s}.txt").is_file() for m in MODES for n in names)} if args.resume else set()
    with worker_pool(args.workers) as pool:
        for job in tqdm([pool.submit(_grid_one, code, root, s, str(out)) for s in seqs if s not in done], desc="PC3T", unit="seq"):
            job.result()
        grid = dict(tqdm((j.result() for j in [pool.submit(_score_one, root, str(out), s, lengths[s]) for s in seqs]),
                         total=len(seqs), desc="scoring", unit="seq"))
    ours = json.loads((common.RESULTS / "box_only.json").read_text())
    report = {"folds": [list(f) for f in common.FOLDS], "grid": {"init_score": INIT_SCORES, "post_offsets": POST_OFFSETS},
              "shipped": {}, "held_out": {}, "chosen": {}, "per_sequence": {}, "three_d": {}}
    rows, rows_3d, seq_rows = [], [], []
    for cls, kitti_cls in (("car", "Car"), ("pedestrian", "Pedestrian")):
        for mode in MODES:
            shipped_init = load_settings(args.pc3t_code, mode).init_score
            ship = setting_name(shipped_init, 0.0)
            m = combined_boxes({s: grid[s][(mode, ship, cls)] for s in seqs})
            report["shipped"].setdefault(cls, {})[mode] = m
            rows.append([cls, f"PC3T {mode}, shipped settings"] + [m[c] for c in COLUMNS])
            picks = []
            for fold in common.FOLDS:
                train = [s for s in seqs if s not in fold]

                def objective(name):
                    r = combined_boxes({s: grid[s][(mode, name, cls)] for s in train})
                    return r["HOTA"] + r["MOTA"]
                picks.append(max(names, key=objective))
            report["chosen"].setdefault(cls, {})[mode] = picks
            keys = {s: (mode, pick, cls) for fold, pick in zip(common.FOLDS, picks) for s in fold}
            m = combined_boxes({s: grid[s][keys[s]] for s in seqs})
            report["held_out"].setdefault(cls, {})[mode] = m
            report["per_sequence"].setdefault(cls, {})[mode] = {s: combined_boxes({s: grid[s][keys[s]]}) for s in seqs}
            rows.append([cls, f"PC3T {mode}, chosen on the other folds"] + [m[c] for c in COLUMNS])
            held = out / "held-out" / cls / mode  # each sequence's file from its fold's choice
            held.mkdir(parents=True, exist_ok=True)
            for s in seqs:
                shutil.copyfile(out / mode / keys[s][1] / f"{s}.txt", held / f"{s}.txt")
            for label, folder in ((f"PC3T {mode}, shipped settings", out / mode / ship), (f"PC3T {mode}, chosen on the other folds", held)):
                three = evaluate_boxes_3d(args.kitti_root, folder, sequences=seqs, classes=(kitti_cls,))["per_class"][cls]
                report["three_d"].setdefault(cls, {})[label] = three
                rows_3d += [[cls, label, iou] + [v[c] for c in COLUMNS_3D] for iou, v in three.items()]
        for mode, label in OUR_MODES.items():
            m = ours["held_out"][cls][mode]
            rows.append([cls, f"**this project, {label}, held out**"] + [m[c] for c in COLUMNS])
            for iou, v in ours.get("held_out_3d", {}).get(cls, {}).get(mode, {}).items():
                rows_3d.append([cls, f"**this project, {label}, held out**", iou] + [v[c] for c in COLUMNS_3D])
        best = max(MODES, key=lambda mode: report["held_out"][cls][mode]["HOTA"])
        report["best"] = {**report.get("best", {}), cls: best}
        for s in seqs:
            mine, peer = ours["per_sequence"][cls][s], report["per_sequence"][cls][best][s]
            truth = mine["TP"] + mine["FN"]
            if truth == 0:
                continue  # no ground truth of the class: no score to compare
            below = truth >= SMALL and mine["HOTA"] < peer["HOTA"] - 3
            if below:
                report.setdefault("below", []).append({"class": cls, "sequence": s, "HOTA": mine["HOTA"], "peer": peer["HOTA"]})
            seq_rows.append([cls, s, truth, mine["HOTA"], peer["HOTA"], mine["HOTA"] - peer["HOTA"], mine["MOTA"], peer["MOTA"],
                             "**more than 3 below**" if below else ""])
    report["seconds"] = time.perf_counter() - start
    fmt = lambda v: f"{v:.2f}" if isinstance(v, float) else str(v)
    notes = [f"The twelve KITTI training sequences of `{args.kitti_root}` (PointRCNN's 3D boxes, ORB-SLAM3 poses), scored on "
             "KITTI's labels with TrackEval's Kitti2DBox; PC3T run from its checkout (module docstring), each class on its own, "
             "every frame fed. Chosen on folds: PC3T's init_score and post_score (`INIT_SCORES`, `POST_OFFSETS` around the "
             f"shipped one), HOTA + MOTA on the other nine sequences; folds {', '.join('/'.join(f) for f in common.FOLDS)}. "
             "This project's rows are `box_only.py`'s held-out figures (results/box_only.md).",
             f"Command: `{common.command_line()}` ({report['seconds']:.0f} s)."]
    extra = ["", "## 3D MOT: AB3DMOT's metrics (`eval --boxes --3d`), pooled over the twelve", "",
             "| class | tracker | 3D IoU | " + " | ".join(COLUMNS_3D) + " |", "|" + "---|" * (3 + len(COLUMNS_3D))]
    extra += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows_3d]
    extra += ["", "## Per sequence: this project's default mode (full) held out against PC3T's best mode held out", "",
              "| class | sequence | ground-truth boxes | HOTA | PC3T HOTA | difference | MOTA | PC3T MOTA | |", "|" + "---|" * 9]
    extra += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in seq_rows]
    below = report.get("below", [])
    extra += ["", f"Sequences with at least {SMALL} ground-truth boxes of a class where this project is more than 3 HOTA below "
              f"PC3T's best mode: {len(below)}" + "".join(f"; {b['class']} {b['sequence']}: {b['HOTA']:.2f} against {b['peer']:.2f}"
                                                         for b in below) + "."]
    extra += ["", "## Settings chosen per fold (init_score, post_score offset)", "", "| class | mode | " +
              " | ".join(f"without fold {k}" for k in range(len(common.FOLDS))) + " |", "|" + "---|" * (2 + len(common.FOLDS))]
    extra += [f"| {cls} | {mode} | " + " | ".join(picks) + " |" for cls, by in report["chosen"].items() for mode, picks in by.items()]
    args.out.mkdir(parents=True, exist_ok=True)
    common.write_table(args.out / "pc3t.md", "PC3T on PointRCNN's boxes: shipped and held out, against this project",
                       ["class", "tracker", *COLUMNS], rows, notes, extra)
    common.save_json(args.out / "pc3t.json", report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
