"""Speed and accuracy of the batched se(2) fit against the released code's per-pair scipy fit.

Generates realistic frame pairs (car- and pedestrian-sized bird's-eye point
clouds 5-60 m from a camera that itself is up to 200 m from the world origin,
KITTI-like motions, 0.1 m noise, 10 % gross outliers along the viewing ray,
20-200 points) and, for each objective the fit offers, times in one process:

  (a) baseline: one ``scipy.optimize.minimize`` (BFGS) per pair from zero on
      that objective, on a random subset of pairs.  For the plain objective
      this is the authors' released code (the unsquared norm of the residuals);
  (b) the batched jit-compiled ``fit_se2`` on all pairs, after warm-up,
      median of several runs (inputs already on the device);

alternating, ``--rounds`` times (default 5: the baseline's own time varies
several-fold between runs on a shared machine), so that each round's ratio
compares the two under the same conditions; the speed-up reported is the
median of the rounds' ratios, with their range.

The objectives, and what does the work in ``fit_se2``:

  plain           the closed-form weighted Procrustes motion, vmapped
  whitened        optimistix Gauss-Newton per pair (vmapped), stereo-like
                  information matrices (ray std growing with distance squared)
  huber           4 reweighting rounds of the closed form
  whitened+huber  4 reweighting rounds of the whitened Gauss-Newton solve

Errors are against the true motion: the translation error is the distance
between the true and the estimated new position of the object centre, the
rotation error the absolute heading difference.  Both methods' errors are
reported on the same (baseline) pairs.

The sweep then times each objective against the read-once bound: a jitted
sum over the very arrays the fit reads (source and destination points, the
mask, and the information matrices where the fit takes them), in the same
process, alternating, ``--sweep-rounds`` times (default 3; each time the
median of ``--sweep-repeats`` calls); reported is the median of the rounds'
ratios.  Sizes are 1024, 5120 and 49152 pairs (`core.fit.fit_rows`
buckets: nothing is padded, and a batch of another size is padded to the next
bucket, a copy that is timed separately on 5000 pairs) of 20, 200 and 2000
points, resampled from the realistic pairs above (all points valid).

    python benchmarks/fit_speed.py            # full: 5000 pairs
    python benchmarks/fit_speed.py --quick    # 1000 pairs, a small sweep: about a minute
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np


sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import baseline_fit  # noqa: E402
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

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
    """Padded source / destination points, validity, the true motions, object centres and camera positions."""
    rng = np.random.default_rng(seed)
    src = np.zeros((num_pairs, MAX_POINTS, 2))
    dst = np.zeros_like(src)
    valid = np.zeros((num_pairs, MAX_POINTS), bool)
    true_pose = np.zeros((num_pairs, 3))  # (x, z, theta): p -> R p + t
    centres = np.zeros((num_pairs, 2))
    cameras = np.zeros((num_pairs, 2))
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
        cameras[b] = camera
    return src, dst, valid, true_pose, centres, cameras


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


OBJECTIVES = {
    "plain": dict(),
    "whitened": dict(information=True),
    "huber": dict(robust="huber"),
    "whitened+huber": dict(information=True, robust="huber"),
}
ROBUST_SCALE = 0.3  # fit_se2's default


def information_matrices(src, dst, valid, cameras):
    """Stereo-like information matrices of each residual: across-ray std 0.1 m, along-ray
    0.1 m x (range / 10 m)^2, for both points of a residual (their covariances add)."""
    ray = src - cameras[:, None, :]
    rng_m = np.linalg.norm(ray, axis=-1, keepdims=True)
    u = ray / np.maximum(rng_m, 1e-9)
    along = 0.1 * (rng_m[..., 0] / 10.0) ** 2
    across = 0.1
    cov = 2 * (across**2 * np.eye(2) + (along**2 - across**2)[..., None, None] * u[..., :, None] * u[..., None, :])
    info = np.linalg.inv(cov)
    info[~valid] = np.eye(2)
    return info


def sweep_pairs(base, pairs: int, points: int, seed: int):
    """``pairs`` pairs of ``points`` points each, resampled (with replacement, 1 cm of jitter) from the
    valid points of the ``base`` pairs in turn, float32, with their stereo-like information matrices."""
    src_b, dst_b, valid_b, cameras_b = base
    rng = np.random.default_rng(seed)
    which = np.arange(pairs) % len(src_b)
    counts = valid_b.sum(1)[which]
    pick = (rng.random((pairs, points)) * counts[:, None]).astype(np.int64)
    take = lambda a: np.take_along_axis(a[which], pick[..., None], axis=1).astype(np.float32)
    src = take(src_b) + rng.normal(scale=0.01, size=(pairs, points, 2)).astype(np.float32)
    dst = take(dst_b) + rng.normal(scale=0.01, size=(pairs, points, 2)).astype(np.float32)
    # information_matrices' matrices in closed form (a unit ray u: the inverse of 2 (across^2 (I - u u^T)
    # + along^2 u u^T)), in float32, without its float64 temporaries
    ray = src - cameras_b[which][:, None, :].astype(np.float32)
    dist = np.linalg.norm(ray, axis=-1)
    u = ray / np.maximum(dist, 1e-9)[..., None]
    uu = u[..., :, None] * u[..., None, :]
    along, across = 0.1 * (dist / 10.0) ** 2, 0.1
    info = (np.eye(2, dtype=np.float32) - uu) / (2 * across**2) + uu / (2 * along**2)[..., None, None]
    return src, dst, np.ones((pairs, points), bool), info.astype(np.float32)


def run_sweep(base, pair_counts, point_counts, rounds, repeats, seed):
    """Each objective's time against the read-once bound on the same arrays, per size (see the module's notes)."""
    import jax
    import jax.numpy as jnp

    from motsfusion_jax.core import fit_se2

    read = jax.jit(lambda *arrays: sum(jnp.sum(a) for a in arrays))
    rows = []
    for pairs in pair_counts:
        for points in point_counts:
            src, dst, valid, info = (jax.device_put(a) for a in sweep_pairs(base, pairs, points, seed))
            for name, spec in OBJECTIVES.items():
                inputs = (src, dst, valid) + ((info,) if spec.get("information") else ())
                options = dict(robust=spec.get("robust"), **({"information": info} if spec.get("information") else {}))
                call = lambda a=(src, dst, valid), o=options: fit_se2(*a, **o)
                fit_us, bound_us = [], []
                for _ in range(rounds):
                    fit_us.append(time_batched(call, repeats)[0] / pairs * 1e6)
                    bound_us.append(time_batched(lambda a=inputs: read(*a), repeats)[0] / pairs * 1e6)
                ratios = [f / b for f, b in zip(fit_us, bound_us)]
                rows.append(dict(pairs=pairs, points=points, objective=name, us_per_pair=float(np.median(fit_us)),
                                 bound_us_per_pair=float(np.median(bound_us)), over_bound=float(np.median(ratios)),
                                 over_bound_range=[min(ratios), max(ratios)]))
                print(f"  {pairs:>6} pairs x {points:>4} points  {name:<15} {rows[-1]['us_per_pair']:9.3f} us/pair, "
                      f"read-once {rows[-1]['bound_us_per_pair']:.3f}: {rows[-1]['over_bound']:.1f}x", flush=True)
    return rows


def padding_cost(base, rounds, repeats, seed):
    """The plain fit of 5000 pairs of 200 points (padded to 5120, a copy) against 5120 pairs (none)."""
    import jax

    from motsfusion_jax.core import fit_se2

    src, dst, valid, _ = (jax.device_put(a) for a in sweep_pairs(base, 5120, MAX_POINTS, seed))
    cut = [a[:5000] for a in (src, dst, valid)]
    exact, padded = [], []
    for _ in range(rounds):
        exact.append(time_batched(lambda: fit_se2(src, dst, valid), repeats)[0] * 1e3)
        padded.append(time_batched(lambda: fit_se2(*cut), repeats)[0] * 1e3)
    return dict(ms_5120_pairs=float(np.median(exact)), ms_5000_pairs_padded=float(np.median(padded)),
                ratio=float(np.median([p / e for p, e in zip(padded, exact)])))


def scipy_fit(src, dst, info=None, robust=None, scale=ROBUST_SCALE):
    """One pair on the objective fit_se2 minimises, by scipy.optimize.minimize (BFGS) from zero."""
    import scipy.optimize

    from baseline import pose_matrix

    homog = np.column_stack([src, np.ones(len(src))])
    whiten = None if info is None else np.linalg.cholesky(info).transpose(0, 2, 1)

    def objective(pose):
        r = homog @ pose_matrix(pose).T - dst
        if whiten is not None:
            r = np.einsum("nij,nj->ni", whiten, r)
        d = np.sqrt(np.sum(r * r, axis=1))
        if robust == "huber":
            return np.sum(np.where(d <= scale, 0.5 * d * d, scale * (d - 0.5 * scale)))
        return 0.5 * np.sum(d * d)

    return scipy.optimize.minimize(objective, np.zeros(3)).x


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1000 pairs, 100 baseline pairs")
    parser.add_argument("--pairs", type=int, help="batched pairs (default 5000, quick 1000)")
    parser.add_argument("--baseline-pairs", type=int, help="scipy pairs (default 200, quick 100)")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs of each batched call (median)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds of the baseline and the batched fit (default 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline-norm", choices=["l2", "spectral"], default="l2",
                        help="plain baseline: l2, the norm of all residuals (default); spectral: what np.linalg.norm(r, 2) computes in the released code")
    parser.add_argument("--sweep-pairs", help="comma list of batch sizes for the sweep against the read-once bound "
                        "(default 1024,5120,49152; quick 1024; empty: no sweep)")
    parser.add_argument("--sweep-points", help="comma list of points per pair for the sweep (default 20,200,2000; quick 20,200)")
    parser.add_argument("--sweep-rounds", type=int, default=3, help="alternating rounds of each fit and the bound in the sweep (default 3)")
    parser.add_argument("--sweep-repeats", type=int, default=3, help="timed runs of each call in the sweep (median; default 3)")
    add_output_options(parser, "fit_speed")
    args = parser.parse_args(argv)
    args.out = output_path(args, "fit_speed")

    pairs = args.pairs or (1000 if args.quick else 5000)
    n_base = args.baseline_pairs or (100 if args.quick else 200)
    if pairs < 1 or not 1 <= n_base <= pairs:
        parser.error("need 1 <= --baseline-pairs <= --pairs")
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    counts = lambda text, default: [int(v) for v in (default if text is None else text).split(",") if v.strip()]
    try:
        sweep_pair_counts = counts(args.sweep_pairs, "1024" if args.quick else "1024,5120,49152")
        sweep_point_counts = counts(args.sweep_points, "20,200" if args.quick else "20,200,2000")
    except ValueError:
        parser.error("--sweep-pairs and --sweep-points take comma lists of whole numbers")
    if any(v < 1 for v in sweep_pair_counts + sweep_point_counts):
        parser.error("--sweep-pairs and --sweep-points must be positive")
    if args.sweep_rounds < 1 or args.sweep_repeats < 1:
        parser.error("--sweep-rounds and --sweep-repeats must be at least 1")

    import jax
    import jax.numpy as jnp

    from motsfusion_jax.core import fit_se2

    print(f"generating {pairs} pairs (seed {args.seed}) ...", flush=True)
    src, dst, valid, true_pose, centres, cameras = make_pairs(pairs, args.seed)
    info = information_matrices(src, dst, valid, cameras)
    subset = np.sort(np.random.default_rng(args.seed + 1).choice(pairs, size=n_base, replace=False))
    device_inputs = [jnp.asarray(a.astype(np.float32)) for a in (src, dst)] + [jnp.asarray(valid)]
    device_info = jnp.asarray(info.astype(np.float32))
    norm_ord = None if args.baseline_norm == "l2" else 2

    results = {}
    for name, spec in OBJECTIVES.items():
        robust = spec.get("robust")
        with_info = spec.get("information", False)
        options = dict(robust=robust, **({"information": device_info} if with_info else {}))
        call = lambda: fit_se2(*device_inputs, **options)
        base_rounds, batched_rounds, times = [], [], []
        for r in range(args.rounds):
            print(f"{name}, round {r + 1} of {args.rounds}: scipy.optimize.minimize on {n_base} pairs, fit_se2 on {pairs} ...", flush=True)
            base_pose = np.zeros((n_base, 3))
            start = time.perf_counter()
            for k, b in enumerate(subset):
                n = valid[b].sum()
                if name == "plain":
                    base_pose[k] = baseline_fit(src[b, :n], dst[b, :n], norm_ord)  # the released code
                else:
                    base_pose[k] = scipy_fit(src[b, :n], dst[b, :n], info[b, :n] if with_info else None, robust)
            base_rounds.append((time.perf_counter() - start) / n_base * 1e6)
            median_s, run_times = time_batched(call, args.repeats)
            batched_rounds.append(median_s / pairs * 1e6)
            times += run_times
        ratios = [b / f for b, f in zip(base_rounds, batched_rounds)]
        baseline_us, us = float(np.median(base_rounds)), float(np.median(batched_rounds))
        fit = call()
        pose = np.asarray(fit.transform.pose, dtype=np.float64)
        trans, rot = motion_errors(pose, true_pose, centres)
        base_trans, base_rot = motion_errors(base_pose, true_pose[subset], centres[subset])
        results[name] = dict(
            us_per_pair=us,
            run_seconds=times,
            baseline_us_per_pair=baseline_us,
            speedup=float(np.median(ratios)),
            speedup_range=[min(ratios), max(ratios)],
            rounds=dict(baseline_us_per_pair=base_rounds, batched_us_per_pair=batched_rounds, speedup=ratios),
            converged_fraction=float(np.mean(np.asarray(fit.converged))),
            median_trans_err_m_all=float(np.median(trans)),
            median_rot_err_rad_all=float(np.median(rot)),
            median_trans_err_m_subset=float(np.median(trans[subset])),
            median_rot_err_rad_subset=float(np.median(rot[subset])),
            baseline_median_trans_err_m=float(np.median(base_trans)),
            baseline_median_rot_err_rad=float(np.median(base_rot)),
            # how far the batched fit moves the object centre from where scipy's optimum of the same objective moves it
            median_centre_difference_to_baseline_m=float(np.median(motion_errors(pose[subset], base_pose, centres[subset])[0])),
        )

    sweep, padding = [], None
    if sweep_pair_counts and sweep_point_counts:
        print("sweep against the read-once bound:", flush=True)
        base = (src, dst, valid, cameras)
        sweep = run_sweep(base, sweep_pair_counts, sweep_point_counts, args.sweep_rounds, args.sweep_repeats, args.seed + 2)
        if 5120 in sweep_pair_counts:  # the padding of a batch just below that bucket
            padding = padding_cost(base, args.sweep_rounds, args.sweep_repeats, args.seed + 3)

    plain = results["plain"]
    report = dict(
        pairs=pairs,
        points_per_pair_max=MAX_POINTS,
        baseline_pairs=n_base,
        baseline_norm=args.baseline_norm,
        baseline_us_per_pair=plain["baseline_us_per_pair"],
        batched_us_per_pair=plain["us_per_pair"],
        speedup=plain["speedup"],
        speedup_range=plain["speedup_range"],
        rounds=args.rounds,
        baseline_median_trans_err_m=plain["baseline_median_trans_err_m"],
        batched_median_trans_err_m=plain["median_trans_err_m_subset"],
        baseline_median_rot_err_rad=plain["baseline_median_rot_err_rad"],
        batched_median_rot_err_rad=plain["median_rot_err_rad_subset"],
        batched_dtype="float32",
        repeats=args.repeats,
        seed=args.seed,
        objectives=results,
        sweep=sweep,
        padding=padding,
        device=f"{jax.default_backend()} ({jax.devices()[0].device_kind})",
        jax_version=jax.__version__,
        python=platform.python_version(),
        command=command_line(argv),
    )

    print()
    print(f"{pairs} pairs, <= {MAX_POINTS} points, device {report['device']}; errors on the {n_base} baseline pairs")
    print(f"{'objective':<16} {'scipy us':>10} {'fit_se2 us':>11} {'speed-up (range)':>22} {'scipy err m/rad':>16} {'fit_se2 err m/rad':>18} {'converged':>9}")
    for name, r in results.items():
        span = f"{r['speedup']:.0f} ({r['speedup_range'][0]:.0f}-{r['speedup_range'][1]:.0f})"
        print(f"{name:<16} {r['baseline_us_per_pair']:>10.0f} {r['us_per_pair']:>11.2f} {span:>22} "
              f"{r['baseline_median_trans_err_m']:>8.4f}/{r['baseline_median_rot_err_rad']:.4f} "
              f"{r['median_trans_err_m_subset']:>9.4f}/{r['median_rot_err_rad_subset']:.4f} {r['converged_fraction']:>9.3f}")
    print()
    if padding:
        print(f"padding: 5000 pairs (padded to 5120) {padding['ms_5000_pairs_padded']:.2f} ms, 5120 pairs "
              f"{padding['ms_5120_pairs']:.2f} ms ({padding['ratio']:.2f}x)")
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
