"""A learned motion prior against the paper's constant-turn model and a Kalman filter, held out.

The twelve training sequences are replayed (simulated detections, stereo
depth), stages 1-3 run on them as ``track`` runs them, and every tracklet end
with a trusted motion region becomes a sample with its true future
(`motsfusion_jax.prior.data`).  Four folds of three sequences: for
each fold every model is fitted on the other nine sequences only and
scored on the fold's three, so every number below is on sequences the model
(and its settings) never saw.

Models:
* ``constant turn``: the paper's model (`ConstantTurn`), its process noise
  chosen per fold on the training sequences (the path does not depend on it);
* ``straight line``: the same with ``turn_weight = 0`` (`MergeConfig.turn_weight`):
  the median step's translation repeated without its turn;
* ``Kalman CV``: a constant-velocity Kalman filter on the end's last ten
  measured centres, its acceleration noise and measurement-noise scale chosen per fold;
* ``learned``: `LearnedPrior` trained on the likelihood (the epoch picked on
  two of the nine training sequences, then trained again on all nine for that many epochs);
* ``learned + merge loss``: the same with the loss on the merge decisions
  (``TrainConfig.merge_weight``) added.

Prediction: ADE, FDE and NLL at 5, 10 and 20 frames, cars and pedestrians,
over the ends whose object is labelled that far away.  Merging: every
candidate pair of moving ends (an end and a later start of the same class
within 20 frames) scored with `candidate_distances`, the class thresholds
chosen per fold on the training sequences (most correct links minus wrong
ones), links chosen one-to-one as merging chooses them; true links (both
ends show one object), false links and the true pairs left unlinked.

    python experiments/motion_prior.py [--workers 2] [--out DIR | --update-results]
"""

from __future__ import annotations

import common
import numpy as np

from motsfusion_jax.host.workers import worker_pool
from motsfusion_jax.prior.evaluation import CT_NOISE, KF_ACCEL, KF_MEAS, kalman_predictions, mean_nll

HORIZONS = (5, 10, 20)
THRESHOLDS = {1: (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0), 2: (0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0)}


def links(model, samples, thresholds: dict[int, float]):
    """(true links, false links, true pairs unlinked) of merging's one-to-one choice under ``model``."""
    import jax.numpy as jnp

    from motsfusion_jax.core.motion_model import candidate_distances
    from motsfusion_jax.prior.training import _rows, summarise
    from motsfusion_jax.tracking.merging import Link, choose_links

    if not len(samples.pairs):
        return 0, 0, 0
    states = summarise(model, samples)
    dist, _ = candidate_distances(model, _rows(states, jnp.asarray(samples.pairs[:, 0])),
                                  _rows(states, jnp.asarray(samples.pairs[:, 1])), samples.gap,
                                  int(samples.gap.max()))
    dist = np.asarray(dist)
    tp = fp = 0
    for seq in np.unique(samples.sequence):
        on = np.flatnonzero(samples.sequence[samples.pairs[:, 0]] == seq)
        cands = [Link(int(samples.pairs[i, 0]), int(samples.pairs[i, 1]), float(dist[i]), "both") for i in on]
        gaps = {(c.earlier, c.later): int(samples.gap[i]) for c, i in zip(cands, on)}
        same = {(int(samples.pairs[i, 0]), int(samples.pairs[i, 1])): bool(samples.same[i]) for i in on}
        chosen = choose_links(cands, lambda c: thresholds[int(samples.class_id[c.earlier])], gaps)
        tp += sum(same[(c.earlier, c.later)] for c in chosen)
        fp += sum(not same[(c.earlier, c.later)] for c in chosen)
    return tp, fp, int(samples.same.sum()) - tp


def best_thresholds(model, samples) -> dict[int, float]:
    """Per class the threshold with the most true minus false links on ``samples``."""
    out = {}
    for cls, grid in THRESHOLDS.items():
        part = samples.select(samples.class_id == cls)
        scores = []
        for thr in grid:
            tp, fp, _ = links(model, part, {cls: thr})
            scores.append(tp - fp)
        out[cls] = grid[int(np.argmax(scores))]
    return out


