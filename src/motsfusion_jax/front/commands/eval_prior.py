"""``motsfusion-jax eval-prior``: how well a motion model predicts, against constant turn, a straight line and a Kalman filter."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import add_sample_options, prior_samples


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("eval-prior", help="how well a motion model predicts, against constant turn, straight line and a Kalman filter",
                            description="Final displacement error (m) and NLL at fixed horizons of a motion model's predictions "
                            "for the tracklet ends of replayed KITTI sequences, beside the paper's constant turn, a straight "
                            "line and a constant-velocity Kalman filter, their noise chosen on --fit-seqs (default: the "
                            "evaluated sequences themselves, in the baselines' favour).")
    add_sample_options(parser, "to evaluate on")
    parser.add_argument("--model", default="learned", metavar="NAME|FILE",
                        help="as track --motion-model: learned (default), constant-turn, a .eqx from train-prior, a .py file")
    parser.add_argument("--fit-seqs", default="", help="sequences the baselines' noise is chosen on (default: --seqs)")
    parser.add_argument("--horizons", default="5,10,20", help="frames ahead (default 5,10,20)")
    parser.add_argument("--json", type=Path, help="also write every number to this JSON file")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """A motion model's FDE and NLL at fixed horizons against the baselines, on replayed KITTI sequences."""
    names = [s for s in args.seqs.split(",") if s]
    fit = [s for s in args.fit_seqs.split(",") if s]
    try:
        horizons = tuple(int(h) for h in args.horizons.split(","))
    except ValueError:
        horizons = ()
    if not horizons or min(horizons) < 1:
        print(f"motsfusion-jax eval-prior: --horizons must be positive frame counts, e.g. 5,10,20; got {args.horizons!r}", file=sys.stderr)
        return 2
    from ...tracking.motion_files import load

    try:
        model = load(args.model)
    except ValueError as err:
        print(f"motsfusion-jax eval-prior: {err}", file=sys.stderr)
        return 2
    samples = prior_samples(args, "eval-prior", names + [s for s in fit if s not in names])
    if samples is None:
        return 2
    from ...prior.data import PriorSamples
    from ...prior.evaluation import compare, comparison_table

    test = PriorSamples.concatenate([samples[s] for s in names])
    longest = test.targets.shape[1]
    if max(horizons) > longest:
        print(f"motsfusion-jax eval-prior: the samples hold {longest} frames of each end's future; --horizons {args.horizons} "
              "reaches past it", file=sys.stderr)
        return 2
    fit_on = PriorSamples.concatenate([samples[s] for s in fit]) if fit else None
    errors = compare(model, f"{args.model}", test, fit_on, horizons)
    print(f"{len(test)} tracklet ends of {', '.join(names)}; baselines' noise chosen on {', '.join(fit) if fit else 'the same sequences'}")
    print(comparison_table(errors))
    if args.json:
        from ...host.textfile import write_text_atomic

        write_text_atomic(args.json, json.dumps({"sequences": names, "fit_on": fit or names, "horizons": list(horizons),
                                                 "errors": errors}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
