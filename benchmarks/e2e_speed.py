"""End to end from disk: `track --mode full` against decoding its inputs, and `replay` against rendering.

The tracker, on one sequence of a replayed sequence folder, side by side in one run:

- ``decode``: read and decode every input `track` reads (each frame's forward flow, backward flow
  and disparity or depth PNG, and the detections file), one file after another in this process
  (the floor a tracker that decodes everything reaches on one core), and the same in two threads
  (the floor on this machine's two cores; `track` decodes in two threads ahead of its stages);
- ``track``: ``motsfusion-jax track --mode full --workers 1`` on that sequence in a new process, as
  a user runs it: the first run with the compilation cache as it is, then ``--repeats`` more
  (warm cache); wall time, and the stages' own seconds from ``details/SEQ.json``;
- ``in memory``: the first ``--memory-frames`` frames decoded into memory first, then
  `track_sequence` (full) twice in this process, the second's stage timings (compiled, nothing
  to read).

With ``--kitti-root`` also `replay` of frames ``--replay-frames`` of the same KITTI sequence (or ``--replay-seq``):
rendering only (every sensor's output of every frame, nothing encoded) against `write_sequence`
(render, encode the PNGs in threads, write, move into place), wall and CPU per frame and bytes
per frame.

    python benchmarks/e2e_speed.py --seq-root /tmp/motsfusion-experiments/sim-stereo --seq 0001 --kitti-root DIR [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402


def input_files(root: Path, name: str) -> list[tuple[str, Path]]:
    """Every per-frame file `track --mode full` reads, as (kind, path)."""
    from motsfusion_jax.host.sequence import SequenceFolder

    layout = SequenceFolder(root, name)
    files = []
    for kind, folder in (("flow", layout.flow), ("flow", layout.flow_backward), ("disparity", layout.disparity),
                         ("depth", layout.depth)):
        files += [(kind, path) for _, path in sorted(SequenceFolder.frame_files(folder).items())]
    return files


def decode(root: Path, name: str, threads: int) -> dict:
    """Wall and CPU seconds to read and decode every input of the sequence, in ``threads`` threads."""
    from motsfusion_jax.host.formats.dense import read_depth, read_flow
    from motsfusion_jax.host.formats.mots import read_detections_txt
    from motsfusion_jax.host.sequence import Sequence, SequenceFolder

    seq = Sequence.load(root, name)
    calib = seq.calib

    def one(item):
        kind, path = item
        if kind == "flow":
            read_flow(path)
        else:
            read_depth(path, disparity=kind == "disparity", focal=calib.focal, baseline=calib.baseline)

    files = input_files(root, name)
    start, cpu = time.perf_counter(), time.process_time()
    read_detections_txt(SequenceFolder(root, name).detections, image_size=seq.image_size, num_frames=seq.num_frames)
    if threads == 1:
        for item in files:
            one(item)
    else:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(one, files))
    return {"wall_s": time.perf_counter() - start, "cpu_s": time.process_time() - cpu, "files": len(files),
            "bytes": sum(path.stat().st_size for _, path in files)}


def track_command(root: Path, name: str, frames: int, scratch: Path, run: int) -> dict:
    """``motsfusion-jax track --mode full`` on one sequence in a new process: wall and the stages' seconds."""
    seqmap = scratch / "one.seqmap"
    seqmap.write_text(f"{name} empty 000000 {frames - 1:06d}\n")
    out = scratch / f"track-{run}"
    command = [sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(root), "--seqmap", str(seqmap),
               "--out", str(out), "--mode", "full", "--workers", "1"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"track failed:\n{done.stderr[-3000:]}")
    stages = json.loads((out / "details" / f"{name}.json").read_text())["seconds"]
    return {"wall_s": wall, "stages_s": stages, "result": (out / f"{name}.txt").read_bytes()}


def in_memory(root: Path, name: str, frames: int) -> dict:
    """Stage seconds of `track_sequence` (full) on the first ``frames`` frames held in memory, compiled."""
    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.tracking import load_config, track_sequence

    seq = Sequence.load(root, name)
    n = min(frames, seq.num_frames)
    held = Sequence.from_arrays(
        name, seq.calib, seq.poses[:n], seq.image_size,
        detections=[seq.detections(t) for t in range(n)],
        flow_forward=[seq.flow_forward(t) if t < n - 1 else None for t in range(n)],
        flow_backward=[seq.flow_backward(t) for t in range(n)],
        depth=[seq.depth(t) for t in range(n)],
    )
    configs = load_config(None)
    track_sequence(held, "full", configs)  # compilation
    return {"frames": n, "stages_s": dict(track_sequence(held, "full", configs).seconds)}


