"""The LOF filter's neighbour search: XLA's ``lax.top_k`` against NumPy's sort on the host.

Takes the fusion stage's real point sets (the synthetic street, seed 0: flow
correspondences inside the masks, world points from stereo depth, at most 200
per pair), keeps the sets the filter scores (more than ``lof.min_points``
points), and times `core.lof_inlier_mask` on chunks of `fusion.LOF_CHUNK` sets
with ``selection="top_k"`` and ``selection="host"``, interleaved in one
process, median of several runs; and checks that both keep the same points.

    python benchmarks/lof_speed.py [--frames 40] [--repeats 9] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from motsfusion_jax.core import lof_inlier_mask
from motsfusion_jax.core.lof import HOST_THREADS
from motsfusion_jax.scenes import generate, synth_street
from motsfusion_jax.tracking import FusionConfig, build_tracklets
from motsfusion_jax.tracking.evidence.depth import LOF_CHUNK, pad_point_sets
from motsfusion_jax.tracking.pipeline import frame_pairs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

SELECTIONS = ("top_k", "host")


def street_sets(frames: int, config: FusionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chunks of the street's scored point sets: ``(points_t, points_t1, valid)``, each (chunks, LOF_CHUNK, ...)."""
    seq = generate(synth_street(seed=0, num_frames=frames))[0].in_memory()
    pairs = [(p.points_t, p.points_u) for p in frame_pairs(seq, build_tracklets(seq), config) if len(p.points_t) > config.lof.min_points]
    if not pairs:
        raise SystemExit(f"no point set of the first {frames} street frames has more than {config.lof.min_points} points")
    chunks = max(1, len(pairs) // LOF_CHUNK)
    pairs = (pairs * -(-LOF_CHUNK // len(pairs)))[: chunks * LOF_CHUNK]  # whole chunks (repeated sets if too few)
    src, dst, valid = pad_point_sets(pairs, len(pairs), config.max_points)
    split = lambda x: x.reshape((chunks, LOF_CHUNK) + x.shape[1:])
    return split(src), split(dst), split(valid)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=40, help="street frames to gather sets from (default 40)")
    p.add_argument("--repeats", type=int, default=9)
    add_output_options(p, "lof_speed")
    args = p.parse_args(argv)
    args.out = output_path(args, "lof_speed")

    config = FusionConfig()
    src, dst, valid = street_sets(args.frames, config)

    def run(selection):
        return [np.asarray(lof_inlier_mask(s, d, v, k=config.lof.neighbours, min_points=config.lof.min_points,
                                           min_inliers=config.lof.min_inliers, selection=selection))
                for s, d, v in zip(src, dst, valid)]

    kept = {sel: run(sel) for sel in SELECTIONS}  # compiles, and the results to compare
    times = {sel: [] for sel in SELECTIONS}
    for _ in range(args.repeats):
        for sel in SELECTIONS:
            start = time.perf_counter()
            jax.block_until_ready(run(sel))
            times[sel].append((time.perf_counter() - start) / len(src))
    ms = {sel: 1e3 * float(np.median(t)) for sel, t in times.items()}
    report = {
        "command": command_line(argv),
        "chunks": int(len(src)), "sets_per_chunk": LOF_CHUNK, "max_points": config.max_points,
        "mean_points_per_set": float(valid.sum(-1).mean()), "k": config.lof.neighbours, "repeats": args.repeats,
        "top_k_ms_per_chunk": ms["top_k"], "host_ms_per_chunk": ms["host"],
        "speedup": ms["top_k"] / ms["host"], "host_threads": HOST_THREADS,
        "identical_masks": all(np.array_equal(a, b) for a, b in zip(kept["top_k"], kept["host"])),
        "backend": jax.default_backend(),
    }
    write_report(args.out, report)
    print(f"LOF filter, {report['chunks']} chunk(s) of {LOF_CHUNK} street point sets "
          f"({report['mean_points_per_set']:.0f} points each on average), median of {args.repeats}:")
    print(f"  lax.top_k:          {ms['top_k']:7.1f} ms per chunk")
    print(f"  host sort:          {ms['host']:7.1f} ms per chunk  ({report['speedup']:.2f}x, {HOST_THREADS} thread(s))")
    print(f"  same points kept:   {report['identical_masks']}")
    return 0 if report["identical_masks"] else 1


if __name__ == "__main__":
    sys.exit(main())
