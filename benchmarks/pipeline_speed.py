"""Speed of the tracking stages per frame, on inputs already in memory.

Stage 1 (2D tracklets: flow warping, mask IoU, Hungarian assignment) on the
synthetic street, whose frames carry about ten detections: the detections and
flows are rendered first, so only the tracker is timed (budget: 5 ms per
frame).  Later stages add their rows here.

    python benchmarks/pipeline_speed.py [--frames 60] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from motsfusion_jax.host.sequence import Sequence
from motsfusion_jax.host.textfile import write_text_atomic
from motsfusion_jax.scenes import generate, synth_street
from motsfusion_jax.tracking import build_tracklets, to_tracks

STAGE1_BUDGET_MS = 5.0


def materialised(seq: Sequence) -> Sequence:
    """The same sequence with every detection and forward flow computed once and held in memory."""
    return Sequence.from_arrays(
        seq.name, seq.calib, seq.poses, seq.image_size,
        detections=[seq.detections(t) for t in range(seq.num_frames)],
        flow_forward=[seq.flow_forward(t) for t in range(seq.num_frames)],
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("results") / "pipeline_speed.json")
    args = parser.parse_args(argv)

    print(f"rendering {args.frames} frames of the synthetic street ...", flush=True)
    seq = materialised(generate(synth_street(seed=0, num_frames=args.frames))[0])
    detections = np.mean([len(seq.detections(t)) for t in range(seq.num_frames)])
    stage1, output = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        tracklets = build_tracklets(seq)
        stage1.append(time.perf_counter() - start)
        start = time.perf_counter()
        to_tracks(tracklets, seq.name, seq.num_frames, seq.image_size)
        output.append(time.perf_counter() - start)
    per_frame = lambda times: 1e3 * float(np.median(times)) / seq.num_frames
    report = {
        "frames": seq.num_frames,
        "image_size": list(seq.image_size),
        "detections_per_frame": float(detections),
        "repeats": args.repeats,
        "stage1_tracklets_ms_per_frame": per_frame(stage1),
        "stage1_budget_ms": STAGE1_BUDGET_MS,
        "result_masks_ms_per_frame": per_frame(output),
        "tracklets": len(tracklets),
        "command": "python " + " ".join([Path(sys.argv[0]).as_posix()] + (argv if argv is not None else sys.argv[1:])),
    }
    print(f"{seq.num_frames} frames, {detections:.1f} detections per frame, median of {args.repeats} runs:")
    print(f"  stage 1, 2D tracklets        {report['stage1_tracklets_ms_per_frame']:6.2f} ms/frame (budget {STAGE1_BUDGET_MS:.0f})")
    print(f"  non-overlapping result masks {report['result_masks_ms_per_frame']:6.2f} ms/frame")
    write_text_atomic(args.out, json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