def replay(kitti_root: Path, name: str, frames: str, scratch: Path) -> dict:
    """`replay`'s rendering alone against the whole `write_sequence`, on the same frames."""
    from motsfusion_jax.host.formats.kitti import read_poses
    from motsfusion_jax.scenes import SensorConfig, replay_kitti, write_sequence
    from motsfusion_jax.scenes.generate import SceneSource
    from motsfusion_jax.scenes.replay import parse_frame_range

    scene = replay_kitti(kitti_root, name, frames=parse_frame_range(frames, len(read_poses(kitti_root / "poses" / f"{name}.txt"))))
    source = SceneSource(scene, SensorConfig(), kitti_root)
    start, cpu = time.perf_counter(), time.process_time()
    for t in range(scene.num_frames):
        source.render(t), source.detections(t), source.depth(t), source.flow_forward(t), source.flow_backward(t)
        source.mots_records(t), source.tracking_labels(t)
    render = {"wall_s": time.perf_counter() - start, "cpu_s": time.process_time() - cpu}
    stats = write_sequence(scene, SensorConfig(), scratch / "replay", kitti_root=kitti_root, progress=False)
    return {"frames": scene.num_frames, "render_only": render,
            "render_encode_write": {"wall_s": stats["seconds"], "cpu_s": stats["cpu_seconds"], "bytes": stats["bytes"]}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seq-root", type=Path, required=True, help="a sequence folder, e.g. from motsfusion-jax replay")
    parser.add_argument("--seq", default="0001", help="the sequence (default 0001)")
    parser.add_argument("--repeats", type=int, default=2, help="warm track runs after the first (default 2)")
    parser.add_argument("--memory-frames", type=int, default=100, help="frames held in memory for the stage timings (default 100)")
    parser.add_argument("--kitti-root", type=Path, help="also time replay of the same KITTI sequence")
    parser.add_argument("--replay-seq", help="the KITTI sequence of the replay timing (default --seq)")
    parser.add_argument("--replay-frames", default="0:50", help="frame range A:B of the replay timing (default 0:50)")
    add_output_options(parser, "e2e_speed")
    args = parser.parse_args(argv)
    out_path = output_path(args, "e2e_speed")
    args.replay_seq = args.replay_seq or args.seq
    if args.kitti_root is not None and not (args.kitti_root / "poses" / f"{args.replay_seq}.txt").is_file():
        parser.error(f"no KITTI sequence {args.replay_seq} under {args.kitti_root} (use --replay-seq)")
    from motsfusion_jax.host.sequence import Sequence

    frames = Sequence.load(args.seq_root, args.seq).num_frames
    per_frame = lambda seconds: 1e3 * seconds / frames  # noqa: E731
    report = {"command": command_line(argv), "sequence": args.seq, "frames": frames}
    with tempfile.TemporaryDirectory(prefix="motsfusion-e2e-") as scratch:
        scratch = Path(scratch)
        print(f"decoding every input of {args.seq} ({frames} frames) ...", flush=True)
        report["decode"] = {"one_thread": decode(args.seq_root, args.seq, 1), "two_threads": decode(args.seq_root, args.seq, 2)}
        runs = []
        for run in range(1 + args.repeats):
            print(f"track --mode full, run {run + 1} of {1 + args.repeats} ...", flush=True)
            runs.append(track_command(args.seq_root, args.seq, frames, scratch, run))
        warm = [r["wall_s"] for r in runs[1:]] or [runs[0]["wall_s"]]
        report["track"] = {"first_wall_s": runs[0]["wall_s"], "warm_wall_s": warm, "warm_median_wall_s": statistics.median(warm),
                           "stages_s_last_run": runs[-1]["stages_s"],
                           "identical_results": all(r["result"] == runs[0]["result"] for r in runs)}
        print(f"stages in memory, first {args.memory_frames} frames ...", flush=True)
        report["in_memory"] = in_memory(args.seq_root, args.seq, args.memory_frames)
        if args.kitti_root is not None:
            print(f"replay {args.replay_seq} frames {args.replay_frames}: render only, then render + encode + write ...", flush=True)
            report["replay"] = {"sequence": args.replay_seq, **replay(args.kitti_root, args.replay_seq, args.replay_frames, scratch)}
    d1, d2, tr = report["decode"]["one_thread"], report["decode"]["two_threads"], report["track"]
    mem = report["in_memory"]
    report["ms_per_frame"] = {
        "decode_one_thread": per_frame(d1["wall_s"]), "decode_two_threads": per_frame(d2["wall_s"]),
        "track_first": per_frame(tr["first_wall_s"]), "track_warm": per_frame(tr["warm_median_wall_s"]),
        "track_stages_from_disk": per_frame(sum(tr["stages_s_last_run"].values())),
        "stages_in_memory": 1e3 * sum(mem["stages_s"].values()) / mem["frames"],
    }
    report["track_warm_over_decode_one_thread"] = tr["warm_median_wall_s"] / d1["wall_s"]
    report["track_warm_over_decode_two_threads"] = tr["warm_median_wall_s"] / d2["wall_s"]
    m = report["ms_per_frame"]
    print(f"{args.seq}, {frames} frames, ms/frame: decode {m['decode_one_thread']:.1f} (one thread) / {m['decode_two_threads']:.1f} "
          f"(two); track warm {m['track_warm']:.1f} (first run {m['track_first']:.1f}; its stages {m['track_stages_from_disk']:.1f}); "
          f"stages in memory {m['stages_in_memory']:.1f}")
    print(f"track warm / decode: {report['track_warm_over_decode_one_thread']:.2f}x (one thread), "
          f"{report['track_warm_over_decode_two_threads']:.2f}x (two threads); identical results: {tr['identical_results']}")
    if "replay" in report:
        r = report["replay"]
        n = r["frames"]
        print(f"replay, {n} frames, s/frame: render only {r['render_only']['wall_s'] / n:.3f} wall / {r['render_only']['cpu_s'] / n:.3f} CPU; "
              f"render + encode + write {r['render_encode_write']['wall_s'] / n:.3f} / {r['render_encode_write']['cpu_s'] / n:.3f}, "
              f"{r['render_encode_write']['bytes'] / 1e6 / n:.2f} MB/frame")
    write_report(out_path, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
