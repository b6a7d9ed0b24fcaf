"""``motsfusion-jax plot``: pictures of a result folder (overlays, a video, the bird's-eye tracks, reconstructions)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("plot", help="draw overlays, bird's-eye tracks and reconstructions for a result folder",
                            description="Draw a result folder of track: per-frame mask overlays (PNG and a video), the bird's-eye "
                            "view of the tracks (needs details/SEQ.json), and optionally the longest tracklets' reconstructions.")
    parser.add_argument("--seq-root", type=Path, required=True, help="the sequence folder that was tracked")
    parser.add_argument("--results", type=Path, required=True, help="result folder (SEQ.txt and details/SEQ.json from track)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the pictures and the video")
    parser.add_argument("--seq", action="append", help="only this sequence (repeatable)")
    parser.add_argument("--reconstruct", type=int, metavar="N", default=0,
                        help="also draw the N longest tracklets' dynamic reconstructions (re-runs stages 1 and 3)")
    parser.add_argument("--no-video", action="store_true", help="no video (H.264 MP4 where OpenCV can encode it, else VP8 WebM)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Pictures of a result folder: overlays (PNG, a video), bird's-eye tracks, and optionally reconstructions."""
    from ...host.errors import FormatError
    from .. import plots

    try:
        written = plots.plot_results(args.seq_root, args.results, args.out, args.seq, video=not args.no_video,
                                     say=lambda line: print(line, file=sys.stderr))
        if args.reconstruct:
            written += plots.reconstructions(args.seq_root, args.results, args.out, args.seq, args.reconstruct)
    except (FormatError, ValueError) as err:
        print(f"motsfusion-jax plot: {err}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0
