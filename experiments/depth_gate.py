"""A depth test in stage 1's association, its bound chosen by cross-validation.

Most identity switches of the KITTI replay's pedestrians happen inside a 2D
tracklet: it takes over the detection of a neighbour it overlaps in the image.
The two masks' median measured depths tell them apart far better than the
fused 3D centres do.  ``TrackletConfig.car_max_depth_change`` and
``pedestrian_max_depth_change`` let a detection continue a tracklet only when
its mask's median depth is within that fraction of the tracklet's last mask's.
This script tracks every training sequence in the default mode once per
candidate bound (the output policy off), then for each fold of `common.FOLDS`
chooses the bound on the other nine sequences (HOTA + sMOTSA under the fold's
output policy from ``tune.json``, as `tune.py` chooses) and scores it on the
fold's three.

    python experiments/depth_gate.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import json
import sys

from tqdm import tqdm

import common
import tune
from motsfusion_jax.host.textfile import write_text_atomic
from motsfusion_jax.host.workers import worker_pool
BOUNDS = (float("inf"), 0.3, 0.15)
COLUMNS = ("HOTA", "AssA", "sMOTSA", "IDS", "FP", "FN")


def variant(bound: float) -> str:
    return "full-any" if bound == float("inf") else f"full-{bound:g}"


def _score_sequence(data: str, results: str, seq: str, picks: dict) -> tuple[str, dict]:
    """Raw TrackEval results of every bound on one sequence, each class under each fold's policy."""
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, sequence_metrics

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    out = {}
    for bound in BOUNDS:
        _, apply = tune.policy_results(data, results, seq, variant(bound))
        for cls, per_fold in picks.items():
            for fold, pick in enumerate(per_fold):
                out[(bound, cls, fold)] = sequence_metrics(apply(cls, tune.setting_from_json(pick)), class_ids[cls])
    return seq, out


def main(argv=None) -> int:
    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "depth_gate.py", argv)
    tuned = json.loads((common.RESULTS / "tune.json").read_text())
    variants = [(variant(b), "full", {"tracklets": {"car_max_depth_change": b, "pedestrian_max_depth_change": b}}) for b in BOUNDS]
    report: dict = {"command": common.command_line(), "bounds": list(BOUNDS), "folds": [list(f) for f in common.FOLDS]}
    lines: list[str] = []
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        run = common.track(args, data, seqs, variants, f"{data.name}-depth-gate")
        # each fold's policy, then the shipped one (index len(FOLDS))
        picks = {cls: tuned[source]["chosen"][cls]["per_fold"] + [tuned[source]["chosen"][cls]["shipped"]] for cls in tune.CLASSES[source]}
        grid: dict = {}
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_score_sequence, str(data), str(run["results"]), s, picks) for s in seqs]
            for job in tqdm(jobs, desc=f"scoring {source}", unit="seq"):
                seq, raw = job.result()
                grid[seq] = raw
        report[source] = {}
        for cls in picks:
            fold_of = {s: k for k, fold in enumerate(common.FOLDS) for s in fold}
            # the fold's output policy is the one chosen without the fold: so is the bound
            per_seq = {s: {b: grid[s][(b, cls, fold_of[s])] for b in BOUNDS} for s in seqs}
            chosen = [common.best_setting({s: {b: grid[s][(b, cls, k)] for b in BOUNDS} for s in seqs},
                                          [s for s in seqs if s not in fold], BOUNDS, lambda b: b)
                      for k, fold in enumerate(common.FOLDS)]
            rows = {variant(b): common.held_out(per_seq, [b] * len(common.FOLDS), lambda x: x) for b in BOUNDS}
            rows["chosen on other folds"] = common.held_out(per_seq, chosen, lambda x: x)
            shipped = len(common.FOLDS)
            all_twelve = common.best_setting({s: {b: grid[s][(b, cls, shipped)] for b in BOUNDS} for s in seqs}, seqs, BOUNDS, lambda b: b)
            report[source][cls] = {"held_out": rows, "chosen_per_fold": chosen, "all_twelve": all_twelve}
            lines += ["", f"## {source} detections, {cls}s", "",
                      f"Bound chosen per fold: {', '.join(variant(b)[5:] for b in chosen)}; "
                      f"on all twelve: {variant(all_twelve)[5:]}.", "",
                      "| largest relative depth change | " + " | ".join(COLUMNS) + " |", "|---|" + "---:|" * len(COLUMNS)]
            for name, m in rows.items():
                label = name.replace("full-", "") if name.startswith("full-") else name
                lines.append(f"| {label} | " + " | ".join(f"{m[c]:.2f}" if isinstance(m[c], float) else str(m[c]) for c in COLUMNS) + " |")
    notes = ["KITTI replay of the twelve training sequences, stereo depth, default mode (`full`); each sequence scored "
             "under the output policy chosen without its fold (`tune.json`).",
             "Rows: a bound on the relative change of a tracklet's masks' median depth from one detection to the next, "
             "every fold held out; the last row the bound chosen on the other nine sequences (HOTA + sMOTSA).",
             f"Command: `{common.command_line()}`."]
    write_text_atomic(args.out / "depth_gate.md", "\n".join(["# A depth test in 2D association (cross-validated)", ""] + notes + lines) + "\n")
    print("\n".join(lines))
    common.save_json(args.out / "depth_gate.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
