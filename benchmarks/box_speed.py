"""Tracking from 3D boxes alone, as a user runs it, against AB3DMOT on the same files.

Both in new processes, on the sequences of ``--kitti-root`` as that folder holds
them (calibration, poses, PointRCNN's detections; nothing rendered), runs
alternating so that the machine's drift falls on both:

- ``track``: ``motsfusion-jax track --seq-root KITTI --out O --boxes-out B --workers 1``
  (box evidence, the default mode ``full``): first with an empty compilation cache
  (cold: every program compiled), then ``--repeats`` runs with the cache it filled
  (warm).  Wall time per frame: start-up, reading, every stage, writing.  The stages'
  own seconds come from each sequence's ``details/SEQ.json``.
- ``AB3DMOT``: ``python experiments/ab3dmot.py --ego --thresholds`` (pure-ab-3d-mot with
  AB3DMOT's published settings, both classes), its wall time per frame and its
  ``track`` calls' time per frame.

Per pair of warm runs the ratio of the wall times; medians over the pairs.

    python benchmarks/box_speed.py --kitti-root DIR [--repeats 3] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

TRAINING = "0000,0001,0003,0004,0005,0009,0011,0012,0015,0017,0019,0020"


def frames_of(root: Path, seqs: list[str]) -> int:
    from motsfusion_jax.host.formats.kitti import read_poses

    return sum(len(read_poses(root / "poses" / f"{s}.txt")) for s in seqs)


def track(root: Path, seqmap: Path, scratch: Path, run: str, cache: Path) -> dict:
    """One ``motsfusion-jax track`` process: wall seconds, and the stages' seconds summed over the sequences."""
    out, boxes = scratch / f"out-{run}", scratch / f"boxes-{run}"
    command = [sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(root), "--seqmap", str(seqmap),
               "--out", str(out), "--boxes-out", str(boxes), "--workers", "1"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "MOTSFUSION_CACHE": str(cache)})
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"track failed:\n{done.stderr[-3000:]}")
    stages: dict[str, float] = {}
    for path in sorted((out / "details").glob("*.json")):
        for stage, seconds in json.loads(path.read_text())["seconds"].items():
            stages[stage] = stages.get(stage, 0.0) + seconds
    return {"wall_s": wall, "stages_s": stages, "boxes": {p.name: p.read_bytes() for p in sorted(boxes.glob("*.txt"))}}


def ab3dmot(root: Path, seqs: list[str], scratch: Path, run: str) -> dict:
    """One AB3DMOT process: wall seconds, and its track calls' milliseconds per frame (as it prints them)."""
    command = [sys.executable, str(HERE.parent / "experiments" / "ab3dmot.py"), "--kitti-root", str(root), "--seqs", ",".join(seqs),
               "--out", str(scratch / f"ab3dmot-{run}"), "--ego", "--thresholds"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(HERE.parent / "experiments")})
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"AB3DMOT failed (pip install -e '.[peers]'):\n{done.stderr[-3000:]}")
    return {"wall_s": wall, "track_calls_ms_per_frame": float(re.search(r"([\d.]+) ms/frame", done.stdout).group(1))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti-root", type=Path, required=True, help="KITTI folder with calib/, poses/, detections/pointrcnn/")
    p.add_argument("--seqs", default=TRAINING, help="comma-separated sequences (default the twelve training sequences)")
    p.add_argument("--repeats", type=int, default=3, help="warm runs of each (default 3)")
    add_output_options(p, "box_speed")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    frames = frames_of(args.kitti_root, seqs)
    with tempfile.TemporaryDirectory(prefix="motsfusion-box-speed-") as tmp:
        scratch = Path(tmp)
        seqmap = scratch / "seqmap"
        from motsfusion_jax.host.formats.kitti import read_poses

        seqmap.write_text("".join(f"{s} empty 000000 {len(read_poses(args.kitti_root / 'poses' / f'{s}.txt')) - 1:06d}\n" for s in seqs))
        cache = scratch / "cache"
        cold = track(args.kitti_root, seqmap, scratch, "cold", cache)
        warm, peers = [], []
        for k in range(args.repeats):
            warm.append(track(args.kitti_root, seqmap, scratch, f"warm-{k}", cache))
            peers.append(ab3dmot(args.kitti_root, seqs, scratch, f"{k}"))
    same = all(run["boxes"] == cold["boxes"] for run in warm)
    ms = lambda s: 1e3 * s / frames
    ratios = [w["wall_s"] / a["wall_s"] for w, a in zip(warm, peers)]
    report = {
        "command": command_line(argv), "sequences": seqs, "frames": frames,
        "track_cold_ms_per_frame": ms(cold["wall_s"]),
        "track_warm_ms_per_frame": [ms(w["wall_s"]) for w in warm],
        "track_warm_median_ms_per_frame": statistics.median(ms(w["wall_s"]) for w in warm),
        "track_stages_ms_per_frame": {k: ms(v) for k, v in warm[-1]["stages_s"].items()},
        "ab3dmot_ms_per_frame": [ms(a["wall_s"]) for a in peers],
        "ab3dmot_median_ms_per_frame": statistics.median(ms(a["wall_s"]) for a in peers),
        "ab3dmot_track_calls_ms_per_frame": statistics.median(a["track_calls_ms_per_frame"] for a in peers),
        "warm_over_ab3dmot_median": statistics.median(ratios),
        "identical_result_files": same,
    }
    print(f"{frames} frames: track cold {report['track_cold_ms_per_frame']:.2f} ms/frame, warm median "
          f"{report['track_warm_median_ms_per_frame']:.2f} (stages {', '.join(f'{k} {v:.2f}' for k, v in report['track_stages_ms_per_frame'].items())}); "
          f"AB3DMOT {report['ab3dmot_median_ms_per_frame']:.2f} ms/frame ({report['ab3dmot_track_calls_ms_per_frame']:.2f} in its "
          f"track calls); warm / AB3DMOT {report['warm_over_ab3dmot_median']:.3f}; identical files: {same}")
    write_report(output_path(args, "box_speed"), report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
