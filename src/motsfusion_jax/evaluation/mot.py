"""KITTI MOT (bounding boxes) evaluation: CLEAR MOT with both ID-switch definitions, and HOTA.

Ground truth: KITTI tracking labels (``label_02/SEQ.txt``); results: KITTI
tracking result files (18 columns), both checked by our readers and then read
and preprocessed by TrackEval's own ``Kitti2DBox`` dataset (KITTI's devkit
rules: vans are distractors for cars and sitting persons for pedestrians,
ground truth more occluded than level 2 or truncated at all only absorbs
matches, unmatched results under 25 px high or more than half inside a
DontCare region are dropped; box IoU >= 0.5 matches).

Two ID-switch counts, as the paper reports (Table III):

* ``IDS*`` (MOTChallenge, TrackEval's IDSW): a ground-truth object matched to
  a different result id than the last time it was matched, however long ago;
* ``IDS`` (KITTI's devkit): only when it was also matched in the previous frame,
  so a switch across a gap (an occlusion) is not counted.

``MOTA`` uses KITTI's IDS, ``MOTA*`` the MOTChallenge one.
"""

from __future__ import annotations

import functools
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..host.errors import FormatError
from ..host.formats.kitti import read_tracking_labels
from ..host.textfile import check_strict_lines
from .mots import CLASS_NAMES, check_results_present, quiet, sequence_lengths

_EPS = np.finfo("float").eps
REPORTED_BOXES = ("HOTA", "DetA", "AssA", "MOTA", "MOTA*", "MOTP", "IDS", "IDS*", "TP", "FP", "FN")


def _box_dataset(gt_root: Path, results_dir: Path, lengths: dict[str, int], scratch: Path):
    """TrackEval's Kitti2DBox dataset over our folders: its layout (``label_02/``, a seqmap of frame
    counts, a tracker folder) made of links in ``scratch``, so nothing is written beside the data."""
    from trackeval.datasets import Kitti2DBox

    gt = scratch / "gt"
    gt.mkdir()
    (gt / "label_02").symlink_to((gt_root / "label_02").resolve(), target_is_directory=True)
    (gt / "evaluate_tracking.seqmap.training").write_text("".join(f"{s} empty 000000 {n:06d}\n" for s, n in lengths.items()))
    trackers = scratch / "trackers"
    trackers.mkdir()
    (trackers / "results").symlink_to(results_dir.resolve(), target_is_directory=True)
    return Kitti2DBox({"GT_FOLDER": str(gt), "TRACKERS_FOLDER": str(trackers), "TRACKERS_TO_EVAL": ["results"],
                       "TRACKER_SUB_FOLDER": "", "OUTPUT_FOLDER": str(scratch), "PRINT_CONFIG": False})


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


@dataclass
class BoxSequence:
    """One sequence's ground truth and results as TrackEval's Kitti2DBox dataset read them (its
    ``get_raw_seq_data``: boxes, ids, classes, box IoUs); its ``dataset`` preprocesses them per class."""

    raw: dict
    dataset: object

    @property
    def tracker_ids(self) -> list[np.ndarray]:
        """Each frame's result ids, in the order `selected_boxes` keeps them by."""
        return self.raw["tracker_ids"]


def load_box_sequences(gt_root: str | Path, results_dir: str | Path, lengths: dict[str, int]) -> dict[str, BoxSequence]:
    """Every sequence's `BoxSequence` (results at ``results_dir/SEQ.txt``, ``lengths``: their frame counts),
    after our readers have checked both files (a broken file is named with its line)."""
    gt_root, results_dir = Path(gt_root), Path(results_dir)
    check_results_present(results_dir, lengths)
    for name, n in lengths.items():
        read_tracking_labels(gt_root / "label_02" / f"{name}.txt", results=False, num_frames=n)
        read_tracking_labels(results_dir / f"{name}.txt", results=True, num_frames=n)
        check_strict_lines(gt_root / "label_02" / f"{name}.txt")
        check_strict_lines(results_dir / f"{name}.txt")
    with tempfile.TemporaryDirectory(prefix="motsfusion-eval-") as scratch, quiet():
        dataset = _box_dataset(gt_root, results_dir, lengths, Path(scratch))
        return {name: BoxSequence(dataset.get_raw_seq_data("results", name), dataset) for name in lengths}


def selected_boxes(seq: BoxSequence, keep: list[np.ndarray]) -> BoxSequence:
    """The sequence with only the result entries ``keep[t]`` marks (a bool per entry of frame ``t``): an
    output policy scored without reading the results again."""
    raw = dict(seq.raw)
    for key in ("tracker_ids", "tracker_classes", "tracker_confidences"):
        raw[key] = [v[np.asarray(k, bool)] for v, k in zip(seq.raw[key], keep)]
    raw["tracker_dets"] = [d[np.asarray(k, bool)] for d, k in zip(seq.raw["tracker_dets"], keep)]
    raw["similarity_scores"] = [s[:, np.asarray(k, bool)] for s, k in zip(seq.raw["similarity_scores"], keep)]
    return BoxSequence(raw, seq.dataset)