def likelihood_noise(train) -> float:
    """The constant-turn model's process noise (of `CT_NOISE`) with the lowest NLL on ``train``."""
    from motsfusion_jax.core.motion_model import ConstantTurn
    from motsfusion_jax.prior.training import predictions

    return min(CT_NOISE, key=lambda q: mean_nll(*predictions(ConstantTurn(q, 1.0), train), train))


def fit_learned(samples: dict, train_seqs: list[str], merge_weight: float, epochs: int):
    """`LearnedPrior` fitted on ``train_seqs``: its epochs picked on every fourth of them (trained on the
    rest), then trained again on all of them for that many; returns the prior and the epochs."""
    from motsfusion_jax.prior.data import PriorSamples
    from motsfusion_jax.prior.training import TrainConfig, train_prior

    inner_val = train_seqs[::4]
    inner = PriorSamples.concatenate([samples[s] for s in train_seqs if s not in inner_val])
    val = PriorSamples.concatenate([samples[s] for s in inner_val])
    first = train_prior(inner, val, TrainConfig(epochs=epochs, merge_weight=merge_weight), progress=True)
    train = PriorSamples.concatenate([samples[s] for s in train_seqs])
    best = first.best_epoch + 1
    return train_prior(train, None, TrainConfig(epochs=best, merge_weight=merge_weight), progress=True).prior, best


def main(argv=None) -> int:
    p = common.parser(__doc__.split("\n")[0])
    p.add_argument("--epochs", type=int, default=150, help="most epochs per prior (default 150)")
    p.add_argument("--no-tracking", action="store_true", help="only the prediction and merge-decision tables (no rendering)")
    p.add_argument("--tracking-only", action="store_true",
                   help="only the tracking table, with the fold priors an earlier run saved under WORK/priors")
    args = p.parse_args(argv)
    seqs = common.TRAINING
    common.check_root(args.kitti_root, list(seqs))
    if not args.tracking_only:
        predict_folds(args)
    if not args.no_tracking:
        write_tracking(args, track_folds(args))
    return 0


def predict_folds(args) -> None:
    """The prediction and merge-decision tables (module text); each fold's learned prior saved under WORK/priors."""
    from motsfusion_jax.core.motion_model import ConstantTurn
    from motsfusion_jax.prior.data import PriorSamples, collect_samples, samples_folder
    from motsfusion_jax.prior.training import prediction_errors, predictions
    from motsfusion_jax.tracking import motion_files

    seqs = common.TRAINING
    done = common.timed("samples")
    samples = collect_samples(args.kitti_root, list(seqs), samples_folder(args.work / "prior-samples"), args.workers)
    done()
    models = ("constant turn", "straight line", "Kalman CV", "learned", "learned + merge loss")
    pooled = {m: [] for m in models}  # per fold: (centres, covariances) on the held-out samples
    per_fold, link_counts, chosen = [], {m: [0, 0, 0] for m in models if m != "Kalman CV"}, []
    held = []
    for k, fold in enumerate(common.FOLDS):
        train_seqs = [s for s in seqs if s not in fold]
        train = PriorSamples.concatenate([samples[s] for s in train_seqs])
        test = PriorSamples.concatenate([samples[s] for s in fold])
        held.append(test)
        noise = likelihood_noise(train)
        straight = min(CT_NOISE, key=lambda q: mean_nll(*predictions(ConstantTurn(q, 0.0), train), train))
        accel, meas = min(((a, m) for a in KF_ACCEL for m in KF_MEAS),
                          key=lambda am: mean_nll(*kalman_predictions(train, *am), train))
        priors = {}
        for name, weight in (("learned", 0.0), ("learned + merge loss", 1.0)):
            priors[name], epochs = fit_learned(samples, train_seqs, weight, args.epochs)
            chosen.append({"fold": k, "model": name, "epochs": epochs})
        fitted = {"constant turn": ConstantTurn(noise, 1.0), "straight line": ConstantTurn(straight, 0.0), **priors}
        motion_files.save(priors["learned"], args.work / "priors" / f"fold{k}-learned.eqx")
        for name in models:
            pred = kalman_predictions(test, accel, meas) if name == "Kalman CV" else predictions(fitted[name], test)
            pooled[name].append(pred)
            if name != "Kalman CV":
                thr = best_thresholds(fitted[name], train)
                counts = links(fitted[name], test, thr)
                link_counts[name] = [a + b for a, b in zip(link_counts[name], counts)]
                chosen.append({"fold": k, "model": name, "thresholds": thr})
        per_fold.append({"fold": list(fold), "constant_turn_noise": noise, "straight_line_noise": straight, "kalman": [accel, meas],
                         "fde": {name: prediction_errors(*pooled[name][-1], test, HORIZONS) for name in models}})
    everything = PriorSamples.concatenate(held)
    report = {name: prediction_errors(np.concatenate([c for c, _ in pooled[name]]),
                                      np.concatenate([v for _, v in pooled[name]]), everything, HORIZONS)
              for name in models}
    write(args, report, per_fold, link_counts, chosen, everything, pooled)


