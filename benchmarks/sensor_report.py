"""Measure the scene generator's sensor models, like the paper's depth table.

For the synthetic street (and, given a KITTI folder, a KITTI replay):
each depth model's mean absolute depth error against the exact depth (pixels
closer than 80 m, where a LiDAR measures) and its density, and the simulated
detector's recall and precision per class.

    python benchmarks/sensor_report.py [--frames 40] [--kitti-root DIR] [--seq 0001]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from motsfusion_jax.scenes import DepthModel, generate, replay_kitti, synth_street
from motsfusion_jax.scenes.sensors import depth_error

sys.path.insert(0, str(Path(__file__).resolve().parent))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402


def measure(scene, frames: int) -> dict:
    seq, source = generate(scene)
    rng = np.random.default_rng(0)
    depth = {}
    for kind in ("stereo", "lidar", "mono"):
        model = DepthModel(kind=kind)
        errors, densities = [], []
        for t in range(min(frames, scene.num_frames)):
            render = source.render(t)
            e, d = depth_error(render.depth, *model.measure(render, scene.calib.focal, scene.calib.baseline, rng))
            errors.append(e)
            densities.append(d)
        depth[kind] = {"epe_m": float(np.nanmean(errors)), "density": float(np.mean(densities))}
    counts = {1: [0, 0, 0], 2: [0, 0, 0]}  # visible, tp, fp
    for t in range(min(frames, scene.num_frames)):
        render = source.render(t)
        classes = source.classes[t]
        for c in counts:
            counts[c][0] += int(np.sum((classes == c) & (render.visible_area >= 20)))
        dets = seq.detections(t)
        for j, k in enumerate(source.detection_truth[t]):
            c = int(dets.class_ids[j])
            ok = k >= 0 and classes[k] == c and render.visible_area[k] >= 20
            counts[c][1 if ok else 2] += 1
    detector = {
        name: {"visible": v, "recall": tp / v if v else None, "precision": tp / (tp + fp) if tp + fp else None}
        for name, (v, tp, fp) in (("car", counts[1]), ("pedestrian", counts[2]))
    }
    return {"frames": min(frames, scene.num_frames), "depth": depth, "detector": detector}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--kitti-root", type=Path, default=os.environ.get("MOTSFUSION_KITTI_ROOT"),
                        help="KITTI tracking folder (default $MOTSFUSION_KITTI_ROOT; without one: the synthetic street only)")
    parser.add_argument("--seq", default="0001")
    add_output_options(parser, "sensor_report")
    args = parser.parse_args(argv)
    args.out = output_path(args, "sensor_report")
    report = {"synth (seed 0)": measure(synth_street(seed=0, num_frames=args.frames), args.frames)}
    if args.kitti_root and (Path(args.kitti_root) / "poses" / f"{args.seq}.txt").is_file():
        report[f"KITTI replay {args.seq}"] = measure(replay_kitti(args.kitti_root, args.seq, frames=(0, args.frames)), args.frames)
    else:
        print(f"(no KITTI data at {args.kitti_root}: synthetic street only)")
    for name, r in report.items():
        print(f"\n{name}, {r['frames']} frames")
        print(f"  {'depth':<8} {'EPE (m)':>8} {'density':>9}")
        for kind, d in r["depth"].items():
            print(f"  {kind:<8} {d['epe_m']:>8.2f} {100 * d['density']:>8.1f}%")
        for cls, d in r["detector"].items():
            if d["recall"] is not None:
                print(f"  simulated detector, {cls:<10} recall {d['recall']:.3f} precision {d['precision']:.3f} ({d['visible']} visible)")
    report["command"] = command_line(argv)
    print()
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
