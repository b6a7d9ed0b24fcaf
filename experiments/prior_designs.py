"""Motion priors aimed at tracking rather than prediction, held out: merge decisions and the tracking table.

`motion_prior.py` compares priors by how well they predict (FDE, NLL).  A prior is used by
merging, though, through `candidate_distances` under a merge threshold: what counts is how many
true links it makes and how few false ones.  Two designs aim at that directly:

* ``learned + merge loss``: `LearnedPrior` trained on the likelihood plus the merge-decision loss
  (``TrainConfig.merge_weight`` = 1: a squared hinge pushing every candidate pair's distance to the
  right side of the merge threshold), so that its covariance is calibrated for merge decisions;
* ``constant turn, noise for merging``: the paper's model with its process noise (how fast the
  predicted centre's uncertainty grows with the gap) chosen for the merge decisions (most true
  minus false links on the training sequences' candidates, with each class's threshold), not for
  the likelihood.

Against the same two models fitted for prediction: ``constant turn`` (process noise by NLL) and
``learned`` (likelihood only); and, for reference, the tracker's defaults (``constant turn, the
defaults``: process noise 0.3 m, merge thresholds 3.0 / 0.7, tuned on all twelve sequences, so
in-sample).  Four folds of three of the twelve training sequences (simulated
detections, stereo depth); for each fold every model, its process noise and its merge thresholds
are fitted on the other nine sequences' tracklet-end samples (`motsfusion_jax.prior.data`), then

* merge decisions: the held-out candidate pairs linked one to one as merging links them
  (`motion_prior.links`): true links, false links, true pairs left unlinked;
* tracking: each held-out sequence tracked (``nofill`` and ``full``, the default output policy)
  with its fold's model and thresholds, TrackEval's metrics pooled over the twelve.

    python experiments/prior_designs.py --kitti-root KITTI [--workers 2] [--epochs 150] [--out DIR | --update-results]
"""

from __future__ import annotations

import common
import numpy as np

from motsfusion_jax.host.workers import worker_pool
from motsfusion_jax.prior.evaluation import CT_NOISE

MODELS = ("constant turn", "constant turn, noise for merging", "learned", "learned + merge loss")
DEFAULTS = "constant turn, the defaults"  # the tracker's merging settings, the same for every fold
TAGS = {"constant turn": "ct", "constant turn, noise for merging": "ct-merge", "learned": "learned",
        "learned + merge loss": "learned-merge", DEFAULTS: "defaults"}
MODES = ("nofill", "full")
HORIZONS = (10, 20)
COLUMNS = ("HOTA", "AssA", "sMOTSA", "IDS", "FP", "FN")


def fit_fold(args, samples: dict, k: int) -> dict:
    """Fold ``k``'s models fitted on its nine training sequences: per model its merge thresholds, process
    noise (constant turn) or prior file (learned), and its held-out merge decisions and FDE."""
    import motion_prior

    from motsfusion_jax.core.motion_model import ConstantTurn
    from motsfusion_jax.prior.data import PriorSamples
    from motsfusion_jax.prior.training import prediction_errors, predictions
    from motsfusion_jax.tracking import motion_files

    fold = common.FOLDS[k]
    train_seqs = [s for s in common.TRAINING if s not in fold]
    train = PriorSamples.concatenate([samples[s] for s in train_seqs])
    test = PriorSamples.concatenate([samples[s] for s in fold])
    fitted, out = {}, {}
    noise = motion_prior.likelihood_noise(train)
    fitted["constant turn"] = (ConstantTurn(noise, 1.0), {"process_noise": noise})

    def merge_score(q):
        model = ConstantTurn(q, 1.0)
        thresholds = motion_prior.best_thresholds(model, train)
        tp, fp, _ = motion_prior.links(model, train, thresholds)
        return tp - fp

    merging_noise = max(CT_NOISE, key=merge_score)
    fitted["constant turn, noise for merging"] = (ConstantTurn(merging_noise, 1.0), {"process_noise": merging_noise})
    for name, weight in (("learned", 0.0), ("learned + merge loss", 1.0)):
        prior, epochs = motion_prior.fit_learned(samples, train_seqs, weight, args.epochs)
        path = args.work / "priors-designs" / f"fold{k}-{TAGS[name]}.eqx"
        motion_files.save(prior, path)
        fitted[name] = (prior, {"motion_model": str(path), "epochs": epochs})
    for name, (model, settings) in fitted.items():
        thresholds = motion_prior.best_thresholds(model, train)
        links = motion_prior.links(model, test, thresholds)
        errors = prediction_errors(*predictions(model, test), test, HORIZONS)
        out[name] = {**settings, "thresholds": {int(c): float(v) for c, v in thresholds.items()},
                     "links": [int(v) for v in links], "prediction": errors}
    return out


def variants(fold_models: dict) -> list:
    """What a sequence of a fold is tracked with: every model of the fold, in every mode."""
    out = []
    for name, fitted in fold_models.items():
        merging = {"threshold": {"car": fitted["thresholds"][1], "pedestrian": fitted["thresholds"][2]},
                   "motion_model": fitted.get("motion_model", "constant-turn")}
        if "process_noise" in fitted:
            merging["process_noise"] = fitted["process_noise"]
        for mode in MODES:
            out.append((f"{TAGS[name]}-{mode}", mode, {"confirmation": {}, "merging": merging}))
    return out