CAR_GRID = (2.0, 3.0, 4.5)  # merge thresholds tried, paired with PEDESTRIAN_GRID (each class has its own)
PEDESTRIAN_GRID = (0.5, 0.7, 1.0)
DEFAULT = 1  # the tracker's defaults (3.0 / 0.7), chosen on all twelve sequences with the constant-turn model


def _variants(k: int) -> list:
    """What each sequence of fold ``k`` is tracked with: the constant-turn model and every fold's prior
    in nofill mode (a fold's prior is tuned on its training sequences), and the constant-turn model
    and fold ``k``'s prior in full mode, at every threshold pair."""
    out = []
    for j, (car, ped) in enumerate(zip(CAR_GRID, PEDESTRIAN_GRID)):
        models = [("ct", "constant-turn", ("nofill", "full")), ("straight", "constant-turn", ("nofill", "full"))]
        models += [(f"learned{f}", f"fold{f}-learned.eqx", ("nofill", "full") if f == k else ("nofill",))
                   for f in range(len(common.FOLDS))]
        for tag, model, modes in models:
            for mode in modes:
                merging = {"motion_model": model, "threshold": {"car": car, "pedestrian": ped},
                           "turn_weight": 0.0 if tag == "straight" else 1.0}
                out.append((f"{tag}-{mode}-{j}", mode, {"confirmation": {}, "merging": merging}))
    return out


def _score_sequence(data: str, results: str, seq: str, names: list[str]) -> tuple[str, dict]:
    from pathlib import Path

    from motsfusion_jax.evaluation.merges import bridged_gaps
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, load_sequence, sequence_metrics
    from motsfusion_jax.host.formats.kitti import read_poses

    n = len(read_poses(Path(data) / "poses" / f"{seq}.txt"))
    gaps = common.occlusion_gaps(data, seq)
    out = {}
    for name in names:
        frames = load_sequence(Path(data) / "instances_txt" / f"{seq}.txt", Path(results) / name / f"{seq}.txt", n)
        for cid, cls in CLASS_NAMES.items():
            out[(name, cls)] = sequence_metrics(frames, cid)
            out[(name, cls, "gaps")] = bridged_gaps(frames, gaps, cid)
    return seq, out


def track_folds(args) -> dict:
    """Every sequence tracked with each model at each threshold pair (`_variants`); per fold and class
    the pair with the best HOTA + sMOTSA (nofill) on the fold's nine training sequences, each model
    with its own pick (a fold's prior on the sequences it was trained on); the held-out rows pool
    the twelve sequences, each tracked with the picks of the fold that held it out."""
    from tqdm import tqdm

    from motsfusion_jax.evaluation.mots import combined

    data = common.render(args, list(common.TRAINING), "stereo", "simulated")
    tag, results = "motion-prior", args.work / "results" / "motion-prior"
    priors = args.work / "priors"
    missing = [k for k in range(len(common.FOLDS)) if not (priors / f"fold{k}-learned.eqx").is_file()]
    if missing:
        raise SystemExit(f"no fold priors {missing} under {priors}: run motion_prior.py without --tracking-only first")
    for k, fold in enumerate(common.FOLDS):
        variants = [(name, mode, {**o, "merging": {**o["merging"], "motion_model": o["merging"]["motion_model"]
                                                   if o["merging"]["motion_model"] == "constant-turn"
                                                   else str(priors / o["merging"]["motion_model"])}})
                    for name, mode, o in _variants(k)]
        common.track(args, data, list(fold), variants, tag)
    grid: dict = {}
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_score_sequence, str(data), str(results), s, [name for name, _, _ in _variants(k)])
                for k, fold in enumerate(common.FOLDS) for s in fold]
        for job in tqdm(jobs, desc="scoring", unit="seq"):
            seq, raw = job.result()
            grid[seq] = raw
    out = {"picks": {}, "held_out": {}, "default_thresholds": {}}
    for cls in ("car", "pedestrian"):
        for model in ("ct", "straight", "learned"):
            picks = []
            for k, fold in enumerate(common.FOLDS):
                train = [s for s in common.TRAINING if s not in fold]
                name = model if model != "learned" else f"learned{k}"
                picks.append(common.best_setting(grid, train, range(len(CAR_GRID)), lambda j: (f"{name}-nofill-{j}", cls)))
            out["picks"].setdefault(cls, {})[model] = picks
            for mode in ("nofill", "full"):
                label = lambda k: model if model != "learned" else f"learned{k}"
                for which, pick in (("held_out", lambda k: picks[k]), ("default_thresholds", lambda k: DEFAULT)):
                    names = {s: f"{label(k)}-{mode}-{pick(k)}" for k, fold in enumerate(common.FOLDS) for s in fold}
                    row = combined({s: grid[s][(name, cls)] for s, name in names.items()})
                    row["gaps kept"] = common.gap_cell([grid[s][(name, cls, "gaps")] for s, name in names.items()])
                    out[which].setdefault(cls, {})[f"{model}, {mode}"] = row
    return out


