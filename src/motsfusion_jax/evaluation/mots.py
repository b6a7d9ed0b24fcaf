"""KITTI MOTS evaluation: TrackEval's KittiMOTS dataset and metric classes, behind our readers' checks.

Each sequence is read and preprocessed by TrackEval's own ``KittiMOTS``
dataset (per class, ground truth and results matched by Hungarian
assignment on mask IoU >= 0.5; unmatched results more than 50 % inside the
ground truth's ignore region removed; ids relabelled contiguously), after our
readers have checked both files so that a broken one is named with its line.
The metrics are TrackEval's: CLEAR (with masks: MOTSA = MOTA, sMOTSA = sMOTA,
MOTSP = MOTP), HOTA and Identity.  What this module adds: scoring a subset of
a loaded result without reading it again (`selected`), and the seqmap and
frame-count handling of this project's folders.
"""

from __future__ import annotations

import contextlib
import functools
import io
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from trackeval.utils import TrackEvalException

from ..host.errors import FormatError
from ..host.formats.kitti import read_poses, read_seqmap, read_tracking_labels
from ..host.formats.mots import ObjectClass, read_mots_txt
from ..host.textfile import check_strict_lines

CLASS_NAMES = {c.value: c.label for c in ObjectClass}
#: The numbers reported per class (percentages 0-100, counts as integers).
REPORTED = ("HOTA", "DetA", "AssA", "LocA", "sMOTSA", "MOTSA", "MOTSP", "IDF1", "TP", "FP", "FN", "IDS")


@dataclass
class _Frame:
    """One frame of a sequence as TrackEval's KittiMOTS dataset read it (its ``get_raw_seq_data``)."""

    gt_ids: np.ndarray
    gt_classes: np.ndarray
    gt_masks: list[dict]
    ignore: dict
    tr_ids: np.ndarray
    tr_classes: np.ndarray
    tr_masks: list[dict]
    similarity: np.ndarray  # (gt, tracker) mask IoU
    source: object = None  # the TrackEval dataset that read it, which preprocesses it


def check_results_present(results_dir: Path, names) -> None:
    """FormatError naming every sequence whose result file is missing (not just the first)."""
    from ..host.sequence import path_problem

    names = list(names)
    for name in names:  # something there that is not a readable file: named on its own
        problem = path_problem(Path(results_dir) / f"{name}.txt")
        if problem:
            raise FormatError(Path(results_dir) / f"{name}.txt", f"{problem} (the result file of sequence {name})")
    missing = [f"{name}.txt" for name in names if not (Path(results_dir) / f"{name}.txt").is_file()]
    if missing:
        raise FormatError(results_dir, f"missing: no result file for {len(missing)} of {len(names)} sequence(s): "
                                       + ", ".join(missing))


