"""Tracking a sequence read from disk: where the time goes, with the per-frame inputs decoded ahead in threads or not.

A user's `motsfusion-jax track` reads every frame's flow, backward flow and
disparity PNGs from disk.  This runs `track_sequence` (mode ``full``) on a
replayed sequence folder, alternating the two ways of reading in one process:

- ``ahead``: the default; each per-frame input is decoded in two background
  threads a few frames ahead of the stage reading it (`host.sequence._Ahead`);
- ``in turn``: the same window with nothing read ahead (each file decoded when
  asked for, as a plain reader would).

It reports medians of per-stage wall clock (reading and decoding included),
the decode cost per file kind, and checks that both ways give identical
result files.  One warm-up run first (compilation excluded, reported apart).

    python benchmarks/read_speed.py --seq-root /tmp/motsfusion-experiments/sim-stereo [--seq 0003] [--repeats 3]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from motsfusion_jax.host import sequence as sequence_module
from motsfusion_jax.host.formats.dense import read_depth, read_flow
from motsfusion_jax.host.sequence import Sequence, SequenceFolder
from motsfusion_jax.tracking import load_config, track_sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
from outputs import add_output_options, output_path, write_report  # noqa: E402


def run(root: Path, name: str, ahead: int, configs) -> tuple[dict, float, list]:
    sequence_module._Ahead.AHEAD = ahead
    seq = Sequence.load(root, name)
    start = time.perf_counter()
    result = track_sequence(seq, "full", configs)
    wall = time.perf_counter() - start
    return dict(result.seconds), wall, result.tracks.to_mots_records()


def decode_costs(root: Path, name: str, count: int = 20) -> dict:
    """Median milliseconds to read and decode one file of each per-frame kind."""
    layout = SequenceFolder(root, name)
    out = {}
    for kind, folder in (("flow", layout.flow), ("flow_backward", layout.flow_backward), ("disparity", layout.disparity),
                         ("depth", layout.depth)):
        files = list(SequenceFolder.frame_files(folder).values())[:count]
        if not files:
            continue
        calib = Sequence.load(root, name).calib
        times = []
        for path in files:
            t = time.perf_counter()
            if kind.startswith("flow"):
                read_flow(path)
            else:
                read_depth(path, disparity=kind == "disparity", focal=calib.focal, baseline=calib.baseline)
            times.append(time.perf_counter() - t)
        out[kind] = {"ms": 1e3 * statistics.median(times), "bytes": int(np.median([p.stat().st_size for p in files]))}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seq-root", type=Path, required=True, help="a sequence folder, e.g. from motsfusion-jax replay")
    parser.add_argument("--seq", default="0003")
    parser.add_argument("--repeats", type=int, default=3)
    add_output_options(parser, "read_speed")
    args = parser.parse_args(argv)
    args.out = output_path(args, "read_speed")

    configs = load_config(None)
    default_ahead = sequence_module._Ahead.AHEAD
    t = time.perf_counter()
    run(args.seq_root, args.seq, default_ahead, configs)  # warm-up: compilation
    warm_up = time.perf_counter() - t
    ways = {"ahead": default_ahead, "in turn": 0}
    timings = {way: [] for way in ways}
    records = {}
    for _ in range(args.repeats):
        for way, ahead in ways.items():  # alternating, so that load on the machine hits both alike
            stages, wall, recs = run(args.seq_root, args.seq, ahead, configs)
            timings[way].append({"wall": wall, **stages})
            records[way] = recs
    sequence_module._Ahead.AHEAD = default_ahead
    frames = Sequence.load(args.seq_root, args.seq).num_frames
    medians = {way: {k: statistics.median(r[k] for r in rows) for k in rows[0]} for way, rows in timings.items()}
    report = {
        "command": " ".join(["python", "benchmarks/read_speed.py", *(argv if argv is not None else sys.argv[1:])]),
        "sequence": args.seq, "frames": frames, "repeats": args.repeats, "python": platform.python_version(),
        "warm_up_seconds": warm_up,
        "ms_per_frame": {way: {k: 1e3 * v / frames for k, v in m.items()} for way, m in medians.items()},
        "speed_up_wall": medians["in turn"]["wall"] / medians["ahead"]["wall"],
        "identical_results": records["ahead"] == records["in turn"],
        "decode_ms_per_file": decode_costs(args.seq_root, args.seq),
    }
    for way, m in report["ms_per_frame"].items():
        print(f"{way:>8}: " + ", ".join(f"{k} {v:.1f}" for k, v in m.items()) + " ms/frame")
    print(f"wall speed-up of reading ahead: {report['speed_up_wall']:.2f}x; identical results: {report['identical_results']}")
    print("decode per file: " + ", ".join(f"{k} {v['ms']:.1f} ms ({v['bytes'] / 1e6:.2f} MB)" for k, v in report["decode_ms_per_file"].items()))
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
