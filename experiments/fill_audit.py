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

Per fold of the training sequences, a second table gives the precision of all
fills and of those whose confidence (`confirmation.fill_confidence`) is at
least 0.5 under a fill model fitted on the other nine sequences' fills
(`fit_models`, the same fit `tune.py` makes), on tracks the shipped output
policy reports.

    python experiments/fill_audit.py [--variants sim-stereo,pointrcnn-stereo] [--mode full] [--from-tune]
"""

from __future__ import annotations

import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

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


def labelled_fills(data: Path, results: Path, seq: str) -> list[dict]:
    """`audit_sequence`'s fills with what the fill model reads: ``features`` (`FILL_FEATURES`, from the
    details), the track's ``detections`` and ``mean_score`` (of its detections, as the output policy
    sees them), and ``right`` (the fill matches; None for ``ignore``, which is not scored)."""
    details = json.loads((results / "details" / f"{seq}.json").read_text())["tracks"]
    rows = {(int(t), int(r[0])): r[1:] for t, info in details.items() for r in info.get("fills", [])}
    out = []
    for fill in audit_sequence(data, results, seq):
        info = details[str(fill["track"])]
        out.append({**fill, "features": rows[(fill["track"], fill["frame"])], "detections": len(info["frames"]),
                    "mean_score": float(np.mean(info["scores"])) if info["scores"] else 0.0,
                    "right": None if fill["category"] == "ignore" else fill["category"] == "match"})
    return out


def fill_inputs_of(fills: list[dict]) -> np.ndarray:
    from motsfusion_jax.tracking.confirmation import fill_inputs

    return fill_inputs(np.array([f["features"] for f in fills]), np.array([f["mean_score"] for f in fills]),
                       np.array([f["detections"] for f in fills]))


def reportable(fills: list[dict], cls: str, min_detections: int, min_mean_score: float) -> list[dict]:
    """The scored fills of a class on tracks a base policy (detections, mean score) reports."""
    return [f for f in fills if f["class"] == cls and f["right"] is not None and f["detections"] >= min_detections
            and f["mean_score"] >= min_mean_score]


def fit_models(fills_of: dict[str, list[dict]], seqs, cls: str, min_detections: int, min_mean_score: float) -> tuple:
    """The fill model (`confirmation.fit_fill_model`) of a class fitted on the fills of ``seqs``."""
    from motsfusion_jax.tracking.confirmation import fit_fill_model

    train = [f for s in seqs for f in reportable(fills_of[s], cls, min_detections, min_mean_score)]
    if len({f["right"] for f in train}) < 2:
        return ()  # all right or all wrong: nothing to fit
    return fit_fill_model(fill_inputs_of(train), np.array([f["right"] for f in train]))


def fold_rows(variant: str, fills_of: dict[str, list[dict]]) -> list[list]:
    """Per class and fold: scored fills, their precision, and the fills a model fitted without the fold keeps."""
    from motsfusion_jax.tracking import load_config
    from motsfusion_jax.tracking.confirmation import fill_confidence

    # the shipped policy of the variant's detector (PointRCNN has its own, configs/pointrcnn.toml)
    config = load_config(common.HERE.parent / "configs" / "pointrcnn.toml" if variant.startswith("pointrcnn") else None).confirmation
    rows = []
    classes = sorted({f["class"] for fills in fills_of.values() for f in fills})
    for cls in classes:
        cid = {v: k for k, v in CLASS_NAMES.items()}[cls]
        base = (config.min_detections[cid], config.min_mean_score[cid])
        for k, fold in enumerate(common.FOLDS):
            model = fit_models(fills_of, [s for s in common.TRAINING if s not in fold], cls, *base)
            held = [f for s in fold for f in reportable(fills_of[s], cls, *base)]
            right = np.array([f["right"] for f in held], bool)
            kept = fill_confidence(model, fill_inputs_of(held)) >= 0.5 if held else np.zeros(0, bool)
            pct = lambda m: f"{100 * right[m].mean():.0f} %" if m.any() else "-"
            rows.append([variant, cls, k, ",".join(fold), len(held), pct(np.ones(len(held), bool)),
                         f"{int(right[kept].sum())} / {int((~right[kept]).sum())}", pct(kept)])
    return rows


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
    p.add_argument("--from-tune", action="store_true",
                   help="audit tune.py's runs (WORK/results/VARIANT-unconfirmed/MODE) instead of the method ablation's")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    table, folds, report = [], [], {"command": common.command_line(), "sequences": seqs, "mode": args.mode}
    for variant in args.variants.split(","):
        data = args.work / variant
        results = args.work / "results" / (f"{variant}-unconfirmed" if args.from_tune else variant) / args.mode
        missing = [s for s in seqs if not (results / "details" / f"{s}.json").is_file()]
        if missing:
            sys.exit(f"no {args.mode}-mode results for {', '.join(missing)} under {results}: "
                     "run python experiments/method_ablation.py first (same --work and --seqs)")
        fills_of = {s: labelled_fills(data, results, s) for s in tqdm(seqs, desc=f"auditing {variant}", unit="seq")}
        fills = [f for s in seqs for f in fills_of[s]]
        rows = summarise(fills)
        report[variant] = {"fills": len(fills), "rows": rows}
        table += [[variant] + row for row in rows]
        if sorted(seqs) == sorted(common.TRAINING):
            mine = fold_rows(variant, fills_of)
            folds += mine
            report[variant]["folds"] = mine
    gates = [f"score >= {g}: match / not (other)" for g in SCORE_GATES]
    notes = [f"Recovered masks of the {args.mode}-mode runs, {len(seqs)} KITTI-replay sequences ({', '.join(seqs)}).",
             f"Command: `{common.command_line()}`.",
             "Precision: match / (all but ignore); recovery lowers FN more than it raises FP only above 50 %. "
             "A gate keeps a track's fills if its mean detection score is at least the value; "
             "the last column is the median track score of the match / own_low / other fills."]
    extra = []
    if folds:
        extra = ["", "## Per fold: fills on reported tracks, and those a fill model fitted without the fold keeps (confidence >= 0.5)", "",
                 "Tracks the shipped output policy reports (minimum detections and mean score per class; PointRCNN: configs/pointrcnn.toml); "
                 "the model is fitted on the other nine sequences' fills (`fit_models`).", "",
                 "| detections | class | fold | sequences | scored fills | precision | kept: match / not | kept precision |",
                 "|" + "---|" * 8]
        extra += ["| " + " | ".join(str(v) for v in r) + " |" for r in folds]
    common.write_table(args.out / "fill_audit.md", "What the recovered masks are", ["detections", "class", *CATEGORIES,
                       "precision", *gates, "median track score"], table, notes, extra)
    common.save_json(args.out / "fill_audit.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
