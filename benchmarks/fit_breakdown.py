"""Where the batched se(2) fit spends its time: its pieces timed one by one against the read-once bound.

On one batch (default 5120 pairs of 200 points resampled from `fit_speed.py`'s
realistic pairs, float32, all points valid), in one process, each piece
jit-compiled on its own and timed as the median of ``--repeats`` calls, over
``--rounds`` alternating rounds (median of the rounds):

  read-once bound   a jitted sum over the arrays the fit reads
  validity          which points are usable (finite, valid, positive weight)
  moments pass      validity, the shift and one solve's sums (one variadic reduce)
  closed form       the moments and the plain minimiser from them
  plain fit         the whole plain fit: moments, minimiser, the summary pass, covariance
  per-pair work     the plain fit of the same pairs with 2 points each: what does not scale with points
  whitened moments  the sums with information matrices
  Gauss-Newton      the vmapped optimistix solve alone, on those moments
  whitened fit      the whole whitened fit
  huber fit, whitened+huber fit

and counts the Gauss-Newton steps of the whitened solves on the realistic pairs.

docs/core.md discusses the numbers.

    python benchmarks/fit_breakdown.py            # 5120 pairs of 200 points, about a minute
    python benchmarks/fit_breakdown.py --pairs 49152
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fit_speed import information_matrices, make_pairs, sweep_pairs, time_batched  # noqa: E402
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=5120, help="pairs in the batch (default 5120, a bucket: nothing padded)")
    parser.add_argument("--points", type=int, default=200, help="points per pair (default 200)")
    parser.add_argument("--repeats", type=int, default=7, help="timed calls of each piece per round (median)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds over the pieces (median)")
    parser.add_argument("--seed", type=int, default=0)
    add_output_options(parser, "fit_breakdown")
    args = parser.parse_args(argv)
    if args.pairs < 1 or args.points < 3 or args.repeats < 1 or args.rounds < 1:
        parser.error("need --pairs >= 1, --points >= 3, --repeats >= 1 and --rounds >= 1")
    args.out = output_path(args, "fit_breakdown")

    import jax
    import jax.numpy as jnp

    from motsfusion_jax.core import fit as F

    src0, dst0, valid0, _, _, cameras0 = make_pairs(1000, args.seed)
    base = (src0, dst0, valid0, cameras0)
    src, dst, valid, info = (jax.device_put(a) for a in sweep_pairs(base, args.pairs, args.points, args.seed + 1))
    tiny = [jax.device_put(a) for a in sweep_pairs(base, args.pairs, 2, args.seed + 1)]
    tol = np.float32(1e-5)
    flat = lambda s, d, v, i=None, robust=None: F._fit_se2_flat(
        s, d, v, None, i, np.float32(0.3), tol, tol, robust=robust, robust_iterations=4 if robust else 0,
        max_steps=20, init="closed_form")
    points = lambda s, d, v, i=None: F._points(s, d, v, None, i)
    validity = jax.jit(lambda s, d, v: points(s, d, v).ok)
    moments = jax.jit(lambda s, d, v: (lambda p: F._moments(p, p.w))(points(s, d, v)))
    closed = jax.jit(lambda s, d, v: (lambda m: (m, m.minimiser()))(moments(s, d, v)))
    info_moments = jax.jit(lambda s, d, v, i: (lambda p: F._information_moments(p, p.w))(points(s, d, v, i)))
    m_info = info_moments(src, dst, valid, info)
    gauss_newton = jax.jit(lambda m: F._gauss_newton(m, "closed_form", 20, tol, tol))
    read = jax.jit(lambda *arrays: sum(jnp.sum(a) for a in arrays))
    pieces = {
        "read-once bound": lambda: read(src, dst, valid),
        "read-once bound, with information": lambda: read(src, dst, valid, info),
        "validity": lambda: validity(src, dst, valid),
        "moments pass": lambda: moments(src, dst, valid),
        "closed form": lambda: closed(src, dst, valid),
        "plain fit": lambda: flat(src, dst, valid),
        "per-pair work (2 points a pair)": lambda: flat(*tiny[:3]),
        "whitened moments": lambda: info_moments(src, dst, valid, info),
        "Gauss-Newton": lambda: gauss_newton(m_info),
        "whitened fit": lambda: flat(src, dst, valid, info),
        "huber fit": lambda: flat(src, dst, valid, robust="huber"),
        "whitened+huber fit": lambda: flat(src, dst, valid, info, robust="huber"),
    }
    times: dict[str, list[float]] = {name: [] for name in pieces}
    for r in range(args.rounds):
        print(f"round {r + 1} of {args.rounds} ...", flush=True)
        for name, fn in pieces.items():
            times[name].append(time_batched(fn, args.repeats)[0] / args.pairs * 1e6)
    us = {name: float(np.median(t)) for name, t in times.items()}
    # how many Gauss-Newton steps the whitened solves take, on fit_speed's realistic pairs themselves
    steps_of = jax.jit(lambda s, d, v, i: F._gauss_newton(info_moments(s, d, v, i), "closed_form", 20, tol, tol, steps=True)[1])
    real_info = information_matrices(src0, dst0, valid0, cameras0).astype(np.float32)
    steps = np.asarray(steps_of(src0.astype(np.float32), dst0.astype(np.float32), valid0, real_info))
    gn_steps = {"pairs": int(len(steps)), "within_2": float(np.mean(steps <= 2)), "at_most_steps_20": float(np.mean(steps >= 20)),
                "histogram": np.bincount(steps, minlength=21).tolist()}
    bound, bound_info = us["read-once bound"], us["read-once bound, with information"]
    rows = []
    for name, value in us.items():
        ref = bound_info if ("whitened" in name or name == "Gauss-Newton") else bound
        rows.append({"piece": name, "us_per_pair": value, "over_bound": value / ref})
    print(f"\n{args.pairs} pairs of {args.points} points, float32, device {jax.default_backend()}")
    print(f"{'piece':<36} {'us/pair':>9} {'x bound':>8}")
    for row in rows:
        print(f"{row['piece']:<36} {row['us_per_pair']:>9.3f} {row['over_bound']:>8.1f}")
    print(f"Gauss-Newton steps on fit_speed's {gn_steps['pairs']} pairs: {100 * gn_steps['within_2']:.1f} % within 2, "
          f"{100 * gn_steps['at_most_steps_20']:.1f} % ran out of their 20")
    write_report(args.out, {
        "pairs": args.pairs, "points": args.points, "repeats": args.repeats, "rounds": args.rounds, "seed": args.seed,
        "pieces": rows, "rounds_us_per_pair": times, "gauss_newton_steps": gn_steps,
        "device": f"{jax.default_backend()} ({jax.devices()[0].device_kind})", "jax_version": jax.__version__,
        "python": platform.python_version(), "command": command_line(argv),
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