def write_tracking(args, tracking: dict) -> None:
    names = {"ct": "constant turn", "straight": "straight line", "learned": "learned"}
    header = ["class", "model, mode", "thresholds", "HOTA", "AssA", "sMOTSA", "IDS", "FP", "FN", "gaps kept"]
    rows = []
    for cls in ("car", "pedestrian"):
        for which, label in (("held_out", "chosen per fold"), ("default_thresholds", "the defaults (3.0 / 0.7)")):
            for variant, m in tracking[which][cls].items():
                model, mode = variant.split(", ")
                rows.append([cls, f"{names[model]}, {mode}", label] + [m[c] for c in ("HOTA", "AssA", "sMOTSA", "IDS", "FP", "FN", "gaps kept")])
    picks = ["", "## Thresholds chosen per fold (index into the grid)", "",
             f"Car thresholds {CAR_GRID}, pedestrian thresholds {PEDESTRIAN_GRID}.", "",
             "| class | model | " + " | ".join(f"without fold {k}" for k in range(len(common.FOLDS))) + " |",
             "|---|---|" + "---|" * len(common.FOLDS)]
    for cls, per_model in tracking["picks"].items():
        for model, p in per_model.items():
            grid = CAR_GRID if cls == "car" else PEDESTRIAN_GRID
            picks.append(f"| {cls} | {names[model]} | " + " | ".join(f"{grid[j]:g}" for j in p) + " |")
    notes = [f"`{common.command_line()}`", "",
             "The twelve training sequences (simulated detections, stereo depth), each tracked with the fold priors of "
             "experiments/motion_prior.py, the paper's constant-turn model and the same with turn weight 0 (straight "
             "lines), the default output policy; TrackEval's "
             "metrics pooled over the twelve; gaps kept: full-occlusion gaps whose object the result holds right before "
             "and after, and how many of those keep one id. `chosen per fold`: each model's merge thresholds chosen on the nine "
             "training sequences of the fold that holds the sequence out (best HOTA + sMOTSA, nofill). `the defaults`: "
             "the tracker's thresholds, which were tuned on all twelve sequences with the constant-turn model (in-sample "
             "for it)."]
    common.write_table(args.out / "motion_prior_tracking.md", "Motion priors, tracking held out", header, rows, notes, picks)
    common.save_json(args.out / "motion_prior_tracking.json", {**tracking, "command": common.command_line(),
                                                               "car_grid": CAR_GRID, "pedestrian_grid": PEDESTRIAN_GRID})


