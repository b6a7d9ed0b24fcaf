"""``motsfusion-jax replay``: a real KITTI sequence's trajectories, occlusions and ego-motion rendered into a sequence folder."""

from __future__ import annotations

import argparse
import sys

from .common import (add_kitti_root, add_sensor_options, announce_render, kitti_root, missing_sequence, render_interrupted, report_scene,
                     sensor_config)


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("replay", help="render a real KITTI sequence (labels, poses, calibration) into a sequence folder",
                            description="Replay the real trajectories, occlusions and ego-motion of a KITTI sequence.")
    add_kitti_root(parser)
    parser.add_argument("--seq", required=True, help="sequence, e.g. 0001")
    parser.add_argument("--frames", help="frame range A:B (B exclusive), default all")
    add_sensor_options(parser, ["simulated", "pointrcnn"])
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Render a real KITTI sequence's trajectories into a sequence folder."""
    from ...host.errors import FormatError
    from ...host.formats.kitti import read_poses
    from ...scenes import replay_kitti, write_sequence
    from ...scenes.replay import parse_frame_range

    root = kitti_root(args, "replay")
    if root is None:
        return 2
    poses = root / "poses" / f"{args.seq}.txt"
    if not poses.is_file():
        there = sorted(p.stem for p in (root / "poses").glob("*.txt"))
        print(f"motsfusion-jax replay: no sequence {args.seq} under {root} ({poses} is missing; "
              f"{missing_sequence(args.seq, there)})", file=sys.stderr)
        return 2
    try:
        frames = parse_frame_range(args.frames, len(read_poses(poses)))
        scene = replay_kitti(root, args.seq, frames=frames)
        announce_render("replay", scene, sensor_config(args), args.out, args.png_compression)
        stats = write_sequence(scene, sensor_config(args), args.out, kitti_root=root, png_compression=args.png_compression)
    except (FormatError, ValueError) as err:
        print(f"motsfusion-jax replay: {err}", file=sys.stderr)
        return 2
    report_scene(stats, args.out)
    return 0


interrupted = render_interrupted
