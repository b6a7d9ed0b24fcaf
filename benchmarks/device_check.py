"""The tracker on whatever JAX backend is present (CPU, CUDA GPU), checked against the CPU.

On the default JAX device (``jax.default_backend()``; ``pip install -e '.[cuda]'`` for NVIDIA GPUs):

1. the batched se(2) fit (`core.fit_se2`, fit_speed.py's pairs tiled to each size), plain and
   stereo-whitened objectives: microseconds per pair at each of ``--pairs`` (median of
   ``--repeats`` runs after a compiling one; inputs already on the device);
2. the LOF filter (`core.lof_inlier_mask`, lof_speed.py's street point sets, the device's own
   neighbour selection): milliseconds per chunk;
3. the tracker (``full`` mode) on KITTI replay 0001 frames 0-100 (the synthetic street without
   a KITTI folder: ``--kitti-root`` or ``$MOTSFUSION_KITTI_ROOT``), rendered to a scratch folder and read back into memory: ms per frame per
   stage (median of ``--repeats``), the result scored with TrackEval's metrics.

On an accelerator, step 3 runs again in a CPU-only process (``JAX_PLATFORMS=cpu``) and the two
results are compared record by record and metric by metric; float32 reductions are ordered
differently on a GPU, so a differing record is reported with its count rather than hidden.

    python benchmarks/device_check.py [--pairs 10000,100000,1000000] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

METRICS = ("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")


def fit_timings(sizes: list[int], repeats: int, seed: int = 0) -> dict:
    """Microseconds per pair of `fit_se2` at each size, plain and whitened."""
    import jax.numpy as jnp
    from fit_speed import information_matrices, make_pairs, time_batched

    from motsfusion_jax.core import fit_se2

    base = min(max(sizes), 10_000)
    src, dst, valid, _, _, cameras = make_pairs(base, seed)
    info = information_matrices(src, dst, valid, cameras)
    out = {}
    for n in sizes:
        reps = -(-n // base)
        tile = lambda a: jnp.tile(jnp.asarray(a), (reps,) + (1,) * (a.ndim - 1))[:n]
        s, d, v = tile(src.astype(np.float32)), tile(dst.astype(np.float32)), tile(valid)
        w = tile(info.astype(np.float32))
        row = {}
        for name, options in (("plain", {}), ("whitened", {"information": w})):
            median_s, _ = time_batched(lambda: fit_se2(s, d, v, **options).transform.pose, repeats)
            row[f"{name}_us_per_pair"] = 1e6 * median_s / n
        out[str(n)] = row
        print(f"  fit_se2, {n:>8} pairs: plain {row['plain_us_per_pair']:.3f} us/pair, whitened "
              f"{row['whitened_us_per_pair']:.3f} us/pair", flush=True)
        del s, d, v, w
    return out


def lof_timing(frames: int, repeats: int) -> dict:
    import jax
    from lof_speed import street_sets

    from motsfusion_jax.core import lof_inlier_mask
    from motsfusion_jax.tracking import FusionConfig

    config = FusionConfig()
    src, dst, valid = street_sets(frames, config)
    run = lambda: [lof_inlier_mask(s, d, v, **config.lof.keywords()) for s, d, v in zip(src, dst, valid)]
    jax.block_until_ready(run())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run())
        times.append((time.perf_counter() - start) / len(src))
    ms = 1e3 * float(np.median(times))
    print(f"  LOF filter: {ms:.2f} ms per chunk of {src.shape[1]} point sets ({len(src)} chunks)", flush=True)
    return {"ms_per_chunk": ms, "chunks": int(len(src)), "sets_per_chunk": int(src.shape[1])}


def tracker_run(kitti_root: Path, seq_name: str, frames: str, repeats: int, work: Path) -> dict:
    """Render the sequence into ``work`` (once), track it ``1 + repeats`` times, score the last result."""
    import jax

    from motsfusion_jax.evaluation import evaluate_mots
    from motsfusion_jax.host.formats.kitti import read_poses
    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.scenes import SensorConfig, replay_kitti, synth_street, write_sequence
    from motsfusion_jax.scenes.replay import parse_frame_range
    from motsfusion_jax.tracking import load_config, track_sequence

    root = work / "sequence"
    if kitti_root and (kitti_root / "poses" / f"{seq_name}.txt").is_file():
        span = parse_frame_range(frames, len(read_poses(kitti_root / "poses" / f"{seq_name}.txt")))
        scene, source = replay_kitti(kitti_root, seq_name, frames=span), f"KITTI replay {seq_name} frames {span[0]}-{span[1]}"
    else:
        scene, source = synth_street(seed=0, num_frames=int(frames.split(":")[1]) - int(frames.split(":")[0])), \
            "synthetic street (no KITTI folder found)"
    if not (root / "generator" / f"{scene.name}.json").is_file():
        write_sequence(scene, SensorConfig(), root, kitti_root=kitti_root if kitti_root and kitti_root.is_dir() else None, progress=False)
    seq = Sequence.load(root, scene.name).in_memory()
    configs = load_config(None)
    start = time.perf_counter()
    result = track_sequence(seq, "full", configs, cache={})
    first = time.perf_counter() - start
    runs = [track_sequence(seq, "full", configs, cache={}) for _ in range(repeats)]
    per_stage = {k: 1e3 * float(np.median([r.seconds[k] for r in runs])) / seq.num_frames for k in result.seconds}
    results = work / f"results-{jax.default_backend()}"
    runs[-1].tracks.write_mots(results / f"{scene.name}.txt")
    scores = evaluate_mots(root, results, sequences=[scene.name])["per_class"]
    total = sum(per_stage.values())
    print(f"  tracker on {source}: {total:.1f} ms/frame ({', '.join(f'{k} {v:.1f}' for k, v in per_stage.items())}); "
          f"first run with compilation {first:.1f} s", flush=True)
    return {
        "source": source, "frames": seq.num_frames, "backend": jax.default_backend(),
        "ms_per_frame": per_stage, "total_ms_per_frame": total, "first_run_seconds": first,
        "metrics": {c: {m: scores[c][m] for m in METRICS} for c in scores},
        "records": sorted([r.frame, r.track_id, r.rle] for r in runs[-1].tracks.records),
    }


def compare(device: dict, cpu: dict) -> dict:
    a = {tuple(r) for r in device["records"]}
    b = {tuple(r) for r in cpu["records"]}
    metric_diff = {c: {m: device["metrics"][c][m] - cpu["metrics"][c][m] for m in METRICS} for c in device["metrics"]}
    return {"records": [len(a), len(b)], "identical_records": len(a & b), "only_on_device": len(a - b),
            "only_on_cpu": len(b - a), "metric_differences": metric_diff,
            "identical_metrics": all(v == 0 for c in metric_diff.values() for v in c.values())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", help="fit sizes, comma-separated (default 10000,100000,1000000 on an accelerator, "
                   "10000,100000 on the CPU)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--lof-frames", type=int, default=40, help="street frames for the LOF point sets (default 40)")
    p.add_argument("--kitti-root", type=Path, default=os.environ.get("MOTSFUSION_KITTI_ROOT"),
                   help="KITTI tracking folder (default $MOTSFUSION_KITTI_ROOT; without one: the synthetic street only)")
    p.add_argument("--seq", default="0001")
    p.add_argument("--frames", default="0:100", help="frame range A:B of the replay (default 0:100)")
    p.add_argument("--work", type=Path, help="scratch folder for the rendered sequence (default: a temporary one)")
    p.add_argument("--compare", choices=("auto", "always"), default="auto",
                   help="auto: the CPU reference run on an accelerator only; always: also on the CPU (checks the comparison)")
    p.add_argument("--tracker-only", action="store_true", help=argparse.SUPPRESS)  # the CPU reference run
    add_output_options(p, "device_check")
    args = p.parse_args(argv)
    args.out = output_path(args, "device_check")

    import jax

    backend = jax.default_backend()
    with tempfile.TemporaryDirectory(prefix="motsfusion-device-") as scratch:
        work = args.work or Path(scratch)
        if args.tracker_only:
            report = tracker_run(args.kitti_root, args.seq, args.frames, args.repeats, work)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(report) + "\n")
            return 0
        sizes = [int(s) for s in (args.pairs or ("10000,100000" if backend == "cpu" else "10000,100000,1000000")).split(",")]
        device = jax.devices()[0]
        print(f"JAX {jax.__version__}, backend {backend}, device {device.device_kind}", flush=True)
        report = {"backend": backend, "device": device.device_kind, "jax_version": jax.__version__,
                  "fit": fit_timings(sizes, args.repeats), "lof": lof_timing(args.lof_frames, args.repeats)}
        tracker = tracker_run(args.kitti_root, args.seq, args.frames, args.repeats, work)
        if backend != "cpu" or args.compare == "always":
            print("  the same tracker run on the CPU (JAX_PLATFORMS=cpu) ...", flush=True)
            reference = work / "cpu.json"
            done = subprocess.run([sys.executable, __file__, "--tracker-only", "--repeats", str(args.repeats),
                                   *(["--kitti-root", str(args.kitti_root)] if args.kitti_root else []),
                                   "--seq", args.seq, "--frames", args.frames,
                                   "--work", str(work), "--out", str(reference)],
                                  env={**os.environ, "JAX_PLATFORMS": "cpu"})
            if done.returncode != 0:
                raise SystemExit(f"the CPU reference run failed (exit {done.returncode})")
            cpu = json.loads(reference.read_text())
            report["cpu_tracker"] = {k: v for k, v in cpu.items() if k != "records"}
            report["comparison"] = compare(tracker, cpu)
            c = report["comparison"]
            print(f"  against the CPU: {c['identical_records']} of {c['records'][0]} records identical, "
                  f"metrics {'identical' if c['identical_metrics'] else c['metric_differences']}; "
                  f"tracker {cpu['total_ms_per_frame']:.1f} ms/frame on the CPU, "
                  f"{cpu['total_ms_per_frame'] / tracker['total_ms_per_frame']:.2f}x", flush=True)
        else:
            report["comparison"] = None  # no accelerator: the CPU is the reference itself
            print("  no accelerator: nothing to compare against the CPU", flush=True)
        report["tracker"] = {k: v for k, v in tracker.items() if k != "records"}
    report["command"] = command_line(argv)
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
