"""The output policy chosen by cross-validation: held-out scores on folds of the training sequences.

The twelve training sequences are split into four folds of three.  For each
fold the policy's thresholds (`ConfirmationConfig`: a class's minimum number
of detections per track and minimum mean detection score) are chosen on the
other nine sequences, maximising HOTA + sMOTSA of the default mode (``full``),
and scored on the fold's three.  Every sequence is held out exactly once, so
the held-out rows pool all twelve sequences, each scored with thresholds
chosen without it.  The thresholds chosen on all twelve are the defaults.

Every mode is tracked once with the policy off (``WORK/results/SOURCE-unconfirmed``);
a policy is applied to those results exactly as `track_sequence` applies it
(it only drops result entries), so no policy needs a second tracking run.

    python experiments/tune.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import itertools
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm

import common

MODES = ("nofill", "full", "online")
SELECT_MODE = "full"  # the default mode: the policy is chosen for it and used by every mode
FOLDS = common.FOLDS
OFF = common.POLICY_OFF
MIN_DETECTIONS = (1, 2, 3, 4, 6)
# mean-score floors in each source's own units (simulated: probabilities; PointRCNN: logits)
MIN_MEAN_SCORE = {"simulated": (0.0, 0.6, 0.7, 0.8, 0.9), "pointrcnn": (0.0, 2.0, 4.0, 6.0, 8.0)}
CLASSES = {"simulated": ("car", "pedestrian"), "pointrcnn": ("car",)}
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")


def policy(cls: str, need: int, floor: float):
    from motsfusion_jax.tracking import ConfirmationConfig

    return ConfirmationConfig(**{**OFF, f"{cls}_min_detections": need, f"{cls}_min_mean_score": floor})


def _score_sequence(data: str, results: str, seq: str, source: str) -> tuple[str, dict]:
    """Raw TrackEval results of every (mode, class, policy) on one sequence."""
    import numpy as np

    from motsfusion_jax.evaluation.mots import CLASS_NAMES, load_sequence, selected, sequence_metrics
    from motsfusion_jax.host.formats.kitti import read_poses
    from motsfusion_jax.tracking import TrackEvidence, reported

    n = len(read_poses(Path(data) / "poses" / f"{seq}.txt"))
    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    out: dict = {}
    for mode in MODES:
        frames = load_sequence(Path(data) / "instances_txt" / f"{seq}.txt", Path(results) / mode / f"{seq}.txt", n)
        details = json.loads((Path(results) / mode / "details" / f"{seq}.json").read_text())
        evidence = {int(tid): TrackEvidence(t["class_id"], np.asarray(t["frames"], int), np.asarray(t["scores"], float))
                    for tid, t in details["tracks"].items()}
        at = np.concatenate([np.full(len(f.tr_ids), t) for t, f in enumerate(frames)]).astype(int)
        ids = np.concatenate([f.tr_ids for f in frames]).astype(int)
        splits = np.cumsum([len(f.tr_ids) for f in frames])[:-1]
        for cls in CLASSES[source]:
            for need, floor in itertools.product(MIN_DETECTIONS, MIN_MEAN_SCORE[source]):
                keep = reported(at, ids, evidence, policy(cls, need, floor), online=mode == "online")
                raw = sequence_metrics(selected(frames, np.split(keep, splits)), class_ids[cls])
                out[(mode, cls, need, floor)] = raw
    return seq, out


def score_grid(args, data: Path, results: Path, seqs: list[str], source: str) -> dict:
    """``{seq: {(mode, class, need, floor): raw}}`` for every sequence, one worker per sequence."""
    grid = {}
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(_score_sequence, str(data), str(results), s, source) for s in seqs]
        for job in tqdm(jobs, desc=f"scoring policies ({source})", unit="seq"):
            seq, raw = job.result()
            grid[seq] = raw
    return grid


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--sources", default="simulated,pointrcnn", help="detection sources (default simulated,pointrcnn)")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    if sorted(seqs) != sorted(common.TRAINING):
        sys.exit("tune.py splits the twelve training sequences into its folds; --seqs cannot be changed")
    common.check_root(args.kitti_root, seqs)
    report = {"command": common.command_line(), "folds": [list(f) for f in FOLDS], "select_mode": SELECT_MODE}
    rows, fold_rows, chosen_rows = [], [], []
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        variants = [(mode, mode, {"confirmation": OFF}) for mode in MODES]
        run = common.track(args, data, seqs, variants, f"{data.name}-unconfirmed")
        grid = score_grid(args, data, run["results"], seqs, source)
        report[source] = {"chosen": {}, "held_out": {}, "in_sample_default": {}, "unconfirmed": {}, "per_fold": {}}
        for cls in CLASSES[source]:
            settings = list(itertools.product(MIN_DETECTIONS, MIN_MEAN_SCORE[source]))
            key = lambda setting: (SELECT_MODE, cls, *setting)
            picks = [common.best_setting(grid, [s for s in seqs if s not in fold], settings, key) for fold in FOLDS]
            default = common.best_setting(grid, seqs, settings, key)
            report[source]["chosen"][cls] = {"per_fold": picks, "all_twelve": default}
            chosen_rows.append([source, cls] + [f"{n} / {f:g}" for n, f in picks] + [f"{default[0]} / {default[1]:g}"])
            for mode in MODES:
                m_held = common.held_out(grid, picks, lambda setting: (mode, cls, *setting))
                m_off = combined({s: grid[s][(mode, cls, 1, 0.0)] for s in seqs})
                report[source]["held_out"].setdefault(cls, {})[mode] = m_held
                report[source]["unconfirmed"].setdefault(cls, {})[mode] = m_off
                report[source]["in_sample_default"].setdefault(cls, {})[mode] = combined({s: grid[s][(mode, cls, *default)] for s in seqs})
                rows.append([source, cls, mode, "every track reported (policy off)"] + [m_off[k] for k in COLUMNS])
                rows.append([source, cls, mode, "policy chosen without the sequence"] + [m_held[k] for k in COLUMNS])
                print(" | ".join(str(v) for v in rows[-2]), "\n" + " | ".join(str(v) for v in rows[-1]), flush=True)
                for k, (fold, pick) in enumerate(zip(FOLDS, picks)):
                    m_fold = combined({s: grid[s][(mode, cls, *pick)] for s in fold})
                    report[source]["per_fold"].setdefault(cls, {}).setdefault(mode, []).append(m_fold)
                    fold_rows.append([source, cls, mode, k, ",".join(fold)] + [m_fold[c] for c in ("HOTA", "sMOTSA", "IDS", "FP", "FN")])
    notes = [f"KITTI replay of the twelve training sequences, stereo depth; folds {', '.join('/'.join(f) for f in FOLDS)}.",
             f"Command: `{common.command_line()}`.",
             f"Thresholds chosen per fold on the other nine sequences (best HOTA + sMOTSA of `{SELECT_MODE}`), "
             "applied to every mode; the held-out rows pool the twelve sequences, each scored with the thresholds "
             "of the fold that held it out."]
    common.write_table(args.out / "tune.md", "Output policy by cross-validation on the KITTI replay",
                       ["detections", "class", "mode", "policy", *COLUMNS], rows, notes)
    with (args.out / "tune.md").open("a") as f:
        f.write("\n## Thresholds chosen (min detections / min mean score)\n\n| detections | class | "
                + " | ".join(f"without fold {k}" for k in range(len(FOLDS))) + " | all twelve (the default) |\n|"
                + "---|" * (3 + len(FOLDS)) + "\n")
        f.writelines("| " + " | ".join(str(v) for v in r) + " |\n" for r in chosen_rows)
        f.write("\n## Each fold held out\n\n| detections | class | mode | fold | sequences | HOTA | sMOTSA | IDS | FP | FN |\n|"
                + "---|" * 10 + "\n")
        f.writelines("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |\n" for r in fold_rows)
    common.save_json(args.out / "tune.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
