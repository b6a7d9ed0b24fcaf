"""The streaming tracker against the online mode, on the same frames held in memory, alternating in one process.

- ``online mode``: ``track_sequence(seq, "online")`` on the sequence with every input in memory;
- ``stream``: `OnlineTracker.step` on each frame's arrays (prepared before the clock starts, as a
  program's camera, detector, flow and depth would hand them over), then `finish`.

Both compiled first (one untimed run each); then ``--repeats`` rounds, each timing both, so that
the machine's drift falls on both; per-round ratios and medians.  The records are compared too.

    python benchmarks/stream_speed.py [--frames 100] [--repeats 5] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import statistics
import sys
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
    from motsfusion_jax import OnlineTracker
    from motsfusion_jax.host.formats.mots import mots_text
    from motsfusion_jax.host.sequence import Tracks
    from motsfusion_jax.scenes import SensorConfig, generate, synth_street
    from motsfusion_jax.tracking import load_config, track_sequence

    seq = generate(synth_street(num_frames=args.frames), SensorConfig())[0].in_memory()
    frames = [frame_arrays(seq, t) for t in range(seq.num_frames)]
    configs = load_config(None)

    def online() -> str:
        return mots_text(track_sequence(seq, "online", configs).tracks.to_mots_records())

    def stream() -> str:
        tracker = OnlineTracker(seq.calib, seq.image_size, configs, name=seq.name)
        records = [r for a, k in frames for r in tracker.step(*a, **k)] + tracker.finish()
        return mots_text(Tracks(seq.name, seq.num_frames, tuple(records)).to_mots_records())

    same = online() == stream()  # also compiles both
    times = {"online": [], "stream": []}
    for _ in range(args.repeats):
        for name, run in (("online", online), ("stream", stream)):
            start = time.perf_counter()
            run()
            times[name].append(1e3 * (time.perf_counter() - start) / seq.num_frames)
    ratios = [s / o for s, o in zip(times["stream"], times["online"])]
    report = {"command": command_line(argv), "frames": seq.num_frames, "identical_records": same,
              "online_ms_per_frame": times["online"], "stream_ms_per_frame": times["stream"],
              "online_median": statistics.median(times["online"]), "stream_median": statistics.median(times["stream"]),
              "stream_over_online_median": statistics.median(ratios)}
    print(f"{seq.num_frames} frames: online mode {report['online_median']:.1f} ms/frame, stream {report['stream_median']:.1f} "
          f"(ratio per round, median {report['stream_over_online_median']:.3f}); identical records: {same}")
    write_report(output_path(args, "stream_speed"), report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