@contextlib.contextmanager
def quiet():
    """TrackEval's own prints (a traceback before it raises, its progress lines) kept from the user."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        yield


def _braces(path: Path) -> str:
    return str(path).replace("{", "{{").replace("}", "}}")


def load_sequence(gt_file: Path, results_file: Path, num_frames: int) -> list[_Frame]:
    """Ground truth and results of one sequence, frame by frame, with mask IoUs, read by TrackEval's KittiMOTS dataset.

    Our readers check both files first, so that a broken file is a FormatError naming its line
    (TrackEval's reader says less); result masks must have the ground truth's image size and
    must not overlap (TrackEval refuses overlaps too)."""
    from trackeval.datasets import KittiMOTS

    gt_file, results_file = Path(gt_file), Path(results_file)
    gt_records = read_mots_txt(gt_file, ground_truth=True, num_frames=num_frames)
    if not results_file.is_file():
        raise FormatError(results_file, "missing: no results for this sequence")
    image_size = (gt_records[0].height, gt_records[0].width) if gt_records else None
    read_mots_txt(results_file, ground_truth=False, num_frames=num_frames, check_overlap=True, image_size=image_size)
    check_strict_lines(gt_file)
    check_strict_lines(results_file)
    seq, tracker = results_file.stem, results_file.parent.name
    dataset = KittiMOTS({
        "GT_FOLDER": str(gt_file.parent), "GT_LOC_FORMAT": _braces(gt_file),
        "TRACKERS_FOLDER": str(results_file.parent.parent), "TRACKERS_TO_EVAL": [tracker], "TRACKER_SUB_FOLDER": "",
        "OUTPUT_FOLDER": str(results_file.parent.parent), "SEQ_INFO": {seq: num_frames}, "PRINT_CONFIG": False,
    })
    try:
        with quiet():  # TrackEval prints a traceback before raising; the FormatError below says it once
            raw = dataset.get_raw_seq_data(tracker, seq)
    except TrackEvalException as err:  # what our readers let through and TrackEval refuses (overlapping ground truth)
        raise FormatError(gt_file, f"TrackEval refuses it with {results_file.name}: {err}") from None
    return [_Frame(raw["gt_ids"][t], raw["gt_classes"][t], raw["gt_dets"][t], raw["gt_ignore_region"][t],
                   raw["tracker_ids"][t], raw["tracker_classes"][t], raw["tracker_dets"][t],
                   np.asarray(raw["similarity_scores"][t], float).reshape(len(raw["gt_ids"][t]), len(raw["tracker_ids"][t])),
                   dataset)
            for t in range(num_frames)]


def preprocess(frames: list[_Frame], class_id: int) -> dict:
    """TrackEval's data dict for one class: its KittiMOTS dataset's own preprocessing of the frames."""
    if not frames:
        raise ValueError("preprocess needs at least one frame")
    raw = {"gt_ids": [f.gt_ids for f in frames], "gt_classes": [f.gt_classes for f in frames],
           "gt_dets": [f.gt_masks for f in frames], "gt_ignore_region": [f.ignore for f in frames],
           "tracker_ids": [f.tr_ids for f in frames], "tracker_classes": [f.tr_classes for f in frames],
           "tracker_dets": [f.tr_masks for f in frames], "similarity_scores": [f.similarity for f in frames],
           "num_timesteps": len(frames), "seq": "seq"}
    return frames[0].source.get_preprocessed_seq_data(raw, CLASS_NAMES[class_id])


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


def sequence_lengths(gt_root: Path, names: list[str] | None, seqmap: Path | None, boxes: bool = False) -> dict[str, int]:
    """Sequences to score and their frame counts: from the seqmap, else poses, else the ground truth
    (``instances_txt/SEQ.txt``; with ``boxes`` the KITTI tracking labels ``label_02/SEQ.txt``)."""
    if seqmap is not None:
        entries = read_seqmap(seqmap)
        if not entries:
            raise FormatError(seqmap, "the seqmap lists no sequence")
        return {e.name: e.num_frames for e in entries}
    folder = gt_root / ("label_02" if boxes else "instances_txt")
    if names is None:
        names = sorted(p.stem for p in folder.glob("*.txt"))
    out = {}
    for name in names:
        poses = gt_root / "poses" / f"{name}.txt"
        if poses.is_file():
            out[name] = len(read_poses(poses))
            continue
        if boxes:
            frames = [r.frame for r in read_tracking_labels(folder / f"{name}.txt", results=False)]
        else:
            frames = [r.frame for r in read_mots_txt(folder / f"{name}.txt", ground_truth=True)]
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
                          [m for m, keep_it in zip(f.tr_masks, k) if keep_it], f.similarity[:, k], f.source))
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


def marked_without_ground_truth(result: dict) -> dict:
    """``result`` (`evaluate_mots`, `evaluate_boxes`) with ``None`` for every score of a row whose class has no
    ground truth in its sequences (no TP and no FN): TrackEval gives such a row HOTA 0 and LocA 100, or an sMOTSA
    of minus its false positives, numbers that are no score.  The counts (TP, FP, FN, IDS) are kept."""
    def mark(row: dict) -> dict:
        if row["TP"] + row["FN"] > 0:
            return row
        return {k: None if isinstance(v, float) else v for k, v in row.items()}

    return {**result, "per_class": {c: mark(r) for c, r in result["per_class"].items()}, "overall": mark(result["overall"]),
            "per_sequence": {c: {s: mark(r) for s, r in seqs.items()} for c, seqs in result["per_sequence"].items()}}


def summary_table(result: dict, columns: tuple[str, ...] = REPORTED) -> str:
    """The per-class and overall table a person reads; a class without ground truth in the scored sequences
    says so (and how many false positives it has) instead of showing numbers that are no score."""
    head = f"{'class':<12}" + "".join(f"{k:>8}" for k in columns)
    rows = [head]
    for name, r in [*result["per_class"].items(), ("overall", result["overall"])]:
        if r["TP"] + r["FN"] == 0:
            rows.append(f"{name:<12}  no ground truth in these sequences ({r['FP']} false positives)")
            continue
        rows.append(f"{name:<12}" + "".join(f"{r[k]:>8.2f}" if isinstance(r[k], float) else f"{r[k]:>8d}" for k in columns))
    return "\n".join(rows)
