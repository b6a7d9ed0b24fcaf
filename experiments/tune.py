"""The output policy chosen by cross-validation: held-out scores on folds of the training sequences.

The twelve training sequences are split into four folds of three.  For each
fold the policy's thresholds (`ConfirmationConfig`) are chosen on the other
nine sequences, maximising HOTA + sMOTSA of the default mode (``full``), and
scored on the fold's three: first a class's minimum detections per track and
minimum mean detection score (a grid), then, with those fixed, the stricter
evidence its recovered entries need (minimum detections to fill, maximum
frames from a fill to the track's nearest detection).  Every sequence is held out exactly once, so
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
from pathlib import Path

from tqdm import tqdm

import common
from motsfusion_jax.host.workers import worker_pool
from motsfusion_jax.tracking.confirmation import NO_GAP_LIMIT as NO_LIMIT  # imports no JAX

MODES = ("nofill", "full", "online")
SELECT_MODE = "full"  # the default mode: the policy is chosen for it and used by every mode
FOLDS = common.FOLDS
OFF = common.POLICY_OFF
# per source; both write probabilities (the replay writes PointRCNN's sigmoid, docs/scenes.md), and PointRCNN's
# many persistent false positives want longer and more confident tracks than the simulated detector's
MIN_DETECTIONS = {"simulated": (1, 2, 3, 4, 6), "pointrcnn": (1, 2, 3, 4, 6, 8, 10)}
MIN_MEAN_SCORE = {"simulated": (0.0, 0.6, 0.7, 0.8, 0.9), "pointrcnn": (0.0, 0.6, 0.7, 0.8, 0.9, 0.95)}
MIN_DETECTIONS_TO_FILL = (1, 5, 10, 20)
MAX_FILL_GAP = (NO_LIMIT, 10, 5, 2)
CLASSES = {"simulated": ("car", "pedestrian"), "pointrcnn": ("car",)}
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")
FIELDS = ("min_detections", "min_mean_score", "min_detections_to_fill", "max_fill_gap")


def base_settings(source: str) -> list[tuple]:
    """The first pass: detections and mean score, fills unrestricted (the first entry: the policy off)."""
    return [(need, floor, 1, NO_LIMIT) for need, floor in itertools.product(MIN_DETECTIONS[source], MIN_MEAN_SCORE[source])]


def fill_settings(base: tuple) -> list[tuple]:
    """The second pass: the fill thresholds on top of a chosen base (the first entry: the base itself)."""
    return [(base[0], base[1], need, gap) for need, gap in itertools.product(MIN_DETECTIONS_TO_FILL, MAX_FILL_GAP)]


def unfilled(setting: tuple) -> tuple:
    """The same setting without fill thresholds."""
    return (setting[0], setting[1], 1, NO_LIMIT)


def policy(cls: str, setting: tuple):
    from motsfusion_jax.tracking import ConfirmationConfig

    return ConfirmationConfig(**{**OFF, **{f"{cls}_{name}": value for name, value in zip(FIELDS, setting)}})


def policy_results(data: str, results: str, seq: str, mode: str):
    """One mode's unconfirmed result on one sequence, and a function giving it under a class's policy setting.

    ``apply(cls, setting)`` returns the loaded frames with only the entries the
    policy reports, exactly as `track_sequence` would have written them."""
    import numpy as np

    from motsfusion_jax.evaluation.mots import load_sequence, selected
    from motsfusion_jax.host.formats.kitti import read_poses
    from motsfusion_jax.tracking import TrackEvidence, reported

    n = len(read_poses(Path(data) / "poses" / f"{seq}.txt"))
    frames = load_sequence(Path(data) / "instances_txt" / f"{seq}.txt", Path(results) / mode / f"{seq}.txt", n)
    tracks = json.loads((Path(results) / mode / "details" / f"{seq}.json").read_text())["tracks"]
    evidence = {int(tid): TrackEvidence(t["class_id"], np.asarray(t["frames"], int), np.asarray(t["scores"], float))
                for tid, t in tracks.items()}
    fills = {(f, int(tid)) for tid, t in tracks.items() for f in t["recovered_frames"]}
    at = np.concatenate([np.full(len(f.tr_ids), t) for t, f in enumerate(frames)]).astype(int)
    ids = np.concatenate([f.tr_ids for f in frames]).astype(int)
    recovered = np.array([(int(t), int(i)) in fills for t, i in zip(at, ids)], bool)
    splits = np.cumsum([len(f.tr_ids) for f in frames])[:-1]

    def apply(cls: str, setting: tuple):
        keep = reported(at, ids, evidence, policy(cls, setting), online=mode == "online", recovered=recovered)
        return selected(frames, np.split(keep, splits))

    return frames, apply


def _score_sequence(data: str, results: str, seq: str, wanted: dict) -> tuple[str, dict]:
    """Raw TrackEval results on one sequence of every ``wanted[(mode, class)]`` setting."""
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, sequence_metrics

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    out: dict = {}
    for mode in sorted({mode for mode, _ in wanted}):
        _, apply = policy_results(data, results, seq, mode)
        for (m, cls), settings in wanted.items():
            if m != mode:
                continue
            for setting in settings:
                out[(mode, cls, setting)] = sequence_metrics(apply(cls, setting), class_ids[cls])
    return seq, out


def score(args, data: Path, results: Path, seqs: list[str], wanted: dict, grid: dict, label: str) -> None:
    """Add the raw results of ``wanted`` to ``grid[seq]``, one worker per sequence."""
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_score_sequence, str(data), str(results), s, wanted) for s in seqs]
        for job in tqdm(jobs, desc=label, unit="seq"):
            seq, raw = job.result()
            grid.setdefault(seq, {}).update(raw)


def choose(grid: dict, seqs: list[str], cls: str, settings: list[tuple]) -> tuple:
    return common.best_setting(grid, seqs, settings, lambda setting: (SELECT_MODE, cls, setting))


def describe(setting: tuple) -> str:
    need, floor, fill_need, gap = setting
    return f"{need} / {floor:g} / {fill_need} / {'-' if gap >= NO_LIMIT else gap}"


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "tune.py", argv)
    common.check_root(args.kitti_root, seqs)
    report = {"command": common.command_line(), "folds": [list(f) for f in FOLDS], "select_mode": SELECT_MODE,
              "setting": list(FIELDS)}
    rows, fold_rows, chosen_rows = [], [], []
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        variants = [(mode, mode, {"confirmation": OFF}) for mode in MODES]
        run = common.track(args, data, seqs, variants, f"{data.name}-unconfirmed")
        classes = CLASSES[source]
        grid: dict = {}
        base = base_settings(source)
        score(args, data, run["results"], seqs, {(m, c): base for m in MODES for c in classes}, grid, f"policies ({source})")
        # each fold's base pick (and the all-twelve one), then the fill thresholds on top of it
        bases = {c: [choose(grid, [s for s in seqs if s not in fold], c, base) for fold in FOLDS] + [choose(grid, seqs, c, base)]
                 for c in classes}
        # nofill has no fills: its score of a fill setting is its base's (`unfilled`)
        wanted = {(m, c): sorted({f for b in bases[c] for f in fill_settings(b)}) for m in MODES if m != "nofill" for c in classes}
        score(args, data, run["results"], seqs, wanted, grid, f"fill policies ({source})")
        report[source] = {"chosen": {}, "held_out": {}, "in_sample_default": {}, "unconfirmed": {}, "per_fold": {}}
        for cls in classes:
            picks = [choose(grid, [s for s in seqs if s not in fold], cls, fill_settings(b)) for fold, b in zip(FOLDS, bases[cls])]
            default = choose(grid, seqs, cls, fill_settings(bases[cls][-1]))
            report[source]["chosen"][cls] = {"per_fold": picks, "all_twelve": default}
            chosen_rows.append([source, cls] + [describe(s) for s in picks] + [describe(default)])
            for mode in MODES:
                key = lambda setting: (mode, cls, unfilled(setting) if mode == "nofill" else setting)
                m_held = common.held_out(grid, picks, key)
                m_off = combined({s: grid[s][key(base[0])] for s in seqs})
                report[source]["held_out"].setdefault(cls, {})[mode] = m_held
                report[source]["unconfirmed"].setdefault(cls, {})[mode] = m_off
                report[source]["in_sample_default"].setdefault(cls, {})[mode] = combined({s: grid[s][key(default)] for s in seqs})
                rows.append([source, cls, mode, "every track reported (policy off)"] + [m_off[k] for k in COLUMNS])
                rows.append([source, cls, mode, "policy chosen without the sequence"] + [m_held[k] for k in COLUMNS])
                print(" | ".join(str(v) for v in rows[-2]), "\n" + " | ".join(str(v) for v in rows[-1]), flush=True)
                for k, (fold, pick) in enumerate(zip(FOLDS, picks)):
                    m_fold = combined({s: grid[s][key(pick)] for s in fold})
                    report[source]["per_fold"].setdefault(cls, {}).setdefault(mode, []).append(m_fold)
                    fold_rows.append([source, cls, mode, k, ",".join(fold)] + [m_fold[c] for c in ("HOTA", "sMOTSA", "IDS", "FP", "FN")])
    notes = [f"KITTI replay of the twelve training sequences, stereo depth; folds {', '.join('/'.join(f) for f in FOLDS)}.",
             f"Command: `{common.command_line()}`.",
             f"Thresholds chosen per fold on the other nine sequences (best HOTA + sMOTSA of `{SELECT_MODE}`), "
             "applied to every mode; the held-out rows pool the twelve sequences, each scored with the thresholds "
             "of the fold that held it out."]
    extra = ["", "## Thresholds chosen (min detections / min mean score / min detections to fill / max fill gap)", "",
             "| detections | class | " + " | ".join(f"without fold {k}" for k in range(len(FOLDS))) + " | all twelve (the default) |",
             "|" + "---|" * (3 + len(FOLDS))]
    extra += ["| " + " | ".join(str(v) for v in r) + " |" for r in chosen_rows]
    extra += ["", "## Each fold held out", "", "| detections | class | mode | fold | sequences | HOTA | sMOTSA | IDS | FP | FN |",
              "|" + "---|" * 10]
    extra += ["| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |" for r in fold_rows]
    common.write_table(args.out / "tune.md", "Output policy by cross-validation on the KITTI replay",
                       ["detections", "class", "mode", "policy", *COLUMNS], rows, notes, extra)
    common.save_json(args.out / "tune.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
