"""KITTI MOTS evaluation: our readers and TrackEval's metric classes.

The preprocessing follows TrackEval's ``kitti_mots`` dataset exactly (and a
test checks our numbers against its own evaluator on the same files): per
class, ground truth and results are matched by Hungarian assignment on mask
IoU >= 0.5; unmatched results lying more than 50 % inside the ground truth's
ignore region are removed; ids are relabelled contiguously.  The metrics are
TrackEval's: CLEAR (with masks: MOTSA = MOTA, sMOTSA = sMOTA, MOTSP = MOTP),
HOTA and Identity.
"""

from __future__ import annotations

import functools
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils
from scipy.optimize import linear_sum_assignment

from ..host.errors import FormatError
from ..host.formats.kitti import read_poses, read_seqmap
from ..host.formats.mots import IGNORE_CLASS, MotsRecord, read_mots_txt

CLASS_NAMES = {1: "car", 2: "pedestrian"}
_EPS = np.finfo("float").eps
#: The numbers reported per class (percentages 0-100, counts as integers).
REPORTED = ("HOTA", "DetA", "AssA", "LocA", "sMOTSA", "MOTSA", "MOTSP", "IDF1", "TP", "FP", "FN", "IDS")


@dataclass
class _Frame:
    gt_ids: np.ndarray
    gt_classes: np.ndarray
    gt_masks: list[dict]
    ignore: dict
    tr_ids: np.ndarray
    tr_classes: np.ndarray
    tr_masks: list[dict]
    similarity: np.ndarray  # (gt, tracker) mask IoU


def _group(records: list[MotsRecord], num_frames: int) -> list[list[MotsRecord]]:
    frames = [[] for _ in range(num_frames)]
    for r in records:
        frames[r.frame].append(r)
    return frames


def check_results_present(results_dir: Path, names) -> None:
    """FormatError naming every sequence whose result file is missing (not just the first)."""
    names = list(names)
    missing = [f"{name}.txt" for name in names if not (Path(results_dir) / f"{name}.txt").is_file()]
    if missing:
        raise FormatError(results_dir, f"missing: no result file for {len(missing)} of {len(names)} sequence(s): "
                                       + ", ".join(missing))


def load_sequence(gt_file: Path, results_file: Path, num_frames: int) -> list[_Frame]:
    """Ground truth and results of one sequence, frame by frame, with mask IoUs.

    Result masks must have the ground truth's image size (FormatError naming the line otherwise)."""
    gt_records = read_mots_txt(gt_file, ground_truth=True, num_frames=num_frames)
    gt = _group(gt_records, num_frames)
    if not results_file.is_file():
        raise FormatError(results_file, "missing: no results for this sequence")
    image_size = (gt_records[0].height, gt_records[0].width) if gt_records else None
    # MOTS results must not overlap (TrackEval refuses them too)
    results = _group(read_mots_txt(results_file, ground_truth=False, num_frames=num_frames, check_overlap=True,
                                   image_size=image_size), num_frames)
    frames = []
    for g, r in zip(gt, results):
        objects = [x for x in g if x.class_id != IGNORE_CLASS]
        ignore = [x.rle_object() for x in g if x.class_id == IGNORE_CLASS]
        gt_masks = [x.rle_object() for x in objects]
        tr_masks = [x.rle_object() for x in r]
        if gt_masks and tr_masks:
            similarity = np.asarray(mask_utils.iou(gt_masks, tr_masks, [False] * len(tr_masks)), float)
        else:
            similarity = np.zeros((len(gt_masks), len(tr_masks)))
        frames.append(_Frame(
            np.array([x.obj_id for x in objects], int), np.array([x.class_id for x in objects], int), gt_masks,
            mask_utils.merge(ignore, intersect=False), np.array([x.obj_id for x in r], int),
            np.array([x.class_id for x in r], int), tr_masks, similarity,
        ))
    return frames


