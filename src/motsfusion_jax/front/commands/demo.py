"""``motsfusion-jax demo``: every mode on the built-in synthetic street, scored, with pictures."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from .common import at_least, megabytes

#: the street's frames under ``demo --small``
SMALL_FRAMES = 40


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("demo", help="run every mode on the built-in synthetic street, score them, draw pictures",
                            description="Generates the synthetic street (seed 0), tracks it as oracle / 2D / no fill / full / online, "
                            "prints the paper's table and writes results, metrics and pictures.")
    parser.add_argument("--out", type=Path, default=Path("motsfusion-demo"), help="output folder (default ./motsfusion-demo)")
    parser.add_argument("--frames", type=at_least(2), default=None, help=f"frames of the street, at least 2 (default 100; "
                        f"with --small {SMALL_FRAMES})")
    parser.add_argument("--small", action="store_true", help=f"a {SMALL_FRAMES}-frame street rendered into a temporary folder, "
                        "removed at the end: OUT keeps the results, metrics and pictures (a few MB, where the whole demo "
                        "writes about 320 MB, most of it the street's depth and flow in OUT/data)")
    parser.add_argument("--seed", type=int, default=0, help="scene and sensor seed (default 0)")
    parser.add_argument("--no-pictures", action="store_true", help="skip the pictures")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """The main job on the built-in default: every mode on the synthetic street, scored, with pictures."""
    import time

    from ..demo import run_demo, table_rows

    start = time.perf_counter()
    frames = args.frames or (SMALL_FRAMES if args.small else 100)
    with tempfile.TemporaryDirectory(prefix="motsfusion-demo-") as scratch:
        data = Path(scratch) if args.small else None
        metrics = run_demo(args.out, frames=frames, seed=args.seed, pictures=not args.no_pictures, data=data, scratch=args.small)
    print("\n".join(table_rows(metrics)))
    full = metrics["full"].get("merges", {})
    if full:
        print(f"3D merging (full): {full['links']} merges, {full['correct_links']} correct, {full['wrong_links']} wrong; "
              f"{full['gaps_bridged']} of {full['gaps_detected_both_sides']} full-occlusion gaps bridged "
              f"(of {full['gaps']}; the others lack a detection on one side)")
    written = sum(f.stat().st_size for f in Path(args.out).rglob("*") if f.is_file())
    held = "results/MODE/, metrics.json, table.md, pictures/" + ("; the street's data was removed" if args.small else ", data/")
    print(f"wrote {args.out}/ ({held}; {megabytes(written)} in all) in {time.perf_counter() - start:.0f} s")
    return 0


def interrupted(args: argparse.Namespace) -> None:
    """What Ctrl-C left."""
    print(f"motsfusion-jax demo: interrupted; what {args.out} holds is whole but not every file is there: "
          f"run the demo again", file=sys.stderr)
