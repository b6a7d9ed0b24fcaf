"""``motsfusion-jax eval``: KITTI MOTS (or, with --boxes, KITTI tracking) results scored against the ground truth."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import short_list


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("eval", help="score KITTI MOTS results (HOTA, sMOTSA, MOTSA, IDS, ...)",
                            description="Ground truth at GT/instances_txt/SEQ.txt, results at RESULTS/SEQ.txt; metrics from TrackEval.")
    parser.add_argument("--gt", type=Path, required=True, help="sequence folder with instances_txt/")
    parser.add_argument("--results", type=Path, required=True, help="folder of KITTI MOTS result files")
    parser.add_argument("--seqmap", type=Path, help="sequences and frame counts (default: every ground-truth file)")
    parser.add_argument("--json", type=Path, help="also write every number to this JSON file")
    parser.add_argument("--boxes", action="store_true",
                        help="KITTI MOT on boxes instead: ground truth GT/label_02/SEQ.txt, KITTI tracking result files; IDS and IDS*")
    parser.add_argument("--3d", dest="three_d", action="store_true",
                        help="with --boxes, also AB3DMOT's 3D MOT metrics per class: sAMOTA, AMOTA, AMOTP, MOTA, MOTP "
                             "at 3D IoU 0.25, 0.5, 0.7 (cars) and 0.25, 0.5 (pedestrians); the results need their 3D boxes")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Score KITTI MOTS results against the ground truth of a sequence folder."""
    from ...evaluation import evaluate_mots, marked_without_ground_truth, summary_table
    from ...evaluation.mot import REPORTED_BOXES, evaluate_boxes
    from ...evaluation.mot3d import evaluate_boxes_3d, summary_table_3d
    from ...host.errors import FormatError
    from ...host.textfile import write_text_atomic

    if args.three_d and not args.boxes:
        print("motsfusion-jax eval: --3d scores 3D boxes: give --boxes as well (KITTI tracking labels and results)", file=sys.stderr)
        return 2
    try:
        if args.boxes:
            result = evaluate_boxes(args.gt, args.results, seqmap=args.seqmap)
            three_d = evaluate_boxes_3d(args.gt, args.results, seqmap=args.seqmap) if args.three_d else None
        else:
            result = evaluate_mots(args.gt, args.results, seqmap=args.seqmap)
    except FormatError as err:
        print(f"motsfusion-jax eval: {err}{_other_layout(args)}", file=sys.stderr)
        return 2
    print(f"{len(result['sequences'])} sequence(s), {sum(result['sequences'].values())} frames: {args.results}")
    for line in _provenance_lines(args.results, result["sequences"]):
        print(line)
    print(summary_table(result, REPORTED_BOXES) if args.boxes else summary_table(result))
    saved = marked_without_ground_truth(result)  # a class without ground truth has null scores
    if args.boxes and args.three_d:
        print("3D MOT (AB3DMOT's evaluation; MOTA and MOTP at the score threshold that maximises MOTA):")
        print(summary_table_3d(three_d))
        saved["3d"] = {k: three_d[k] for k in ("per_class", "per_sequence")}
    if args.json:
        write_text_atomic(args.json, json.dumps(saved, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _other_layout(args: argparse.Namespace) -> str:
    """A hint where the ground truth is in the layout of the other scoring: KITTI tracking labels (label_02/)
    without --boxes, KITTI MOTS instances (instances_txt/) with it."""
    label, instances = Path(args.gt) / "label_02", Path(args.gt) / "instances_txt"
    if not args.boxes and not instances.is_dir() and label.is_dir():
        return f" ({label} holds KITTI tracking labels: give --boxes to score KITTI tracking box results against them)"
    if args.boxes and not label.is_dir() and instances.is_dir():
        return f" ({instances} holds KITTI MOTS ground truth: leave out --boxes to score KITTI MOTS results against it)"
    return ""


def _provenance_lines(results: Path, names) -> list[str]:
    """What made the results being scored, from the details `track` wrote beside them (RESULTS/details/SEQ.json):
    one line per distinct provenance with the sequences it covers, and the sequences without details."""
    from ...tracking.provenance import summary

    groups: dict[str, list[str]] = {}
    for name in names:
        path = Path(results) / "details" / f"{name}.json"
        try:
            found = json.loads(path.read_text()).get("provenance")
        except (OSError, ValueError):
            found = None
        groups.setdefault(summary(found) if found else "", []).append(name)
    lines = [f"made by {key} ({short_list(seqs)})" for key, seqs in groups.items() if key]
    if "" in groups:
        lines.append(f"provenance unknown for {short_list(groups[''])}: no details/SEQ.json with a provenance beside the results")
    return lines