def preprocess(frames: list[_Frame], class_id: int) -> dict:
    """TrackEval's data dict for one class (the kitti_mots preprocessing)."""
    n = len(frames)
    data = {key: [None] * n for key in ("gt_ids", "tracker_ids", "similarity_scores")}
    for t, f in enumerate(frames):
        gmask, tmask = f.gt_classes == class_id, f.tr_classes == class_id
        gt_ids, tr_ids = f.gt_ids[gmask], f.tr_ids[tmask]
        tr_masks = [m for m, keep in zip(f.tr_masks, tmask) if keep]
        sim = f.similarity[gmask][:, tmask]
        unmatched = np.arange(len(tr_ids))
        if len(gt_ids) and len(tr_ids):
            scores = sim.copy()
            scores[scores < 0.5 - _EPS] = -10000
            rows, cols = linear_sum_assignment(-scores)
            cols = cols[scores[rows, cols] > 0 + _EPS]
            unmatched = np.delete(unmatched, cols)
        candidates = [tr_masks[i] for i in unmatched]
        if candidates:
            ioa = np.asarray(mask_utils.iou(candidates, [f.ignore], [True]), float)
            remove = unmatched[np.any(ioa > 0.5 + _EPS, axis=1)]
        else:
            remove = np.zeros(0, int)
        tr_ids = np.delete(tr_ids, remove)
        sim = np.delete(sim, remove, axis=1)
        data["gt_ids"][t], data["tracker_ids"][t], data["similarity_scores"][t] = gt_ids, tr_ids, sim
    return relabelled(data)


def relabelled(data: dict) -> dict:
    """Finish a TrackEval data dict: ids relabelled 0..n-1 and the overview counts."""
    gt_map = {k: i for i, k in enumerate(sorted({int(k) for ids in data["gt_ids"] for k in ids}))}
    tr_map = {k: i for i, k in enumerate(sorted({int(k) for ids in data["tracker_ids"] for k in ids}))}
    data["gt_ids"] = [np.array([gt_map[int(k)] for k in ids], int) for ids in data["gt_ids"]]
    data["tracker_ids"] = [np.array([tr_map[int(k)] for k in ids], int) for ids in data["tracker_ids"]]
    data.update(
        num_timesteps=len(data["gt_ids"]), num_gt_ids=len(gt_map), num_tracker_ids=len(tr_map),
        num_gt_dets=sum(len(ids) for ids in data["gt_ids"]), num_tracker_dets=sum(len(ids) for ids in data["tracker_ids"]),
    )
    return data


@functools.lru_cache(maxsize=1)
def _metrics():
    from trackeval.metrics import CLEAR, HOTA, Identity

    return {"HOTA": HOTA(), "CLEAR": CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False}), "Identity": Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False})}


def _report(res: dict) -> dict:
    hota, clear, ident = res["HOTA"], res["CLEAR"], res["Identity"]
    pct = lambda v: float(100.0 * np.mean(v))
    return {
        "HOTA": pct(hota["HOTA"]), "DetA": pct(hota["DetA"]), "AssA": pct(hota["AssA"]), "LocA": pct(hota["LocA"]),
        "sMOTSA": pct(clear["sMOTA"]), "MOTSA": pct(clear["MOTA"]), "MOTSP": pct(clear["MOTP"]), "IDF1": pct(ident["IDF1"]),
        "TP": int(clear["CLR_TP"]), "FP": int(clear["CLR_FP"]), "FN": int(clear["CLR_FN"]), "IDS": int(clear["IDSW"]),
    }


def sequence_lengths(gt_root: Path, names: list[str] | None, seqmap: Path | None) -> dict[str, int]:
    """Sequences to score and their frame counts: from the seqmap, else poses, else the ground truth."""
    if seqmap is not None:
        return {e.name: e.num_frames for e in read_seqmap(seqmap)}
    if names is None:
        names = sorted(p.stem for p in (gt_root / "instances_txt").glob("*.txt"))
    out = {}
    for name in names:
        poses = gt_root / "poses" / f"{name}.txt"
        if poses.is_file():
            out[name] = len(read_poses(poses))
        else:
            frames = [r.frame for r in read_mots_txt(gt_root / "instances_txt" / f"{name}.txt", ground_truth=True)]
            out[name] = max(frames, default=-1) + 1
    return out


