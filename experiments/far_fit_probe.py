"""Why far objects had no trusted motion: the plain per-pair fit against the stereo-whitened one.

On the synthetic street (seed 0, 100 frames, stereo depth, simulated
detections), every frame pair of every 2D tracklet whose object is at least
``--min-depth`` metres from the camera is fitted twice from the same
correspondences (the fusion stage's: flow inside both masks, at most 200
sampled, LOF filtered), with the tracker's own batched `core.fit_se2`:

- plain: every point's bird's-eye residual weighs alike (the paper's fit,
  ``FusionConfig(point_weighting="none")``);
- whitened: each residual weighed by the inverse of its two points' stereo
  position covariances (`tracking.fusion.point_information`,
  ``point_weighting="stereo"``),
  which put almost all of the uncertainty along the viewing ray.

Every object of the street drives straight or is parked, so the true turn of
every pair is zero and the fitted turn is its error.  (Both fits are exactly
equivariant: turning every target set about its centre, with its covariances,
turns both fitted motions by the same angle, so a zero true turn loses no
generality.)  Writes ``experiments/results/far_fit_probe.md``.

    python experiments/far_fit_probe.py [--min-depth 25] [--frames 100] [--out DIR | --update-results]
"""

from __future__ import annotations

import sys

import numpy as np

import common

BINS = ((25.0, 40.0), (40.0, 60.0), (60.0, np.inf))


def main(argv=None) -> int:
    p = common.output_parser(__doc__.split("\n\n")[0])
    p.add_argument("--min-depth", type=float, default=BINS[0][0], help="metres from the camera (default 25)")
    p.add_argument("--frames", type=int, default=100)
    args = p.parse_args(argv)

    from motsfusion_jax.core import fit_se2
    from motsfusion_jax.scenes import generate, synth_street
    from motsfusion_jax.tracking import FusionConfig, build_tracklets
    from motsfusion_jax.tracking.evidence.depth import gather_and_filter, point_information
    from motsfusion_jax.tracking.pipeline import frame_pairs

    seq = generate(synth_street(seed=0, num_frames=args.frames))[0].in_memory()
    tracklets = build_tracklets(seq, progress=True)
    config = FusionConfig(point_weighting="stereo")
    pairs, src, dst, inliers = gather_and_filter(frame_pairs(seq, tracklets, config), config)  # the fusion stage's correspondences and LOF filter
    info = point_information(seq, pairs, src, dst, inliers, config)
    n = len(pairs)
    depth = np.zeros(len(src))  # of each pair's object: its source points' median, in the camera
    for k, pair in enumerate(pairs):
        pts = src[k][inliers[k]].astype(np.float64)
        if len(pts):
            T = np.linalg.inv(seq.poses[pair.tracklet.frames[pair.index]])
            depth[k] = (T[:3, :3] @ np.median(pts, axis=0) + T[:3, 3])[2]
    plain = fit_se2(src, dst, inliers)
    whitened = fit_se2(src, dst, inliers, information=info)
    use = np.asarray(plain.valid & whitened.valid)[:n] & (inliers[:n].sum(1) > config.lof.min_inliers) & (depth[:n] >= args.min_depth)
    err = lambda fit: np.abs(np.asarray(fit.xi)[:n, 2])[use]
    r = np.stack([depth[:n][use], err(plain), err(whitened)], 1)
    table = []
    for lo, hi in BINS:
        sel = r[(r[:, 0] >= max(lo, args.min_depth)) & (r[:, 0] < hi)]
        if len(sel):
            table.append([f"{lo:.0f}-{hi:.0f} m" if np.isfinite(hi) else f">= {lo:.0f} m", len(sel),
                          f"{np.median(sel[:, 1]):.3f}", f"{100 * np.mean(sel[:, 1] > 0.15):.0f} %",
                          f"{np.median(sel[:, 2]):.3f}", f"{100 * np.mean(sel[:, 2] > 0.15):.0f} %"])
    notes = [f"Synthetic street, seed 0, {args.frames} frames, stereo depth, simulated detections; every pair of every",
             "2D tracklet whose object is this far from the camera; true turn 0 for every pair.",
             "Error over 0.15: the share of fits off by more than merging's max_turn (0.15 rad per frame).",
             f"Command: `{common.command_line()}`."]
    common.write_table(args.out / "far_fit_probe.md", "Far objects: the plain fit against the stereo-whitened fit (core.fit_se2)",
                       ["object depth", "pairs", "plain: median turn error (rad)", "plain: error over 0.15",
                        "whitened: median turn error (rad)", "whitened: error over 0.15"], table, notes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
