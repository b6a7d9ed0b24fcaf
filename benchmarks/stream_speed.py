"""The streaming tracker against the online mode, on the same frames, alternating in one process.

- ``online mode``: ``track_sequence(seq, "online")`` on the sequence with every input in memory;
- ``online mode from disk``: the same on the sequence folder, its files read as ``track --mode online``
  reads them (what the command costs a frame, once its process has started and compiled);
- ``stream``: `OnlineTracker.step` on each frame's arrays (prepared before the clock starts, as a
  program's camera, detector, flow and depth would hand them over), then `finish`.

The street is written to a scratch folder first (the folder's quantised depth and flow are the inputs of
all three).  Each compiled first (one untimed run each); then ``--repeats`` rounds, each timing all
three, so that the machine's drift falls on each; per-round ratios and medians.  The records are compared too.

    python benchmarks/stream_speed.py [--frames 100] [--repeats 5] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402


def frame_arrays(seq, t: int):
    import numpy as np

    dets, depth = seq.detections(t), seq.depth(t)
    flow = seq.flow_forward(t - 1) if t > 0 else None
    back = seq.flow_backward(t) if t > 0 else None
    nan_where = lambda f: None if f is None else np.where(f.valid[..., None], f.uv, np.nan)
    return (list(dets.masks), dets.class_ids, dets.scores, seq.poses[t]), {
        "boxes": dets.boxes, "depth": None if depth is None else np.where(depth.valid, depth.depth, np.nan),
        "flow": nan_where(flow), "flow_backward": nan_where(back)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=100, help="frames of the synthetic street (default 100)")
    p.add_argument("--repeats", type=int, default=5, help="timed rounds (default 5)")
    add_output_options(p, "stream_speed")
    args = p.parse_args(argv)
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    with tempfile.TemporaryDirectory(prefix="stream-speed-") as root:
        write_sequence(synth_street(num_frames=args.frames), SensorConfig(), root, progress=False)
        report = {"command": command_line(argv), **measure(root, "synth", args.repeats)}
    print(f"{report['frames']} frames: online mode {report['online_median']:.1f} ms/frame in memory, "
          f"{report['online_disk_median']:.1f} from disk; stream {report['stream_median']:.1f} (median per-round ratio "
          f"{report['stream_over_online_median']:.3f} to the online mode in memory, {report['stream_over_online_disk_median']:.3f} "
          f"from disk); identical records: {report['identical_records']}")
    write_report(output_path(args, "stream_speed"), report)
    return 0


def measure(root: str, name: str, repeats: int) -> dict:
    """The three runs' timings on sequence ``name`` of the folder ``root``."""
    from motsfusion_jax import OnlineTracker
    from motsfusion_jax.host.formats.mots import mots_text
    from motsfusion_jax.host.sequence import Sequence, Tracks
    from motsfusion_jax.tracking import load_config, track_sequence

    seq = Sequence.load(root, name).in_memory()
    frames = [frame_arrays(seq, t) for t in range(seq.num_frames)]
    configs = load_config(None)

    def online(sequence) -> str:
        return mots_text(track_sequence(sequence, "online", configs).tracks.to_mots_records())

    def stream() -> str:
        tracker = OnlineTracker(seq.calib, seq.image_size, configs, name=seq.name)
        records = [r for a, k in frames for r in tracker.step(*a, **k)] + tracker.finish()
        return mots_text(Tracks(seq.name, seq.num_frames, tuple(records)).to_mots_records())

    runs = {"online": lambda: online(seq), "stream": stream, "online_disk": lambda: online(Sequence.load(root, name))}
    texts = {run: how() for run, how in runs.items()}  # also compiles each
    times = {run: [] for run in runs}
    for _ in range(repeats):
        for run, how in runs.items():
            start = time.perf_counter()
            how()
            times[run].append(1e3 * (time.perf_counter() - start) / seq.num_frames)
    ratio = lambda base: statistics.median(s / o for s, o in zip(times["stream"], times[base]))
    report = {"frames": seq.num_frames, "identical_records": len(set(texts.values())) == 1}
    for run in runs:
        report[f"{run}_ms_per_frame"] = times[run]
        report[f"{run}_median"] = statistics.median(times[run])
    report["stream_over_online_median"] = ratio("online")
    report["stream_over_online_disk_median"] = ratio("online_disk")
    return report


if __name__ == "__main__":
    raise SystemExit(main())
