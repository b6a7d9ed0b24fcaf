"""``motsfusion-jax synth``: a built-in synthetic scenario (the street, the crowd) rendered into a sequence folder."""

from __future__ import annotations

import argparse
import sys

from .common import add_sensor_options, announce_render, at_least, render_interrupted, report_scene, sensor_config

#: the names of `scenes.synth.SCENARIOS`, here so that the parser imports no NumPy
SCENARIO_NAMES = ("street", "crowd")


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("synth", help="render a built-in synthetic scenario into a sequence folder",
                            description="Render a procedural scenario (no data files; seeded, byte-identical for a seed): "
                                        "the street (cars, vans, a truck, pedestrians) or the crowd (groups of pedestrians "
                                        "crossing and walking beside each other).")
    parser.add_argument("--scenario", choices=SCENARIO_NAMES, default="street", help="what to render (default street)")
    parser.add_argument("--frames", type=at_least(2), default=None,
                        help="number of frames, at least 2 (default 100 for the street, 150 for the crowd)")
    parser.add_argument("--name", default=None, help="sequence name (default synth for the street, crowd for the crowd)")
    add_sensor_options(parser, ["simulated"])
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Render a built-in synthetic scenario into a sequence folder."""
    from ...scenes import write_sequence
    from ...scenes.synth import SCENARIOS

    if args.detections != "simulated":
        print("motsfusion-jax synth: PointRCNN detections exist for the KITTI replay only", file=sys.stderr)
        return 2
    options = {k: v for k, v in (("num_frames", args.frames), ("name", args.name)) if v is not None}
    scene = SCENARIOS[args.scenario](seed=args.seed, **options)
    announce_render("synth", scene, sensor_config(args), args.out, args.png_compression)
    report_scene(write_sequence(scene, sensor_config(args), args.out, png_compression=args.png_compression), args.out)
    return 0


interrupted = render_interrupted