def selected(frames: list[_Frame], keep: list[np.ndarray]) -> list[_Frame]:
    """The frames with only the result entries ``keep[t]`` marks (a bool per entry of frame ``t``).

    The ground truth and the remaining entries' IoUs are unchanged, so scoring a
    subset of a result (an output policy, say) needs no second `load_sequence`.
    """
    out = []
    for f, k in zip(frames, keep):
        k = np.asarray(k, bool)
        out.append(_Frame(f.gt_ids, f.gt_classes, f.gt_masks, f.ignore, f.tr_ids[k], f.tr_classes[k],
                          [m for m, keep_it in zip(f.tr_masks, k) if keep_it], f.similarity[:, k]))
    return out


def sequence_metrics(frames: list[_Frame], class_id: int) -> dict:
    """TrackEval's raw per-sequence results (HOTA, CLEAR, Identity) of one class, to combine with `combined`."""
    data = preprocess(frames, class_id)
    return {m: metric.eval_sequence(data) for m, metric in _metrics().items()}


def combined(per_sequence: dict[str, dict]) -> dict:
    """The reported numbers of one class over sequences (``{seq: sequence_metrics(...)}``), as TrackEval combines them."""
    return _report(_combine(per_sequence))


def _combine(per_sequence: dict[str, dict]) -> dict:
    return {m: metric.combine_sequences({s: r[m] for s, r in per_sequence.items()}) for m, metric in _metrics().items()}


def evaluate_mots(gt_root: str | Path, results_dir: str | Path, *, sequences: list[str] | None = None, seqmap: str | Path | None = None) -> dict:
    """Score every sequence; returns ``{"per_class": ..., "overall": ..., "per_sequence": ...}``.

    Ground truth at ``gt_root/instances_txt/SEQ.txt``, results at
    ``results_dir/SEQ.txt`` (KITTI MOTS format).  ``overall`` combines the
    classes detection-averaged, as TrackEval's ``cls_comb_det_av``.
    """
    gt_root, results_dir = Path(gt_root), Path(results_dir)
    lengths = sequence_lengths(gt_root, sequences, Path(seqmap) if seqmap else None)
    if not lengths:
        raise FormatError(gt_root / "instances_txt", "no ground-truth sequences found")
    check_results_present(results_dir, lengths)
    per_seq_raw = defaultdict(dict)
    for name, n in lengths.items():
        frames = load_sequence(gt_root / "instances_txt" / f"{name}.txt", results_dir / f"{name}.txt", n)
        for cid, cname in CLASS_NAMES.items():
            per_seq_raw[cname][name] = sequence_metrics(frames, cid)
    per_class_raw = {cname: _combine(seqs) for cname, seqs in per_seq_raw.items()}
    overall_raw = {m: metric.combine_classes_det_averaged({c: r[m] for c, r in per_class_raw.items()}) for m, metric in _metrics().items()}
    return {
        "sequences": lengths,
        "per_class": {c: _report(r) for c, r in per_class_raw.items()},
        "overall": _report(overall_raw),
        "per_sequence": {c: {s: _report(r) for s, r in seqs.items()} for c, seqs in per_seq_raw.items()},
    }


def summary_table(result: dict) -> str:
    """The per-class and overall table a person reads."""
    head = f"{'class':<12}" + "".join(f"{k:>8}" for k in REPORTED)
    rows = [head]
    for name, r in [*result["per_class"].items(), ("overall", result["overall"])]:
        rows.append(f"{name:<12}" + "".join(f"{r[k]:>8.2f}" if isinstance(r[k], float) else f"{r[k]:>8d}" for k in REPORTED))
    return "\n".join(rows)
