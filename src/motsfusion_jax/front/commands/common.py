"""What several subcommands share: the KITTI folder option, argparse types, the sensor options, short lists."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

KITTI_ROOT_VARIABLE = "MOTSFUSION_KITTI_ROOT"


def sensor_config(args: argparse.Namespace):
    """The sensors `add_sensor_options` chose."""
    from ...scenes import DepthModel, SensorConfig

    return SensorConfig(depth=DepthModel(kind=args.depth), detections=args.detections, seed=args.seed)


def megabytes(count: float) -> str:
    return f"{count / 1e6:,.0f} MB" if count >= 1e7 else f"{count / 1e6:.1f} MB"


_DEPTH_MAPS = {"stereo": "stereo disparity", "mono": "monocular depth", "lidar": "LiDAR depth", "none": "no depth"}


def announce_render(command: str, scene, config, out, png_compression: int | None = None, scratch: bool = False) -> None:
    """Before a render starts: how much it will write, and where (`scenes.expected_bytes`); ``scratch``: ``out`` is a
    temporary folder, removed at the end."""
    from ...scenes import expected_bytes

    size = expected_bytes(scene, config, png_compression)
    smaller = "" if png_compression == 0 else "; fewer frames write less"
    where = f"the temporary folder {out}, removed at the end" if scratch else str(out)
    print(f"motsfusion-jax {command}: rendering {scene.num_frames} frames of {scene.name} into {where} (about {megabytes(size)}: "
          f"flow and {_DEPTH_MAPS[config.depth.kind]} PNGs, {megabytes(size / scene.num_frames)} a frame{smaller})", flush=True)


def report_scene(stats: dict, out) -> None:
    """What a rendered sequence holds, and where it was written."""
    from ...scenes.write import summary_lines

    for line in summary_lines(stats):
        print(line)
    print(f"wrote {out} (ground truth: {out}/instances_txt/{stats['sequence']}.txt)")


def add_kitti_root(parser: argparse.ArgumentParser) -> None:
    """``--kitti-root``, the KITTI tracking folder (default: `KITTI_ROOT_VARIABLE`)."""
    parser.add_argument("--kitti-root", type=Path, default=None,
                        help=f"KITTI tracking folder with calib/, poses/, label_02/ (default: ${KITTI_ROOT_VARIABLE}; "
                        "docs/data.md says where to get it)")


def kitti_root(args: argparse.Namespace, command: str) -> Path | None:
    """``--kitti-root``, else the environment's ``MOTSFUSION_KITTI_ROOT``; None (and a line saying so) if neither."""
    root = args.kitti_root or os.environ.get(KITTI_ROOT_VARIABLE)
    if not root:
        print(f"motsfusion-jax {command}: give the KITTI tracking folder with --kitti-root DIR or {KITTI_ROOT_VARIABLE}=DIR "
              "(calib/, poses/, label_02/; docs/data.md says where to get it)", file=sys.stderr)
        return None
    return Path(root)


def held_sequences(root: Path) -> list[str]:
    """The sequences a seqmap may name in ``root``: those with ``calib/SEQ.txt`` and ``poses/SEQ.txt``, or with
    ``calib/SEQ.txt`` and 3D detections alone (tracked without poses)."""
    from ...host.sequence import SequenceFolder

    names = {p.stem for p in (root / "calib").glob("*.txt")}
    return sorted(n for n in names if (root / "poses" / f"{n}.txt").is_file() or SequenceFolder(root, n).boxes_only)


def absent_sequences(root: Path, names) -> list[str]:
    """Of ``names``, those ``root`` has nothing of (no calib/ or poses/ file): a wrong name, not a broken sequence."""
    return [name for name in names if not any((root / d / f"{name}.txt").is_file() for d in ("calib", "poses"))]


def missing_sequence(name: str, there: list[str]) -> str:
    """What to say of a sequence ``name`` that is not among ``there``: the sequences there, and the one meant
    (``0017`` for ``17``; for a name not a number, the closest spelling)."""
    import difflib

    if not there:
        return "there are no sequences there"
    if name.isdigit():  # a number names one sequence, written with its leading zeros (no spelling is near another)
        near = [n for n in there if n.isdigit() and int(n) == int(name)]
    else:
        near = difflib.get_close_matches(name, there, n=1)
    said = f"the sequences there: {short_list(there, 12)}"
    return said + (f"; did you mean {near[0]}?" if near else "")


def short_list(names: list[str], shown: int = 4) -> str:
    """``0000, 0001, 0003 and 9 more``."""
    return ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")


def prior_samples(args, command: str, wanted: list[str]):
    """The kept (or newly made) samples of the sequences ``wanted``, or None after saying why not."""
    root = kitti_root(args, command)
    if root is None:
        return None
    missing = [s for s in wanted if not all((root / d / f"{s}.txt").is_file() for d in ("calib", "poses", "label_02"))]
    if not wanted or missing:
        print(f"motsfusion-jax {command}: " + (f"no KITTI sequence {', '.join(missing)} under {root} (need calib/, "
              "poses/, label_02/; see docs/data.md)" if missing else "--seqs names no sequence"), file=sys.stderr)
        return None
    from ...prior.data import collect_samples, samples_folder

    workers = args.workers or min(os.cpu_count() or 1, len(wanted))
    return collect_samples(root, wanted, samples_folder(args.samples), workers)


def add_sample_options(parser: argparse.ArgumentParser, what: str) -> None:
    """The options of a command that reads kept prior samples (eval-prior, export-prior-data)."""
    add_kitti_root(parser)
    parser.add_argument("--seqs", required=True, help=f"comma-separated KITTI sequences {what}")
    parser.add_argument("--workers", type=at_least(1), default=None, help="sequences replayed in parallel processes (default one per core)")
    parser.add_argument("--samples", type=Path, default=None,
                        help="folder of the kept per-sequence samples (default ~/.cache/motsfusion-jax/prior-samples, as train-prior)")


def at_least(minimum: int):
    """An argparse type: an integer >= ``minimum`` (argparse's own message and exit status 2 otherwise)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    return parse


def add_sensor_options(parser: argparse.ArgumentParser, detections: list[str]) -> None:
    """The options of a command that renders a sequence (synth, replay)."""
    parser.add_argument("--depth", choices=["stereo", "lidar", "mono", "none"], default="stereo", help="depth sensor model (default stereo)")
    parser.add_argument("--detections", choices=detections, default="simulated", help="detection source (default simulated)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="sequence folder to write (docs/data.md layout)")
    parser.add_argument("--png-compression", type=int, choices=range(10), metavar="0-9", default=None,
                        help="zlib level of the flow and depth PNGs: 0 writes and decodes fastest (the tracker reads "
                        "faster) for about 2.3 times the disk; default OpenCV's (docs/scenes.md)")


def render_interrupted(args: argparse.Namespace) -> None:
    """What Ctrl-C left of a render (synth, replay): nothing half-written in the sequence folder."""
    print(f"motsfusion-jax {args.command}: interrupted; nothing of this sequence was moved into {args.out} (an earlier "
          f"render of it is unchanged; the partial one is in {args.out}/.rendering-*, removed by the next run)", file=sys.stderr)
