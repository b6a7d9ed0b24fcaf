"""Why far objects have no trusted motion: the plain per-pair fit against a stereo-weighted one.

On the synthetic street (seed 0, 100 frames, stereo depth, simulated
detections), every frame pair of every 2D tracklet whose object is at least
``--min-depth`` metres from the camera is fitted twice from the same
correspondences (the fusion stage's: flow inside both masks, at most 200
sampled, LOF filtered), with the same solver (scipy Levenberg-Marquardt, se(2)
about the points' median):

- plain: every point's bird's-eye residual weighs alike (the paper's fit, and
  what `core.fit_se2` does);
- weighted: each residual whitened by the stereo position covariances of its two
  points (`core.stereo_position_covariance`, the rotated source's plus the
  target's), which put almost all of the uncertainty along the viewing ray.

Every object of the street drives straight or is parked, so the true turn of
every pair is zero (or ``--added-turn``, when every target set is rotated by
that much first, which shows that the weighted fit does find a turn), and the
difference of the fitted turn from it is its error.  Writes
``experiments/results/far_fit_probe.md``.  A probe for the next step of the
street's merging (docs/tracking.md), not part of the tracker.

    python experiments/far_fit_probe.py [--min-depth 25] [--frames 100]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from tqdm import tqdm

import common

BINS = ((25.0, 40.0), (40.0, 60.0), (60.0, np.inf))


def fit_turn(src: np.ndarray, dst: np.ndarray, whiten: np.ndarray | None = None) -> float:
    """The heading change of the se(2) motion taking (n, 2) src onto dst (both about src's median)."""

    def residual(p):
        c, s = np.cos(p[2]), np.sin(p[2])
        r = dst - (np.stack([c * src[:, 0] - s * src[:, 1], s * src[:, 0] + c * src[:, 1]], -1) + p[:2])
        return (np.einsum("nij,nj->ni", whiten, r) if whiten is not None else r).ravel()

    return float(least_squares(residual, np.zeros(3), method="lm").x[2])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--min-depth", type=float, default=BINS[0][0], help="metres from the camera (default 25)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--added-turn", type=float, default=0.0,
                   help="rotate every target set by this many radians about its centre first (the true turn then)")
    p.add_argument("--out", type=Path, default=common.RESULTS)
    args = p.parse_args(argv)

    from motsfusion_jax.core import stereo_position_covariance
    from motsfusion_jax.scenes import generate, synth_street
    from motsfusion_jax.tracking import FusionConfig, build_tracklets
    from motsfusion_jax.tracking.fusion import padded_pairs, pair_points

    seq = generate(synth_street(seed=0, num_frames=args.frames))[0].in_memory()
    tracklets = build_tracklets(seq, progress=True)
    config = FusionConfig()
    pairs = pair_points(seq, tracklets, config)  # the fusion stage's correspondences and LOF filter
    src_all, dst_all, inliers = padded_pairs(pairs, config)
    rows = []
    for k, (tr, i, pa, _) in enumerate(tqdm(pairs, desc="fitting pairs", unit="pair")):
        t = tr.frames[i]
        if len(pa) <= config.lof_min_inliers:
            continue
        src, dst = src_all[k][inliers[k]].astype(np.float64), dst_all[k][inliers[k]].astype(np.float64)
        centre = np.median(src, axis=0)
        T = np.linalg.inv(seq.poses[t])
        depth = float((T[:3, :3] @ centre + T[:3, 3])[2])
        if depth < args.min_depth:
            continue
        cov = [np.asarray(stereo_position_covariance(pts, seq.calib.P2, seq.calib.P3,
                                                     T_world_cam=np.broadcast_to(seq.poses[f], (len(pts), 4, 4))))[:, [0, 2]][:, :, [0, 2]]
               for pts, f in ((src, t), (dst, t + 1))]
        # the source covariance rotates with the motion, whose turn is small: Sigma_src + Sigma_dst
        information = np.linalg.inv(cov[0] + cov[1] + 1e-6 * np.eye(2))
        whiten = np.linalg.cholesky(information).transpose(0, 2, 1)  # L^T with L L^T = information
        s2, d2 = src[:, [0, 2]] - centre[[0, 2]], dst[:, [0, 2]] - centre[[0, 2]]
        if args.added_turn:
            c, s = np.cos(args.added_turn), np.sin(args.added_turn)
            rot = np.array([[c, -s], [s, c]])
            d2 = d2 @ rot.T
            whiten = whiten @ rot.T[None]  # the covariances turn with the points: W' = W R^T
        rows.append((depth, abs(fit_turn(s2, d2) - args.added_turn), abs(fit_turn(s2, d2, whiten) - args.added_turn)))
    r = np.array(rows).reshape(-1, 3)
    table = []
    for lo, hi in BINS:
        sel = r[(r[:, 0] >= max(lo, args.min_depth)) & (r[:, 0] < hi)]
        if len(sel):
            table.append([f"{lo:.0f}-{hi:.0f} m" if np.isfinite(hi) else f">= {lo:.0f} m", len(sel),
                          f"{np.median(sel[:, 1]):.3f}", f"{100 * np.mean(sel[:, 1] > 0.15):.0f} %",
                          f"{np.median(sel[:, 2]):.3f}", f"{100 * np.mean(sel[:, 2] > 0.15):.0f} %"])
    notes = [f"Synthetic street, seed 0, {args.frames} frames, stereo depth, simulated detections; every pair of every",
             f"2D tracklet whose object is this far from the camera; true turn {args.added_turn} rad for every pair.",
             "Error over 0.15: the share of fits off by more than merging's max_turn (0.15 rad per frame).",
             f"Command: `{common.command_line()}`."]
    common.write_table(args.out / "far_fit_probe.md", "Far objects: the plain fit against a stereo-weighted fit",
                       ["object depth", "pairs", "plain: median turn error (rad)", "plain: error over 0.15",
                        "weighted: median turn error (rad)", "weighted: error over 0.15"], table, notes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
