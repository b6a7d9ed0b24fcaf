"""Rendering speed: one 1242 x 375 frame with 20 objects, depth + instance map + both flows.

Takes a frame of the synthetic street, keeps 20 objects (cars, vans, a truck,
pedestrians) plus the buildings as background, and times, median of several
runs in one process: the exact rendering (ray casting, z-buffer, instance map)
and the exact forward and backward optical flow (the budget: 0.25 s), and, for
information, each sensor model on top.

    python benchmarks/render_speed.py [--repeats 15] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from motsfusion_jax.scenes import DepthModel, SensorConfig, synth_street
from motsfusion_jax.scenes.generate import SceneSource
from motsfusion_jax.scenes.render import render_frame, scene_flow

sys.path.insert(0, str(Path(__file__).resolve().parent))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

BUDGET_S = 0.25


def timed(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--objects", type=int, default=20)
    add_output_options(parser, "render_speed")
    args = parser.parse_args(argv)
    args.out = output_path(args, "render_speed")

    scene = synth_street(seed=0, num_frames=60)
    t = 30
    keep = lambda boxes: [b for b in boxes if b.is_background] + [b for b in boxes if not b.is_background][: args.objects]
    boxes, before, after = keep(scene.boxes[t]), keep(scene.boxes[t - 1]), keep(scene.boxes[t + 1])
    objects = sum(not b.is_background for b in boxes)
    source = SceneSource(scene, SensorConfig())
    camera, ground = source.camera, float(scene.ground_y[t])
    render = render_frame(boxes, camera, ground)

    def exact_frame():
        r = render_frame(boxes, camera, ground)
        scene_flow(r, boxes, after, camera, scene.poses[t], scene.poses[t + 1])
        scene_flow(r, boxes, before, camera, scene.poses[t], scene.poses[t - 1])

    rng = np.random.default_rng(0)
    exact_flow, valid = scene_flow(render, boxes, after, camera, scene.poses[t], scene.poses[t + 1])
    timings = {
        "render_depth_instance_s": timed(lambda: render_frame(boxes, camera, ground), args.repeats),
        "flow_one_direction_s": timed(lambda: scene_flow(render, boxes, after, camera, scene.poses[t], scene.poses[t + 1]), args.repeats),
        "frame_total_s": timed(exact_frame, args.repeats),
    }
    sensors = {
        f"depth_{kind}_s": timed(lambda k=kind: DepthModel(kind=k).measure(render, scene.calib.focal, scene.calib.baseline, rng), args.repeats)
        for kind in ("stereo", "lidar", "mono")
    }
    sensors["flow_noise_s"] = timed(lambda: source.config.flow.measure(exact_flow, valid, render.instance, rng), args.repeats)
    classes = np.array([1 if b.kind == "Car" else 2 if b.kind == "Pedestrian" else 10 for b in boxes])
    distances = np.array([b.location[2] for b in boxes])
    sensors["simulated_detections_s"] = timed(lambda: source.config.detector.detect(render, classes, distances, rng), args.repeats)

    report = {
        "image_size": [camera.height, camera.width],
        "objects": objects,
        "background_boxes": len(boxes) - objects,
        "repeats": args.repeats,
        **timings,
        "budget_s": BUDGET_S,
        "within_budget": timings["frame_total_s"] <= BUDGET_S,
        "sensors": sensors,
        "command": command_line(argv),
    }
    print(f"{camera.width} x {camera.height}, {objects} objects (+{len(boxes) - objects} buildings), median of {args.repeats}:")
    print(f"  render (depth + instance map)   {1e3 * timings['render_depth_instance_s']:7.1f} ms")
    print(f"  exact flow, one direction       {1e3 * timings['flow_one_direction_s']:7.1f} ms")
    print(f"  frame: render + both flows      {1e3 * timings['frame_total_s']:7.1f} ms  (budget {1e3 * BUDGET_S:.0f} ms)")
    for name, value in sensors.items():
        print(f"  {name:<32}{1e3 * value:7.1f} ms")
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
