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

import tempfile
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..host.formats.kitti import TrackingLabel, read_tracking_labels, tracking_labels_text
from ..host.textfile import write_text_atomic
from ..host.sequence import Tracks
from .mots import CLASS_NAMES, check_results_present, sequence_lengths

_EPS = np.finfo("float").eps
REPORTED_BOXES = ("HOTA", "DetA", "AssA", "MOTA", "MOTA*", "MOTP", "IDS", "IDS*", "TP", "FP", "FN")


def tracking_results_text(tracks: Tracks) -> str:
    """A tracker's boxes as the text of a KITTI tracking result file (18 columns, unknown 3D fields)."""
    kinds = {1: "Car", 2: "Pedestrian"}
    return tracking_labels_text([
        TrackingLabel(r.frame, r.track_id, kinds[r.class_id], -1.0, -1, -10.0, r.box, (-1.0, -1.0, -1.0), (-1000.0, -1000.0, -1000.0), -10.0, r.score)
        for r in tracks.records
    ])


def write_tracking_results(path: str | Path, tracks: Tracks) -> None:
    """`tracking_results_text`, written atomically."""
    write_text_atomic(path, tracking_results_text(tracks))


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


def evaluate_boxes(gt_root: str | Path, results_dir: str | Path, *, sequences: list[str] | None = None, seqmap: str | Path | None = None) -> dict:
    """KITTI MOT scores per class and overall (results at ``results_dir/SEQ.txt``)."""
    from trackeval.metrics import CLEAR, HOTA

    gt_root, results_dir = Path(gt_root), Path(results_dir)
    if sequences is None and seqmap is None:
        sequences = sorted(p.stem for p in (gt_root / "label_02").glob("*.txt"))
    lengths = sequence_lengths(gt_root, sequences, Path(seqmap) if seqmap else None)
    check_results_present(results_dir, lengths)
    for name, n in lengths.items():  # our readers first: a broken file is named with its line
        read_tracking_labels(gt_root / "label_02" / f"{name}.txt", num_frames=n)
        read_tracking_labels(results_dir / f"{name}.txt", results=True, num_frames=n)
    hota, clear = HOTA(), CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False})
    per_class, combined, kitti_ids = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="motsfusion-eval-") as scratch:
        dataset = _box_dataset(gt_root, results_dir, lengths, Path(scratch))
        raw = {name: dataset.get_raw_seq_data("results", name) for name in lengths}
        for cls in CLASS_NAMES.values():
            seq_hota, seq_clear, ids = {}, {}, [0, 0]
            for name in lengths:
                data = dataset.get_preprocessed_seq_data(raw[name], cls)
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
