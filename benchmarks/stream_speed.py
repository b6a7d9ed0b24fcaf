"""The streaming tracker against the online mode, on the same frames, alternating in one process.

- ``online mode``: ``track_sequence(seq, "online")`` on the sequence with every input in memory;
- ``online mode from disk``: the same on the sequence folder, its files read as ``track --mode online``
  reads them (what the command costs a frame, once its process has started and compiled);
- ``stream``: `OnlineTracker.step` on each frame's arrays (prepared before the clock starts, as a
  program's camera, detector, flow and depth would hand them over), then `finish`;
- with ``--against CHECKOUT``: that checkout's online mode in memory too (``track_sequence`` of another
  version of the package, imported beside this one as `pipeline_speed.other_version` does), the baseline the
  stream's cost is measured against, and that version's stream where it has one (its ``OnlineTracker``).

The online mode and the stream are one implementation (`tracking.pipeline.OnlineRun`): the stream adds the
checking and copying of each frame's arrays.  The street is written to a scratch folder first (the folder's
quantised depth and flow are the inputs of all of them).  Each compiled first (one untimed run each); then
``--repeats`` rounds, each timing every run, so that the machine's drift falls on each; per-round ratios and
medians.  The records are compared too.

    python benchmarks/stream_speed.py [--frames 100] [--repeats 5] [--against CHECKOUT] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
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
    p.add_argument("--against", type=Path, help="a checkout of another version (e.g. git worktree add /tmp/old HEAD~1): its "
                   "online mode is timed beside this one's")
    add_output_options(p, "stream_speed")
    args = p.parse_args(argv)
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    with tempfile.TemporaryDirectory(prefix="stream-speed-") as root:
        write_sequence(synth_street(num_frames=args.frames), SensorConfig(), root, progress=False)
        report = {"command": command_line(argv), **measure(root, "synth", args.repeats, args.against)}
    print(f"{report['frames']} frames: online mode {report['online_median']:.1f} ms/frame in memory, "
          f"{report['online_disk_median']:.1f} from disk; stream {report['stream_median']:.1f} (median per-round ratio "
          f"{report['stream_over_online_median']:.3f} to the online mode in memory, {report['stream_over_online_disk_median']:.3f} "
          f"from disk); identical records: {report['identical_records']}; a step {report['step_ms']['median']:.1f} ms (90 % under "
          f"{report['step_ms']['p90']:.1f}, at most {report['step_ms']['max']:.1f}), a record {report['delay_frames']} frames after its frame")
    if args.against is not None:
        print(f"against {args.against}: its online mode {report['against_online_median']:.1f} ms/frame in memory; the stream over it "
              f"{report['stream_over_against_online_median']:.3f} (median of the per-round ratios, range "
              f"{min(report['stream_over_against_online']):.3f} to {max(report['stream_over_against_online']):.3f})")
        if "against_stream_median" in report:
            print(f"against {args.against}: its stream {report['against_stream_median']:.1f} ms/frame; this stream over it "
                  f"{report['stream_over_against_stream_median']:.3f}")
    write_report(output_path(args, "stream_speed"), report)
    return 0


def measure(root: str, name: str, repeats: int, against: Path | None = None) -> dict:
    """The runs' timings on sequence ``name`` of the folder ``root``."""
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
    if against is not None:
        from pipeline_speed import other_version

        other = other_version(against)
        import importlib

        other_seq = importlib.import_module("motsfusion_against.host.sequence").Sequence.load(root, name).in_memory()
        other_configs = other["tracking"].load_config(None)
        runs["against_online"] = lambda: mots_text(other["tracking"].track_sequence(other_seq, "online", other_configs).tracks.to_mots_records())
        other_stream = getattr(importlib.import_module("motsfusion_against"), "OnlineTracker", None)
        if other_stream is not None:  # that version's streaming tracker, fed the same frames
            other_tracks = importlib.import_module("motsfusion_against.host.sequence").Tracks

            def against_stream() -> str:
                tracker = other_stream(other_seq.calib, other_seq.image_size, other_configs, name=seq.name)
                records = [r for a, k in frames for r in tracker.step(*a, **k)] + tracker.finish()
                return mots_text(other_tracks(seq.name, seq.num_frames, tuple(records)).to_mots_records())

            runs["against_stream"] = against_stream
    texts = {run: how() for run, how in runs.items()}  # also compiles each
    times = {run: [] for run in runs}
    for _ in range(repeats):
        for run, how in runs.items():
            start = time.perf_counter()
            how()
            times[run].append(1e3 * (time.perf_counter() - start) / seq.num_frames)
    ratio = lambda base: statistics.median(s / o for s, o in zip(times["stream"], times[base]))
    # the latency of each step (what a live camera waits a frame), one more pass, and the frames a record waits
    tracker = OnlineTracker(seq.calib, seq.image_size, configs, name=seq.name)
    steps = []
    for a, k in frames:
        start = time.perf_counter()
        tracker.step(*a, **k)
        steps.append(1e3 * (time.perf_counter() - start))
    tracker.finish()
    ordered = sorted(steps)
    report = {"frames": seq.num_frames, "identical_records": len(set(texts.values())) == 1, "delay_frames": tracker.delay,
              "step_ms": {"median": statistics.median(steps), "p90": ordered[int(0.9 * (len(ordered) - 1))], "max": ordered[-1]}}
    for run in runs:
        report[f"{run}_ms_per_frame"] = times[run]
        report[f"{run}_median"] = statistics.median(times[run])
    report["stream_over_online_median"] = ratio("online")
    report["stream_over_online_disk_median"] = ratio("online_disk")
    if against is not None:
        done = subprocess.run(["git", "-C", str(against), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        report["against_version"] = done.stdout.strip() if done.returncode == 0 else "another checkout"
        report["stream_over_against_online"] = [s / o for s, o in zip(times["stream"], times["against_online"])]
        report["stream_over_against_online_median"] = ratio("against_online")
        if "against_stream" in times:
            report["stream_over_against_stream"] = [s / o for s, o in zip(times["stream"], times["against_stream"])]
            report["stream_over_against_stream_median"] = ratio("against_stream")
    return report


if __name__ == "__main__":
    raise SystemExit(main())