def write(args, report, per_fold, link_counts, chosen, everything, pooled) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from motsfusion_jax.prior.training import prediction_errors

    models = list(report)
    header = ["class", "model"] + [f"{m}@{h}" for h in HORIZONS for m in ("ADE", "FDE", "NLL")]
    rows = []
    for cls in ("cars", "pedestrians"):
        for name in models:
            rows.append([cls, name] + [report[name][cls][h][m] for h in HORIZONS for m in ("ade", "fde", "nll")])
    counts = {cls: {h: report[models[0]][cls][h]["ends"] for h in HORIZONS} for cls in ("cars", "pedestrians")}
    ratio = lambda cls, h, name: report[name][cls][h]["fde"] / report["constant turn"][cls][h]["fde"]
    extra = ["", "## Final displacement error against the constant-turn model (held out, pooled)", "",
             "| class | model | FDE@10 ratio | FDE@20 ratio |", "|---|---|---:|---:|"]
    for cls in ("cars", "pedestrians"):
        for name in models[1:]:
            extra.append(f"| {cls} | {name} | {ratio(cls, 10, name):.3f} | {ratio(cls, 20, name):.3f} |")
    extra += ["", "## Merge decisions on the held-out candidates (thresholds chosen per fold on its training sequences)", "",
              "| model | true links | false links | true pairs unlinked |", "|---|---:|---:|---:|"]
    extra += [f"| {name} | {tp} | {fp} | {fn} |" for name, (tp, fp, fn) in link_counts.items()]
    extra += ["", "## Per fold: FDE@20 in metres, cars / pedestrians", "", "| held-out fold | " + " | ".join(models) + " |",
              "|---|" + "---:|" * len(models)]
    for f in per_fold:
        cells = [f"{f['fde'][m]['cars'][20]['fde']:.2f} / {f['fde'][m]['pedestrians'][20]['fde']:.2f}" for m in models]
        extra.append(f"| {', '.join(f['fold'])} | " + " | ".join(cells) + " |")
    extra += ["", "## What the learned prior predicts (held out): median standard deviation of the predicted centre, "
              "major / minor axis, against the error it makes", "",
              "| class | horizon | constant turn (m) | learned (m) | learned's median error (m) |", "|---|---:|---:|---:|---:|"]
    for cls, cid in (("cars", 1), ("pedestrians", 2)):
        for h in (1, 5, 10, 20):
            rows_h = (everything.class_id == cid) & everything.target_valid[:, h - 1]
            cells = []
            for name in ("constant turn", "learned"):
                cov = np.concatenate([v for _, v in pooled[name]])[rows_h, h - 1]
                axes = np.sqrt(np.linalg.eigvalsh(cov))  # ascending
                cells.append(f"{np.median(axes[:, 1]):.2f} / {np.median(axes[:, 0]):.2f}")
            c = np.concatenate([c for c, _ in pooled["learned"]])[rows_h, h - 1]
            err = np.hypot(*(c - everything.targets[rows_h, h - 1]).T)
            extra.append(f"| {cls} | {h} | " + " | ".join(cells) + f" | {np.median(err):.2f} |")
    notes = [f"`{common.command_line()}`", "",
             f"Held-out samples: cars {counts['cars']}, pedestrians {counts['pedestrians']} ends labelled at "
             f"5 / 10 / 20 frames. ADE and FDE in metres; NLL per (end, frame) of the 2D centre, each entry softly "
             f"capped at 10 nats (`10 tanh(nll / 10)`, the priors' training criterion: a few wrong fits would "
             f"otherwise decide the mean).",
             "Each fold's models were fitted on the other nine sequences only (module text of experiments/motion_prior.py)."]
    common.write_table(args.out / "motion_prior.md", "Motion priors, held out", header, rows, notes, extra)
    common.save_json(args.out / "motion_prior.json", {"report": report, "per_fold": per_fold, "links": link_counts,
                                                      "chosen": chosen, "command": common.command_line()})
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=100)
    horizon = everything.targets.shape[1]
    for ax, (cls, cid) in zip(axes, (("cars", 1), ("pedestrians", 2))):
        for name in models:
            c = np.concatenate([c for c, _ in pooled[name]])
            v = np.concatenate([v for _, v in pooled[name]])
            curve = [prediction_errors(c, v, everything, (h,))[cls][h]["fde"] for h in range(1, horizon + 1)]
            ax.plot(range(1, horizon + 1), curve, label=name)
        ax.set_title(f"{cls}, held out")
        ax.set_xlabel("frames predicted")
        ax.set_ylabel("final displacement error (m)")
        ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "motion_prior.png")
    print(f"wrote {args.out / 'motion_prior.md'} and motion_prior.png")


if __name__ == "__main__":
    raise SystemExit(main())
