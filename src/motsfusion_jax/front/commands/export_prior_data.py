"""``motsfusion-jax export-prior-data``: the tracklet-end samples of replayed KITTI sequences as one .npz."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import add_sample_options, prior_samples


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("export-prior-data", help="write the tracklet-end samples of replayed KITTI sequences as .npz",
                            description="The samples train-prior learns from, for other frameworks: per tracklet end its trusted "
                            "object-centric steps, measured centre and covariance, the built-in prior's features, class, "
                            "direction, sequence, frame and true future centres (docs/motion_prior.md lists the arrays).")
    add_sample_options(parser, "to export")
    parser.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """The tracklet-end samples of some replayed KITTI sequences, with the built-in prior's features, as one .npz."""
    if args.out.suffix != ".npz" or args.out.is_dir():
        print(f"motsfusion-jax export-prior-data: --out {args.out}: give a file name ending in .npz", file=sys.stderr)
        return 2
    names = [s for s in args.seqs.split(",") if s]
    samples = prior_samples(args, "export-prior-data", names)
    if samples is None:
        return 2
    from ...prior.data import export_samples

    n = export_samples(samples, names, args.out)
    print(f"wrote {args.out}: {n} tracklet ends of {len(names)} sequence(s)")
    return 0
