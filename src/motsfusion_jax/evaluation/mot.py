"""KITTI MOT (bounding boxes) evaluation: CLEAR MOT with both ID-switch definitions, and HOTA.

Ground truth: KITTI tracking labels (``label_02/SEQ.txt``); results: KITTI
tracking result files (18 columns).  Preprocessing follows TrackEval's
``kitti_2d_box`` (KITTI's devkit rules): vans are distractors for cars and
sitting persons for pedestrians, ground truth more occluded than level 2 or
truncated at all only absorbs matches, unmatched results under 25 px high or
more than half inside a DontCare region are dropped; box IoU >= 0.5 matches.

Two ID-switch counts, as the paper reports (Table III):

* ``IDS*`` (MOTChallenge, TrackEval's IDSW): a ground-truth object matched to
  a different result id than the last time it was matched, however long ago;
* ``IDS`` (KITTI's devkit): only when it was also matched in the previous frame,
  so a switch across a gap (an occlusion) is not counted.

``MOTA`` uses KITTI's IDS, ``MOTA*`` the MOTChallenge one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..host.errors import FormatError
from ..host.formats.kitti import TrackingLabel, read_tracking_labels, write_tracking_labels
from ..host.sequence import Tracks
from .mots import CLASS_NAMES, check_results_present, relabelled, sequence_lengths

_EPS = np.finfo("float").eps
KITTI_CLASS_IDS = {"car": 1, "van": 2, "truck": 3, "pedestrian": 4, "person": 5, "person_sitting": 5, "cyclist": 6, "tram": 7, "misc": 8}
DISTRACTORS = {"car": [2], "pedestrian": [5]}
MAX_OCCLUSION, MAX_TRUNCATION, MIN_HEIGHT = 2, 0, 25
REPORTED_BOXES = ("HOTA", "DetA", "AssA", "MOTA", "MOTA*", "MOTP", "IDS", "IDS*", "TP", "FP", "FN")


def box_iou(a: np.ndarray, b: np.ndarray, ioa: bool = False) -> np.ndarray:
    """IoU (or intersection over the area of ``a``) of x1y1x2y2 boxes, ``(len(a), len(b))``."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=-1)
    if ioa:
        return inter / np.maximum(area_a[:, None], _EPS)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=-1)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, _EPS)


def write_tracking_results(path: str | Path, tracks: Tracks) -> None:
    """A tracker's boxes as a KITTI tracking result file (18 columns, unknown 3D fields)."""
    kinds = {1: "Car", 2: "Pedestrian"}
    write_tracking_labels(path, [
        TrackingLabel(r.frame, r.track_id, kinds[r.class_id], -1.0, -1, -10.0, r.box, (-1.0, -1.0, -1.0), (-1000.0, -1000.0, -1000.0), -10.0, r.score)
        for r in tracks.records
    ])


def _frames(labels, num_frames):
    out = [[] for _ in range(num_frames)]
    for lab in labels:
        out[lab.frame].append(lab)
    return out


def preprocess_boxes(gt_frames, tr_frames, cls: str) -> dict:
    """TrackEval's data dict for one class (the kitti_2d_box preprocessing)."""
    cls_id = KITTI_CLASS_IDS[cls]
    keep_classes = [cls_id] + DISTRACTORS[cls]
    n = len(gt_frames)
    data = {k: [None] * n for k in ("gt_ids", "tracker_ids", "similarity_scores")}
    for t in range(n):
        gts = [g for g in gt_frames[t] if g.track_id >= 0 and KITTI_CLASS_IDS.get(g.type.lower()) in keep_classes]
        dontcare = np.array([g.box for g in gt_frames[t] if g.type == "DontCare"], float).reshape(-1, 4)
        trs = [r for r in tr_frames[t] if KITTI_CLASS_IDS.get(r.type.lower()) == cls_id]
        gt_ids = np.array([g.track_id for g in gts], int)
        gt_cls = np.array([KITTI_CLASS_IDS[g.type.lower()] for g in gts], int)
        gt_occ = np.array([g.occluded for g in gts], float)
        # TrackEval (like the labels' integer convention) reads truncation as an integer
        gt_trunc = np.array([g.truncated for g in gts], float).astype(int)
        gt_boxes = np.array([g.box for g in gts], float).reshape(-1, 4)
        tr_ids = np.array([r.track_id for r in trs], int)
        tr_boxes = np.array([r.box for r in trs], float).reshape(-1, 4)
        sim = box_iou(gt_boxes, tr_boxes)
        remove_matched = np.zeros(0, int)
        unmatched = np.arange(len(trs))
        if len(gts) and len(trs):
            scores = sim.copy()
            scores[scores < 0.5 - _EPS] = 0
            rows, cols = linear_sum_assignment(-scores)
            ok = scores[rows, cols] > 0 + _EPS
            rows, cols = rows[ok], cols[ok]
            spoiled = np.isin(gt_cls[rows], DISTRACTORS[cls]) | (gt_occ[rows] > MAX_OCCLUSION + _EPS) | (gt_trunc[rows] > MAX_TRUNCATION + _EPS)
            remove_matched = cols[spoiled]
            unmatched = np.delete(unmatched, cols)
        candidates = tr_boxes[unmatched]
        too_small = (candidates[:, 3] - candidates[:, 1]) <= MIN_HEIGHT + _EPS
        in_dontcare = np.any(box_iou(candidates, dontcare, ioa=True) > 0.5 + _EPS, axis=1) if len(dontcare) else np.zeros(len(candidates), bool)
        remove = np.concatenate([remove_matched, unmatched[too_small | in_dontcare]])
        tr_ids = np.delete(tr_ids, remove)
        sim = np.delete(sim, remove, axis=1)
        keep_gt = (gt_occ <= MAX_OCCLUSION) & (gt_trunc <= MAX_TRUNCATION) & (gt_cls == cls_id)
        data["gt_ids"][t], data["tracker_ids"][t], data["similarity_scores"][t] = gt_ids[keep_gt], tr_ids, sim[keep_gt]
    return relabelled(data)