def main(argv=None) -> int:
    import motion_prior
    from tqdm import tqdm

    from motsfusion_jax.evaluation.mots import combined
    from motsfusion_jax.prior.data import collect_samples, samples_folder

    p = common.parser(__doc__.split("\n")[0])
    p.add_argument("--epochs", type=int, default=150, help="most epochs per prior (default 150)")
    args = p.parse_args(argv)
    common.check_root(args.kitti_root, list(common.TRAINING))
    samples = collect_samples(args.kitti_root, list(common.TRAINING), samples_folder(args.work / "prior-samples"), args.workers)
    folds = [fit_fold(args, samples, k) for k in range(len(common.FOLDS))]
    data = common.render(args, list(common.TRAINING), "stereo", "simulated")
    for k, fold in enumerate(common.FOLDS):
        common.track(args, data, list(fold), variants(folds[k]), "prior-designs")
    common.track(args, data, list(common.TRAINING), [(f"defaults-{mode}", mode, {"confirmation": {}}) for mode in MODES],
                 "prior-designs-defaults")
    names = [f"{TAGS[m]}-{mode}" for m in MODELS for mode in MODES]
    grid: dict = {s: {} for s in common.TRAINING}
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(motion_prior._score_sequence, str(data), str(args.work / "results" / tag), s, wanted)
                for tag, wanted in (("prior-designs", names), ("prior-designs-defaults", [f"defaults-{m}" for m in MODES]))
                for s in common.TRAINING]
        for job in tqdm(jobs, desc="scoring", unit="seq"):
            seq, raw = job.result()
            grid[seq].update(raw)
    report = {"command": common.command_line(), "folds": folds, "tracking": {}, "links": {}, "per_sequence": {}}
    rows, link_rows, seq_rows = [], [], []
    for name in MODELS:
        links = np.sum([f[name]["links"] for f in folds], axis=0)
        report["links"][name] = [int(v) for v in links]
        link_rows.append([name, *[int(v) for v in links]])
    for cls in ("car", "pedestrian"):
        for name in (*MODELS, DEFAULTS):
            for mode in MODES:
                tag = f"{TAGS[name]}-{mode}"
                row = combined({s: grid[s][(tag, cls)] for s in common.TRAINING})
                row["gaps kept"] = common.gap_cell([grid[s][(tag, cls, "gaps")] for s in common.TRAINING])
                report["tracking"].setdefault(cls, {})[f"{name}, {mode}"] = row
                rows.append([cls, name, mode] + [row[c] for c in COLUMNS] + [row["gaps kept"]])
        for s in common.TRAINING:
            per = {name: combined({s: grid[s][(f"{TAGS[name]}-full", cls)]})["HOTA"] for name in (*MODELS, DEFAULTS)}
            report["per_sequence"].setdefault(cls, {})[s] = per
            seq_rows.append([cls, s] + [per[name] for name in (*MODELS, DEFAULTS)])
    extra = ["", "## Merge decisions on the held-out candidates (each fold's model and thresholds fitted on its nine training sequences)", "",
             "| model | true links | false links | true pairs unlinked |", "|---|---:|---:|---:|"]
    extra += [f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} |" for r in link_rows]
    extra += ["", "## Full mode, HOTA per held-out sequence", "", "| class | sequence | " + " | ".join((*MODELS, DEFAULTS)) + " |",
              "|---|---|" + "---:|" * (len(MODELS) + 1)]
    extra += ["| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |" for r in seq_rows]
    extra += ["", "## Fitted per fold (process noise in metres per frame; merge thresholds car / pedestrian; epochs)", "",
              "| fold | " + " | ".join(MODELS) + " |", "|---|" + "---|" * len(MODELS)]
    for k, f in enumerate(folds):
        cells = []
        for name in MODELS:
            m = f[name]
            first = f"noise {m['process_noise']:g}" if "process_noise" in m else f"{m['epochs']} epochs"
            cells.append(f"{first}, {m['thresholds'][1]:g} / {m['thresholds'][2]:g}")
        extra.append(f"| {','.join(common.FOLDS[k])} | " + " | ".join(cells) + " |")
    notes = [f"Command: `{report['command']}`.", (__doc__.split("\n\n")[1] + " " + __doc__.split("\n\n")[2]).replace("\n", " "),
             "Held out: each sequence tracked with the models, noise and thresholds its fold fitted without it; "
             "the default output policy; gaps kept: full-occlusion gaps whose object the result holds right before and "
             "after, and how many of those keep one id."]
    args.out.mkdir(parents=True, exist_ok=True)
    common.write_table(args.out / "prior_designs.md", "Motion priors aimed at tracking, held out",
                       ["class", "model", "mode", *COLUMNS, "gaps kept"], rows, notes, extra)
    common.save_json(args.out / "prior_designs.json", report)
    print(f"wrote {args.out / 'prior_designs.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
