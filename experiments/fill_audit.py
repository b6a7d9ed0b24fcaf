"""What the recovered masks of a tracking run are, against the ground truth: why recovery pays or not.

Reads the result files of an earlier run (``WORK/results/VARIANT/MODE/``, by
default the method ablation's full-mode runs with simulated and PointRCNN
detections) and sorts every recovered mask into

- ``match``: IoU > 0.5 with a ground-truth object of its class (a true positive
  that removes a false negative);
- ``ignore``: more than half of it inside ignore regions (not scored);
- ``own_low``: overlapping the object its track follows (the ground-truth object
  most of its detected masks match) at IoU 0.1-0.5: a false positive, and that
  object stays a false negative;
- ``own_absent``: the track's object has no ground-truth mask in that frame;
- ``other``: none of these (mostly tracks of false detections).

Recovery lowers FN more than it raises FP only if more than half of the scored
fills (all but ``ignore``) match.  For each category the table also gives the
track's mean detection score (each detected frame's result mask matched to the
detection it came from) and how many fills a gate on that score would keep.

    python experiments/fill_audit.py [--variants sim-stereo,pointrcnn-stereo] [--mode full]
"""

from __future__ import annotations

import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

import common

CATEGORIES = ("match", "ignore", "own_low", "own_absent", "other")
SCORE_GATES = (0.5, 0.9, 0.99)
CLASS_NAMES = {1: "car", 2: "pedestrian"}


def _by_frame(records) -> dict[int, list]:
    out = defaultdict(list)
    for r in records:
        out[r.frame].append(r)
    return out


def audit_sequence(data: Path, results: Path, seq: str) -> list[dict]:
    """Every recovered mask of one sequence: its category and its track's mean detection score."""
    from pycocotools import mask as coco

    from motsfusion_jax.host.formats.mots import read_detections_txt, read_mots_txt

    truth = _by_frame(read_mots_txt(data / "instances_txt" / f"{seq}.txt", ground_truth=True))
    found = _by_frame(read_mots_txt(results / f"{seq}.txt"))
    detections = _by_frame(read_detections_txt(data / "detections" / f"{seq}.txt"))
    details = json.loads((results / "details" / f"{seq}.json").read_text())
    iou = lambda a, bs: coco.iou([a], bs, [0] * len(bs))[0] if bs else np.zeros(0)
    out = []
    for track, info in details["tracks"].items():
        recovered = set(info["recovered_frames"])
        if not recovered:
            continue
        cls = info["class_id"]
        mask_at = {f: next((r.rle_object() for r in found[f] if r.obj_id == int(track)), None)
                   for f in set(info["frames"]) | recovered}
        votes, scores = Counter(), []
        for f in info["frames"]:
            if f in recovered or mask_at[f] is None:
                continue  # the detected frames only
            dets = [d for d in detections[f] if d.class_id == cls]
            if dets:
                scores.append(dets[int(np.argmax(iou(mask_at[f], [d.rle_object() for d in dets])))].score)
            objects = [g for g in truth[f] if g.class_id == cls]
            for g, v in zip(objects, iou(mask_at[f], [g.rle_object() for g in objects])):
                votes[g.obj_id] += v > 0.5
        own = max(votes, key=votes.get) if votes and max(votes.values()) > 0 else None
        for f in sorted(recovered):
            m = mask_at.get(f)
            if m is None:
                continue  # dropped when the result masks were made non-overlapping
            objects = [g for g in truth[f] if g.class_id == cls]
            ious = dict(zip((g.obj_id for g in objects), iou(m, [g.rle_object() for g in objects])))
            ignore = [g.rle_object() for g in truth[f] if g.is_ignore]
            inside = (coco.area(coco.merge([m, coco.merge(ignore)], intersect=True)) / coco.area(m)) if ignore else 0.0
            if max(ious.values(), default=0.0) > 0.5:
                category = "match"
            elif inside > 0.5:
                category = "ignore"
            elif own is not None and ious.get(own, 0.0) > 0.1:
                category = "own_low"
            elif own is not None and own not in ious:
                category = "own_absent"
            else:
                category = "other"
            out.append({"sequence": seq, "track": int(track), "frame": f, "class": CLASS_NAMES.get(cls, str(cls)),
                        "category": category, "track_score": float(np.mean(scores)) if scores else None})
    return out


def summarise(fills: list[dict]) -> list[list]:
    rows = []
    for cls in sorted({f["class"] for f in fills}):
        mine = [f for f in fills if f["class"] == cls]
        count = Counter(f["category"] for f in mine)
        scored = sum(count[c] for c in CATEGORIES if c != "ignore")
        row = [cls] + [count[c] for c in CATEGORIES]
        row.append(f"{100 * count['match'] / scored:.0f} %" if scored else "-")
        for gate in SCORE_GATES:
            kept = Counter(f["category"] for f in mine if f["track_score"] is not None and f["track_score"] >= gate)
            kept_scored = sum(kept[c] for c in CATEGORIES if c != "ignore")
            row.append(f"{kept['match']} / {kept_scored - kept['match']} ({kept['other']})")
        medians = {c: np.median([f["track_score"] for f in mine if f["category"] == c and f["track_score"] is not None] or [np.nan])
                   for c in ("match", "own_low", "other")}
        row.append(" / ".join(f"{medians[c]:.2f}" for c in ("match", "own_low", "other")))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--variants", default="sim-stereo,pointrcnn-stereo", help="rendered variants under WORK (default sim-stereo,pointrcnn-stereo)")
    p.add_argument("--mode", default="full", help="tracking mode whose results are audited (default full)")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    table, report = [], {"command": common.command_line(), "sequences": seqs, "mode": args.mode}
    for variant in args.variants.split(","):
        data, results = args.work / variant, args.work / "results" / variant / args.mode
        missing = [s for s in seqs if not (results / "details" / f"{s}.json").is_file()]
        if missing:
            sys.exit(f"no {args.mode}-mode results for {', '.join(missing)} under {results}: "
                     "run python experiments/method_ablation.py first (same --work and --seqs)")
        fills = [f for s in seqs for f in audit_sequence(data, results, s)]
        rows = summarise(fills)
        report[variant] = {"fills": len(fills), "rows": rows}
        table += [[variant] + row for row in rows]
    gates = [f"score >= {g}: match / not (other)" for g in SCORE_GATES]
    notes = [f"Recovered masks of the {args.mode}-mode runs, {len(seqs)} KITTI-replay sequences ({', '.join(seqs)}).",
             f"Command: `{common.command_line()}`.",
             "Precision: match / (all but ignore); recovery lowers FN more than it raises FP only above 50 %. "
             "A gate keeps a track's fills if its mean detection score is at least the value; "
             "the last column is the median track score of the match / own_low / other fills."]
    common.write_table(args.out / "fill_audit.md", "What the recovered masks are", ["detections", "class", *CATEGORIES,
                       "precision", *gates, "median track score"], table, notes)
    common.save_json(args.out / "fill_audit.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