def id_switches(data: dict, threshold: float = 0.5) -> tuple[int, int]:
    """``(KITTI IDS, MOTChallenge IDS*)`` with CLEAR's matching (previous matches kept first)."""
    num_gt = data["num_gt_ids"]
    last = np.full(num_gt, np.nan)  # last matched result id, any time ago
    previous = np.full(num_gt, np.nan)  # result id matched in the previous frame
    kitti = mot = 0
    for gt_ids, tr_ids, sim in zip(data["gt_ids"], data["tracker_ids"], data["similarity_scores"]):
        if len(gt_ids) == 0 or len(tr_ids) == 0:
            previous[:] = np.nan
            continue
        score = 1000 * (tr_ids[None, :] == previous[gt_ids[:, None]]) + sim
        score[sim < threshold - _EPS] = 0
        rows, cols = linear_sum_assignment(-score)
        ok = score[rows, cols] > 0 + _EPS
        g, r = gt_ids[rows[ok]], tr_ids[cols[ok]]
        seen_before = ~np.isnan(last[g])
        mot += int(np.sum(seen_before & (last[g] != r)))
        kitti += int(np.sum(~np.isnan(previous[g]) & (previous[g] != r)))
        last[g] = r
        previous[:] = np.nan
        previous[g] = r
    return kitti, mot


def evaluate_boxes(gt_root: str | Path, results_dir: str | Path, *, sequences: list[str] | None = None, seqmap: str | Path | None = None) -> dict:
    """KITTI MOT scores per class and overall (results at ``results_dir/SEQ.txt``)."""
    from trackeval.metrics import CLEAR, HOTA

    gt_root, results_dir = Path(gt_root), Path(results_dir)
    if sequences is None and seqmap is None:
        sequences = sorted(p.stem for p in (gt_root / "label_02").glob("*.txt"))
    lengths = sequence_lengths(gt_root, sequences, Path(seqmap) if seqmap else None)
    check_results_present(results_dir, lengths)
    hota, clear = HOTA(), CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False})
    per_class, combined, kitti_ids = {}, {}, {}
    for cls in CLASS_NAMES.values():
        seq_hota, seq_clear, ids = {}, {}, [0, 0]
        for name, n in lengths.items():
            gt = _frames(read_tracking_labels(gt_root / "label_02" / f"{name}.txt", num_frames=n), n)
            res_file = results_dir / f"{name}.txt"
            if not res_file.is_file():
                raise FormatError(res_file, "missing: no results for this sequence")
            tr = _frames(read_tracking_labels(res_file, results=True, num_frames=n), n)
            data = preprocess_boxes(gt, tr, cls)
            seq_hota[name], seq_clear[name] = hota.eval_sequence(data), clear.eval_sequence(data)
            k, m = id_switches(data)
            ids[0] += k
            ids[1] += m
        h, c = hota.combine_sequences(seq_hota), clear.combine_sequences(seq_clear)
        combined[cls], kitti_ids[cls] = (h, c), ids[0]
        per_class[cls] = _box_numbers(h, c, ids[0])
    # both classes pooled, detection-averaged as TrackEval's cls_comb_det_av (and the MOTS overall row)
    h = hota.combine_classes_det_averaged({cls: hc[0] for cls, hc in combined.items()})
    c = clear.combine_classes_det_averaged({cls: hc[1] for cls, hc in combined.items()})
    overall = _box_numbers(h, c, sum(kitti_ids.values()))
    return {"sequences": lengths, "per_class": per_class, "overall": overall}


def _box_numbers(h: dict, c: dict, kitti_ids: int) -> dict:
    gt_count = max(1, c["CLR_TP"] + c["CLR_FN"])
    return {
        "HOTA": float(100 * np.mean(h["HOTA"])), "DetA": float(100 * np.mean(h["DetA"])), "AssA": float(100 * np.mean(h["AssA"])),
        "MOTA": float(100 * (1 - (c["CLR_FN"] + c["CLR_FP"] + kitti_ids) / gt_count)), "MOTA*": float(100 * c["MOTA"]),
        "MOTP": float(100 * c["MOTP"]), "IDS": int(kitti_ids), "IDS*": int(c["IDSW"]),
        "TP": int(c["CLR_TP"]), "FP": int(c["CLR_FP"]), "FN": int(c["CLR_FN"]),
    }