@functools.lru_cache(maxsize=1)
def _box_metrics():
    from trackeval.metrics import CLEAR, HOTA

    return HOTA(), CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False})


def box_sequence_metrics(seq: BoxSequence, cls: str) -> dict:
    """TrackEval's raw HOTA and CLEAR results of one class on one sequence and KITTI's ID switches,
    to pool with `combined_boxes`."""
    hota, clear = _box_metrics()
    data = seq.dataset.get_preprocessed_seq_data(seq.raw, cls)
    return {"HOTA": hota.eval_sequence(data), "CLEAR": clear.eval_sequence(data), "kitti_ids": id_switches(data)[0]}


def combined_boxes(per_sequence: dict[str, dict]) -> dict:
    """The reported numbers of one class over sequences (``{seq: box_sequence_metrics(...)}``), pooled as TrackEval pools them."""
    hota, clear = _box_metrics()
    h = hota.combine_sequences({s: r["HOTA"] for s, r in per_sequence.items()})
    c = clear.combine_sequences({s: r["CLEAR"] for s, r in per_sequence.items()})
    return _box_numbers(h, c, sum(r["kitti_ids"] for r in per_sequence.values()))


def box_sequence_lengths(gt_root: Path, sequences: list[str] | None, seqmap: str | Path | None) -> dict[str, int]:
    """The sequences box scoring reads and their frame counts: ``sequences``, else the seqmap's, else every
    KITTI tracking label file under ``gt_root/label_02``; FormatError where there are none."""
    if sequences is None and seqmap is None:
        sequences = sorted(p.stem for p in (gt_root / "label_02").glob("*.txt"))
    lengths = sequence_lengths(gt_root, sequences, Path(seqmap) if seqmap else None, boxes=True)
    if not lengths:
        raise FormatError(gt_root / "label_02", "no ground-truth sequences found (KITTI tracking labels, label_02/SEQ.txt)")
    return lengths


def evaluate_boxes(gt_root: str | Path, results_dir: str | Path, *, sequences: list[str] | None = None, seqmap: str | Path | None = None) -> dict:
    """KITTI MOT scores per class and overall, and per class and sequence (results at ``results_dir/SEQ.txt``)."""
    gt_root, results_dir = Path(gt_root), Path(results_dir)
    lengths = box_sequence_lengths(gt_root, sequences, seqmap)
    loaded = load_box_sequences(gt_root, results_dir, lengths)
    hota, clear = _box_metrics()
    per_class, per_sequence, pooled = {}, {}, {}
    for cls in CLASS_NAMES.values():
        raw = {name: box_sequence_metrics(seq, cls) for name, seq in loaded.items()}
        per_class[cls] = combined_boxes(raw)
        per_sequence[cls] = {name: combined_boxes({name: r}) for name, r in raw.items()}
        pooled[cls] = (hota.combine_sequences({s: r["HOTA"] for s, r in raw.items()}),
                       clear.combine_sequences({s: r["CLEAR"] for s, r in raw.items()}), sum(r["kitti_ids"] for r in raw.values()))
    # both classes pooled, detection-averaged as TrackEval's cls_comb_det_av (and the MOTS overall row)
    h = hota.combine_classes_det_averaged({cls: v[0] for cls, v in pooled.items()})
    c = clear.combine_classes_det_averaged({cls: v[1] for cls, v in pooled.items()})
    overall = _box_numbers(h, c, sum(v[2] for v in pooled.values()))
    return {"sequences": lengths, "per_class": per_class, "overall": overall, "per_sequence": per_sequence}


def _box_numbers(h: dict, c: dict, kitti_ids: int) -> dict:
    gt_count = max(1, c["CLR_TP"] + c["CLR_FN"])
    return {
        "HOTA": float(100 * np.mean(h["HOTA"])), "DetA": float(100 * np.mean(h["DetA"])), "AssA": float(100 * np.mean(h["AssA"])),
        "MOTA": float(100 * (1 - (c["CLR_FN"] + c["CLR_FP"] + kitti_ids) / gt_count)), "MOTA*": float(100 * c["MOTA"]),
        "MOTP": float(100 * c["MOTP"]), "IDS": int(kitti_ids), "IDS*": int(c["IDSW"]),
        "TP": int(c["CLR_TP"]), "FP": int(c["CLR_FP"]), "FN": int(c["CLR_FN"]),
    }
