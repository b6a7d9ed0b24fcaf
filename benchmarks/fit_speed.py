"""Speed and accuracy of the batched se(2) fit against the released code's per-pair scipy fit.

Generates realistic frame pairs (car- and pedestrian-sized bird's-eye point
clouds 5-60 m from a camera that itself is up to 200 m from the world origin,
KITTI-like motions, 0.1 m noise, 10 % gross outliers along the viewing ray,
20-200 points) and times, in one process:

  (a) baseline: one ``scipy.optimize.minimize`` (BFGS) per pair from zero on the
      unsquared norm of the residuals, as the authors' released code does,
      on a random subset of pairs;
  (b) the batched jit-compiled ``fit_se2`` on all pairs, after warm-up,
      median of several runs (inputs already on the device).

Errors are against the true motion: the translation error is the distance
between the true and the estimated new position of the object centre, the
rotation error the absolute heading difference.  Both methods' errors are
reported on the same (baseline) pairs.

    python benchmarks/fit_speed.py            # full: 5000 pairs
    python benchmarks/fit_speed.py --quick    # 1000 pairs, well under a minute
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from motsfusion_jax.host.baseline import baseline_fit
from motsfusion_jax.host.textfile import write_text_atomic

sys.path.insert(0, str(Path(__file__).resolve().parent))
from outputs import add_output_options, output_path  # noqa: E402

CAR_LW = (3.8840, 1.6286)  # KITTI mean car length, width (m)
PED_LW = (1.0, 1.0)
MAX_POINTS = 200
NOISE_M = 0.1
OUTLIER_FRACTION = 0.1


# ------------------------------------------------------------------ scenario


def _visible_outline_points(rng, centre, heading, length, width, camera, n):
    """Points on the sides of a bird's-eye box that face the camera."""
    c, s = np.cos(heading), np.sin(heading)
    axis_l, axis_w = np.array([c, s]), np.array([-s, c])
    sides = []  # (midpoint, direction along the side, half length, outward normal)
    for sign in (1.0, -1.0):
        sides.append((centre + sign * axis_l * length / 2, axis_w, width / 2, sign * axis_l))
        sides.append((centre + sign * axis_w * width / 2, axis_l, length / 2, sign * axis_w))
    visible = [sd for sd in sides if np.dot(sd[3], camera - sd[0]) > 0] or sides[:1]
    lengths = np.array([2 * sd[2] for sd in visible])
    which = rng.choice(len(visible), size=n, p=lengths / lengths.sum())
    along = rng.uniform(-1.0, 1.0, size=n)
    pts = np.empty((n, 2))
    for k, (mid, direction, half, _) in enumerate(visible):
        sel = which == k
        pts[sel] = mid + np.outer(along[sel] * half, direction)
    return pts


def make_pairs(num_pairs: int, seed: int):
    """Padded source / destination points, validity, the true motions and object centres."""
    rng = np.random.default_rng(seed)
    src = np.zeros((num_pairs, MAX_POINTS, 2))
    dst = np.zeros_like(src)
    valid = np.zeros((num_pairs, MAX_POINTS), bool)
    true_pose = np.zeros((num_pairs, 3))  # (x, z, theta): p -> R p + t
    centres = np.zeros((num_pairs, 2))
    for b in range(num_pairs):
        camera = np.array([rng.uniform(-30, 30), rng.uniform(0, 200)])  # ego far from the origin
        is_car = rng.uniform() < 0.7
        length, width = CAR_LW if is_car else PED_LW
        rel = np.array([rng.uniform(-15, 15), rng.uniform(5, 60)])
        centre = camera + rel
        heading = rng.uniform(-np.pi, np.pi)
        if is_car:
            speed = 0.0 if rng.uniform() < 0.3 else rng.uniform(0.2, 1.5)  # m per frame at 10 Hz
            yaw_rate = rng.normal(scale=0.03)
        else:
            speed = rng.uniform(0.0, 0.2)
            yaw_rate = rng.normal(scale=0.08)
        d_theta = yaw_rate
        displacement = speed * np.array([np.cos(heading + d_theta / 2), np.sin(heading + d_theta / 2)])
        R = np.array([[np.cos(d_theta), -np.sin(d_theta)], [np.sin(d_theta), np.cos(d_theta)]])
        t = centre + displacement - R @ centre  # rotate about the centre, then move
        n = int(rng.integers(20, MAX_POINTS + 1))
        p = _visible_outline_points(rng, centre, heading, length, width, camera, n)
        q = p @ R.T + t
        p = p + rng.normal(scale=NOISE_M, size=p.shape)
        q = q + rng.normal(scale=NOISE_M, size=q.shape)
        bad = rng.uniform(size=n) < OUTLIER_FRACTION  # depth bleeding: pushed along the viewing ray
        for arr in (p, q):
            hit = bad & (rng.uniform(size=n) < 0.5)
            ray = arr[hit] - camera
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            arr[hit] += ray * rng.choice([-1.0, 1.0], size=(hit.sum(), 1)) * rng.uniform(1.0, 8.0, size=(hit.sum(), 1))
        src[b, :n], dst[b, :n], valid[b, :n] = p, q, True
        true_pose[b] = (t[0], t[1], d_theta)
        centres[b] = centre
    return src, dst, valid, true_pose, centres


# ------------------------------------------------------------------ baseline


# ------------------------------------------------------------------ errors


