"""``motsfusion-jax train-prior``: a motion model trained on the tracklet ends of replayed KITTI sequences."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .common import add_kitti_root, at_least, kitti_root

#: train-prior warns below this many tracklet ends (one KITTI sequence gives about 100 to 900)
MIN_PRIOR_SAMPLES = 200


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("train-prior", help="train a learned motion prior on replayed KITTI sequences",
                            description="Replay KITTI sequences in memory (simulated detections, stereo depth), run stages 1-3 "
                            "on them, and train a motion prior on the tracklet ends against the ground-truth futures "
                            "(docs/motion_prior.md). Writes OUT (the prior, for track --motion-model OUT) and OUT with .png "
                            "(the loss curve). The samples of each sequence are kept (--samples) and reused.")
    add_kitti_root(parser)
    parser.add_argument("--seqs", default="0000,0001,0003,0004,0005,0009,0011,0012,0015,0017,0019,0020",
                        help="comma-separated training sequences (default the twelve KITTI training sequences with PointRCNN detections)")
    parser.add_argument("--val-seqs", default="", help="comma-separated held-out sequences: the validation loss per "
                        "epoch, and the epoch whose weights are kept (default none: the last epoch)")
    parser.add_argument("--out", type=Path, required=True, help="the prior file to write (.eqx)")
    parser.add_argument("--epochs", type=at_least(1), default=150, help="passes over the training ends (default 150)")
    parser.add_argument("--width", type=at_least(1), default=32, help="hidden units per layer (default 32)")
    parser.add_argument("--depth", type=at_least(1), default=2, help="hidden layers (default 2)")
    parser.add_argument("--merge-weight", type=float, default=0.0,
                        help="weight of the loss on the merge decision (true and false candidate pairs; default 0: likelihood only)")
    parser.add_argument("--seed", type=int, default=0, help="initial weights and minibatch order (default 0)")
    parser.add_argument("--workers", type=at_least(1), default=None,
                        help="sequences replayed in parallel processes (default one per CPU core)")
    parser.add_argument("--samples", type=Path, default=None,
                        help="folder for the per-sequence samples (default ~/.cache/motsfusion-jax/prior-samples)")
    parser.add_argument("--fresh", action="store_true", help="replay and track every sequence again, ignoring kept samples")
    parser.add_argument("--model", type=Path, metavar="FILE.py",
                        help="train your own model instead of the built-in MLP: a Python file whose motion_model(config) "
                        "returns an equinox module with summarise and predict (and optionally loss(model, state, targets, "
                        "mask, backward)); its floating-point arrays are trained (docs/motion_prior.md; examples/*_prior.py)")
    parser.set_defaults(func=run)

    return parser


def run(args: argparse.Namespace) -> int:
    """Replay KITTI sequences, collect the tracker's tracklet ends with their true futures, train a motion prior."""
    root = kitti_root(args, "train-prior")
    if root is None:
        return 2
    training = [s for s in args.seqs.split(",") if s]
    held_out = [s for s in (args.val_seqs or "").split(",") if s]
    both = sorted(set(training) & set(held_out))
    problems = []
    if not training:
        problems.append("--seqs names no sequence")
    if both:
        problems.append(f"--val-seqs repeats training sequence(s) {', '.join(both)}: validation must be on other sequences")
    missing = [s for s in training + held_out
               if not all((root / d / f"{s}.txt").is_file() for d in ("calib", "poses", "label_02"))]
    if missing:
        problems.append(f"no KITTI sequence {', '.join(missing)} under {root} (need calib/, poses/, label_02/; see docs/data.md)")
    if args.merge_weight < 0:
        problems.append(f"--merge-weight must be at least 0, got {args.merge_weight}")
    if args.out.is_dir():
        problems.append(f"--out {args.out} is a folder; give the prior's file name, e.g. {args.out / 'prior.eqx'}")
    elif args.out.suffix != ".eqx":
        problems.append(f"--out {args.out}: a motion prior file ends in .eqx (track --motion-model tells them by that)")
    module = model = None
    if args.model is not None and not problems:
        try:
            module, model = model_file(args.model)
        except (OSError, ValueError, SyntaxError) as err:
            problems.append(str(err))
    if problems:
        for problem in problems:
            print(f"motsfusion-jax train-prior: {problem}", file=sys.stderr)
        return 2

    from ...core.motion_model import ConstantTurn
    from ...prior.data import PriorSamples, collect_samples, samples_folder
    from ...prior.training import TrainConfig, evaluate, loss_curve, train_model, train_prior
    from ...tracking.motion_files import save

    folder = samples_folder(args.samples)
    workers = args.workers or min(os.cpu_count() or 1, len(training + held_out))
    samples = collect_samples(root, training + held_out, folder, workers, fresh=args.fresh)
    train = PriorSamples.concatenate([samples[s] for s in training])
    val = PriorSamples.concatenate([samples[s] for s in held_out]) if held_out else None
    if len(train) < MIN_PRIOR_SAMPLES:
        print(f"motsfusion-jax train-prior: warning: only {len(train)} tracklet ends to train on (fewer than "
              f"{MIN_PRIOR_SAMPLES}): the prior will fit these few ends, not motion; train on more sequences", file=sys.stderr)
    print(f"{len(train)} tracklet ends from {len(training)} sequence(s) for training"
          + (f", {len(val)} from {len(held_out)} for validation" if val is not None else "") + f" (samples in {folder})",
          file=sys.stderr)
    config = TrainConfig(width=args.width, depth=args.depth, epochs=args.epochs, merge_weight=args.merge_weight, seed=args.seed)
    import shlex

    command = "motsfusion-jax " + shlex.join(args.argv)
    info = {"trained_on": training, "validated_on": held_out, "epochs": args.epochs, "merge_weight": args.merge_weight,
            "seed": args.seed, "command": command}
    if args.model is None:
        result = train_prior(train, val, config, info=info)
        save(result.prior, args.out)
    else:
        result = train_model(model, train, val, config, loss=getattr(module, "loss", None))
        save(result.prior, args.out, source=args.model, config=config.merge, info=info)
    curve = args.out.with_suffix(".png")
    loss_curve(result, curve, f"motion prior: {len(training)} training sequence(s)")
    baseline = ConstantTurn()
    cap = config.nll_cap
    lines = [f"kept the weights of epoch {result.best_epoch + 1} of {args.epochs}",
             f"NLL per (end, frame), each capped at {cap:g} nats as in training: training {evaluate(result.prior, train, cap):.3f} "
             f"(the paper's constant-turn model {evaluate(baseline, train, cap):.3f})"]
    if val is not None:
        lines.append(f"NLL per (end, frame), validation: {evaluate(result.prior, val, cap):.3f} "
                     f"(constant turn {evaluate(baseline, val, cap):.3f})")
    lines.append(f"wrote {args.out} (track --motion-model {args.out}) and the loss curve {curve}")
    print("\n".join(lines))
    return 0


def model_file(path: Path):
    """The module of a ``--model`` file and its untrained model (a ValueError saying what is wrong)."""
    import equinox as eqx

    from ...tracking.motion_files import MotionModelError, load_source

    if not path.is_file():
        raise ValueError(f"--model {path}: no such file")
    module, model = load_source(path)
    if not isinstance(model, eqx.Module):
        raise MotionModelError(path, f"motion_model(config) returned {type(model).__name__}, not an equinox module with summarise and predict")
    if not any(eqx.is_inexact_array(leaf) for leaf in jax_leaves(model)):
        raise MotionModelError(path, "the model has no floating-point array to train (parameters are jnp arrays, not Python floats)")
    return module, model


def jax_leaves(tree) -> list:
    import jax

    return jax.tree_util.tree_leaves(tree)


def interrupted(args: argparse.Namespace) -> None:
    """What Ctrl-C left."""
    print(f"motsfusion-jax train-prior: interrupted; {args.out} was not written. The samples of every sequence "
          f"that was finished are kept and the next run reuses them", file=sys.stderr)
