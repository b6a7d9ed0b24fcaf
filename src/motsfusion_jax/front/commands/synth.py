"""``motsfusion-jax synth``: the built-in synthetic street rendered into a sequence folder."""

from __future__ import annotations

import argparse
import sys

from .common import add_sensor_options, announce_render, at_least, render_interrupted, report_scene, sensor_config


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("synth", help="render the built-in synthetic street into a sequence folder",
                            description="Render the procedural street (no data files; seeded, byte-identical for a seed).")
    parser.add_argument("--frames", type=at_least(2), default=100, help="number of frames, at least 2 (default 100)")
    parser.add_argument("--name", default="synth", help="sequence name (default synth)")
    add_sensor_options(parser, ["simulated"])
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Render the built-in synthetic street into a sequence folder."""
    from ...scenes import synth_street, write_sequence

    if args.detections != "simulated":
        print("motsfusion-jax synth: PointRCNN detections exist for the KITTI replay only", file=sys.stderr)
        return 2
    scene = synth_street(seed=args.seed, num_frames=args.frames, name=args.name)
    announce_render("synth", scene, sensor_config(args), args.out, args.png_compression)
    report_scene(write_sequence(scene, sensor_config(args), args.out, png_compression=args.png_compression), args.out)
    return 0


interrupted = render_interrupted