def motion_errors(est_pose, true_pose, centres):
    """Centre-displacement error (m) and absolute heading error (rad) per pair."""
    def move(pose, c):
        ct, st = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        return np.stack([ct * c[:, 0] - st * c[:, 1] + pose[:, 0], st * c[:, 0] + ct * c[:, 1] + pose[:, 1]], 1)

    trans = np.linalg.norm(move(est_pose, centres) - move(true_pose, centres), axis=1)
    rot = np.abs((est_pose[:, 2] - true_pose[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    return trans, rot


# ------------------------------------------------------------------ main


def time_batched(fn, repeats):
    import jax

    jax.block_until_ready(fn())  # compile and warm up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times)), times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1000 pairs, 100 baseline pairs")
    parser.add_argument("--pairs", type=int, help="batched pairs (default 5000, quick 1000)")
    parser.add_argument("--baseline-pairs", type=int, help="scipy pairs (default 200, quick 100)")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs of each batched call (median)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline-norm", choices=["l2", "spectral"], default="l2",
                        help="l2: the norm of all residuals (default); spectral: what np.linalg.norm(r, 2) computes in the released code")
    add_output_options(parser, "fit_speed")
    args = parser.parse_args(argv)
    args.out = output_path(args, "fit_speed")

    pairs = args.pairs or (1000 if args.quick else 5000)
    n_base = args.baseline_pairs or (100 if args.quick else 200)
    if pairs < 1 or not 1 <= n_base <= pairs:
        parser.error("need 1 <= --baseline-pairs <= --pairs")

    import jax
    import jax.numpy as jnp

    from motsfusion_jax.core import fit_se2

    print(f"generating {pairs} pairs (seed {args.seed}) ...", flush=True)
    src, dst, valid, true_pose, centres = make_pairs(pairs, args.seed)
    subset = np.sort(np.random.default_rng(args.seed + 1).choice(pairs, size=n_base, replace=False))

    print(f"baseline: scipy.optimize.minimize on {n_base} pairs ...", flush=True)
    norm_ord = None if args.baseline_norm == "l2" else 2
    base_pose = np.zeros((n_base, 3))
    start = time.perf_counter()
    for k, b in enumerate(subset):
        n = valid[b].sum()
        base_pose[k] = baseline_fit(src[b, :n], dst[b, :n], norm_ord)
    baseline_s = time.perf_counter() - start
    baseline_us = baseline_s / n_base * 1e6

    device_inputs = [jnp.asarray(a.astype(np.float32)) for a in (src, dst)] + [jnp.asarray(valid)]
    variants = {
        "optimistix": dict(solver="optimistix"),
        "fused": dict(solver="fused"),
        "optimistix+zero-init": dict(solver="optimistix", init="zero", max_steps=100),
        "optimistix+huber": dict(solver="optimistix", robust="huber"),
    }
    results = {}
    for name, options in variants.items():
        print(f"batched: fit_se2({', '.join(f'{k}={v!r}' for k, v in options.items())}) on {pairs} pairs ...", flush=True)
        call = lambda: fit_se2(*device_inputs, **options)
        median_s, times = time_batched(call, args.repeats)
        fit = call()
        pose = np.asarray(fit.transform.pose, dtype=np.float64)
        trans, rot = motion_errors(pose, true_pose, centres)
        results[name] = dict(
            us_per_pair=median_s / pairs * 1e6,
            run_seconds=times,
            converged_fraction=float(np.mean(np.asarray(fit.converged))),
            median_trans_err_m_all=float(np.median(trans)),
            median_rot_err_rad_all=float(np.median(rot)),
            median_trans_err_m_subset=float(np.median(trans[subset])),
            median_rot_err_rad_subset=float(np.median(rot[subset])),
        )

    base_trans, base_rot = motion_errors(base_pose, true_pose[subset], centres[subset])
    main_variant = results["optimistix"]
    report = dict(
        pairs=pairs,
        points_per_pair_max=MAX_POINTS,
        baseline_pairs=n_base,
        baseline_norm=args.baseline_norm,
        baseline_us_per_pair=baseline_us,
        batched_us_per_pair=main_variant["us_per_pair"],
        speedup=baseline_us / main_variant["us_per_pair"],
        baseline_median_trans_err_m=float(np.median(base_trans)),
        batched_median_trans_err_m=main_variant["median_trans_err_m_subset"],
        baseline_median_rot_err_rad=float(np.median(base_rot)),
        batched_median_rot_err_rad=main_variant["median_rot_err_rad_subset"],
        batched_dtype="float32",
        repeats=args.repeats,
        seed=args.seed,
        variants=results,
        device=f"{jax.default_backend()} ({jax.devices()[0].device_kind})",
        jax_version=jax.__version__,
        python=platform.python_version(),
        command="python " + " ".join([Path(sys.argv[0]).as_posix()] + (argv if argv is not None else sys.argv[1:])),
    )

    rows = [("scipy per pair (baseline)", baseline_us, 1.0, report["baseline_median_trans_err_m"], report["baseline_median_rot_err_rad"], "-")]
    for name, r in results.items():
        rows.append((f"fit_se2 {name}", r["us_per_pair"], baseline_us / r["us_per_pair"], r["median_trans_err_m_subset"], r["median_rot_err_rad_subset"], f"{r['converged_fraction']:.3f}"))
    print()
    print(f"{pairs} pairs, <= {MAX_POINTS} points, device {report['device']}; errors on the {n_base} baseline pairs")
    print(f"{'method':<30} {'us/pair':>10} {'speed-up':>10} {'trans err m':>12} {'rot err rad':>12} {'converged':>10}")
    for name, us, sp, te, re, conv in rows:
        print(f"{name:<30} {us:>10.2f} {sp:>10.0f} {te:>12.4f} {re:>12.5f} {conv:>10}")
    write_text_atomic(args.out, json.dumps(report, indent=2) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
