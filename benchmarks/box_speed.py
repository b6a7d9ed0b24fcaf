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

- ``PC3T`` (with ``--pc3t-code DIR``, a checkout of hailanyi/3D-Multi-Object-Tracker):
  ``experiments/pc3t.py``'s runner in its global mode with its shipped PointRCNN
  settings, both classes, in a process of its own.

Each process's CPU seconds (user + system, from the operating system's accounting of
the finished child) per frame beside its wall time. Per round of warm runs the ratio
of the wall times and of the CPU times; medians over the rounds.

    python benchmarks/box_speed.py --kitti-root DIR [--pc3t-code DIR] [--repeats 3] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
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


def timed_process(command: list[str], **kwargs) -> tuple[subprocess.CompletedProcess, float, float]:
    """Run ``command`` to its end: the finished process, its wall seconds and its CPU seconds (user + system)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, **kwargs)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return done, wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def pc3t(code: Path, root: Path, seqs: list[str], scratch: Path, run: str) -> dict:
    """One PC3T process (global mode, shipped settings, both classes): wall and CPU seconds."""
    script = ("import sys, pathlib, pc3t; pc3t.track_folder(pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), "
              "sys.argv[3].split(','), 'global', pathlib.Path(sys.argv[4]))")
    done, wall, cpu = timed_process([sys.executable, "-c", script, str(code), str(root), ",".join(seqs), str(scratch / f"pc3t-{run}")],
                                    env={**os.environ, "PYTHONPATH": str(HERE.parent / "experiments")})
    if done.returncode != 0:
        raise SystemExit(f"PC3T failed (pip install -e '.[peers]', and --pc3t-code a checkout):\n{done.stderr[-3000:]}")
    return {"wall_s": wall, "cpu_s": cpu}


def track(root: Path, seqmap: Path, scratch: Path, run: str, cache: Path) -> dict:
    """One ``motsfusion-jax track`` process: wall seconds, and the stages' seconds summed over the sequences."""
    out, boxes = scratch / f"out-{run}", scratch / f"boxes-{run}"
    command = [sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(root), "--seqmap", str(seqmap),
               "--out", str(out), "--boxes-out", str(boxes), "--workers", "1"]
    done, wall, cpu = timed_process(command, env={**os.environ, "MOTSFUSION_CACHE": str(cache)})
    if done.returncode != 0:
        raise SystemExit(f"track failed:\n{done.stderr[-3000:]}")
    stages: dict[str, float] = {}
    for path in sorted((out / "details").glob("*.json")):
        for stage, seconds in json.loads(path.read_text())["seconds"].items():
            stages[stage] = stages.get(stage, 0.0) + seconds
    return {"wall_s": wall, "cpu_s": cpu, "stages_s": stages, "boxes": {p.name: p.read_bytes() for p in sorted(boxes.glob("*.txt"))}}


def ab3dmot(root: Path, seqs: list[str], scratch: Path, run: str) -> dict:
    """One AB3DMOT process: wall seconds, and its track calls' milliseconds per frame (as it prints them)."""
    command = [sys.executable, str(HERE.parent / "experiments" / "ab3dmot.py"), "--kitti-root", str(root), "--seqs", ",".join(seqs),
               "--out", str(scratch / f"ab3dmot-{run}"), "--ego", "--thresholds"]
    done, wall, cpu = timed_process(command, env={**os.environ, "PYTHONPATH": str(HERE.parent / "experiments")})
    if done.returncode != 0:
        raise SystemExit(f"AB3DMOT failed (pip install -e '.[peers]'):\n{done.stderr[-3000:]}")
    return {"wall_s": wall, "cpu_s": cpu, "track_calls_ms_per_frame": float(re.search(r"([\d.]+) ms/frame", done.stdout).group(1))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti-root", type=Path, required=True, help="KITTI folder with calib/, poses/, detections/pointrcnn/")
    p.add_argument("--seqs", default=TRAINING, help="comma-separated sequences (default the twelve training sequences)")
    p.add_argument("--repeats", type=int, default=3, help="warm runs of each (default 3)")
    p.add_argument("--pc3t-code", type=Path, help="a checkout of hailanyi/3D-Multi-Object-Tracker: time PC3T too")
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
        warm, peers, pc3t_runs = [], [], []
        for k in range(args.repeats):
            warm.append(track(args.kitti_root, seqmap, scratch, f"warm-{k}", cache))
            peers.append(ab3dmot(args.kitti_root, seqs, scratch, f"{k}"))
            if args.pc3t_code:
                pc3t_runs.append(pc3t(args.pc3t_code.resolve(), args.kitti_root.resolve(), seqs, scratch, f"{k}"))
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
        "track_cpu_ms_per_frame": statistics.median(ms(w["cpu_s"]) for w in warm),
        "ab3dmot_cpu_ms_per_frame": statistics.median(ms(a["cpu_s"]) for a in peers),
    }
    if pc3t_runs:
        report.update({
            "pc3t_ms_per_frame": [ms(r["wall_s"]) for r in pc3t_runs],
            "pc3t_median_ms_per_frame": statistics.median(ms(r["wall_s"]) for r in pc3t_runs),
            "pc3t_cpu_ms_per_frame": statistics.median(ms(r["cpu_s"]) for r in pc3t_runs),
            "warm_over_pc3t_median": statistics.median(w["wall_s"] / r["wall_s"] for w, r in zip(warm, pc3t_runs)),
            "warm_over_pc3t_cpu_median": statistics.median(w["cpu_s"] / r["cpu_s"] for w, r in zip(warm, pc3t_runs)),
        })
    print(f"{frames} frames: track cold {report['track_cold_ms_per_frame']:.2f} ms/frame, warm median "
          f"{report['track_warm_median_ms_per_frame']:.2f} (stages {', '.join(f'{k} {v:.2f}' for k, v in report['track_stages_ms_per_frame'].items())}); "
          f"AB3DMOT {report['ab3dmot_median_ms_per_frame']:.2f} ms/frame ({report['ab3dmot_track_calls_ms_per_frame']:.2f} in its "
          f"track calls); warm / AB3DMOT {report['warm_over_ab3dmot_median']:.3f}; identical files: {same}; CPU ms/frame: "
          f"track {report['track_cpu_ms_per_frame']:.2f}, AB3DMOT {report['ab3dmot_cpu_ms_per_frame']:.2f}"
          + (f", PC3T {report['pc3t_cpu_ms_per_frame']:.2f} (wall {report['pc3t_median_ms_per_frame']:.2f}; track / PC3T: wall "
             f"{report['warm_over_pc3t_median']:.3f}, CPU {report['warm_over_pc3t_cpu_median']:.3f})" if pc3t_runs else ""))
    write_report(output_path(args, "box_speed"), report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
