"""Speed of every tracking stage per frame, inputs in memory, and the batched fit against the scipy loop.

On a KITTI-replay sequence (default 0001, frames 0-100, stereo depth,
simulated detections; the synthetic street without a KITTI folder: --kitti-root or $MOTSFUSION_KITTI_ROOT):

- stage 1 (2D tracklets) and the result masks;
- stage 3 fusion, stage 4 merging, stage 5 recovery with the batched se(2) fit
  (budget: fusion + merging + recovery 10 ms per frame);
- the batched pair fit's own time inside stage 3 and its share of stages 1-5;
- the same run with the released per-pair scipy fit in place of the batched
  call (``fit=baseline.scipy_fit``), side by side, and how far the two runs'
  tracking results differ.

Medians of ``--repeats`` runs after one warm-up run (compilation excluded and
reported separately).

``--against CHECKOUT`` times another version of the tracker (a git checkout, say
``git worktree add /tmp/old COMMIT``) in the same process: its package is
imported under another name, both render the same sequence, and their runs
alternate, so the machine's drift falls on both alike; it reports each
version's per-stage medians, the median of the run-by-run ratios, and each
version's pair fit time and share (each version's own ``fusion.batched_fit``).

    python benchmarks/pipeline_speed.py [--kitti-root DIR] [--seq 0001] [--frames 0:100] [--repeats 3] [--against CHECKOUT]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from motsfusion_jax import scenes as this_scenes
from motsfusion_jax.host.formats.kitti import read_poses
from motsfusion_jax.host.sequence import Sequence
from motsfusion_jax.scenes import generate
from motsfusion_jax.scenes.replay import parse_frame_range
from motsfusion_jax.tracking import load_config, track_sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import scipy_fit  # noqa: E402
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

STAGE1_BUDGET_MS = 5.0
STAGES_3_5_BUDGET_MS = 10.0


def materialised(seq: Sequence) -> Sequence:
    """The same sequence with every per-frame input computed once and held in memory."""
    return seq.in_memory()


def compare(a, b) -> dict:
    """How far two tracking results differ: identical records, links, motions."""
    ra = {(r.frame, r.track_id, r.rle) for r in a.tracks.records}
    rb = {(r.frame, r.track_id, r.rle) for r in b.tracks.records}
    xa = np.concatenate([m.xi for m in a.motions.values() if len(m.xi)])
    xb = np.concatenate([b.motions[k].xi for k, m in a.motions.items() if len(m.xi)])
    la = {(l.earlier, l.later) for l in a.merge.links}
    lb = {(l.earlier, l.later) for l in b.merge.links}
    return {
        "records": [len(ra), len(rb)], "identical_records_fraction": len(ra & rb) / max(len(ra | rb), 1),
        "links": [len(la), len(lb)], "common_links": len(la & lb),
        "recovered": [sum(len(t.frames) for t in a.recovered), sum(len(t.frames) for t in b.recovered)],
        "median_abs_xi_difference": [float(v) for v in np.median(np.abs(xa - xb), axis=0)],
    }


class TimedFit:
    """A tracker's pair fit (`fusion.batched_fit`, or another version's) that also adds up the seconds it takes.

    Passed as ``track_sequence(..., fit=)``; the fit returns host arrays, so the time is the fit's own."""

    def __init__(self, fit):
        self.fit, self.seconds = fit, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fit(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def other_version(checkout: Path):
    """The package of another checkout (``CHECKOUT/src/motsfusion_jax``), imported as ``motsfusion_against``
    (its modules import each other relatively, so the copy is self-contained)."""
    import importlib
    import shutil
    import tempfile

    package = checkout / "src" / "motsfusion_jax"
    if not (package / "__init__.py").is_file():
        raise SystemExit(f"--against {checkout}: no src/motsfusion_jax there (give the root of a checkout)")
    home = Path(tempfile.mkdtemp(prefix="motsfusion-against-"))
    shutil.copytree(package, home / "motsfusion_against")
    sys.path.insert(0, str(home))
    return {name: importlib.import_module(f"motsfusion_against.{name}") for name in ("scenes", "tracking", "tracking.fusion")}


def compare_versions(args, argv, make_scene, source) -> int:
    """This version and ``args.against``'s, alternating in one process: per-stage medians and run-by-run ratios."""
    other = other_version(args.against)
    stages = ("tracklets", "fusion", "merging", "recovery")
    from motsfusion_jax.tracking.fusion import batched_fit

    versions = {"this": (this_scenes, load_config, track_sequence, batched_fit),
                "against": (other["scenes"], other["tracking"].load_config, other["tracking"].track_sequence,
                            other["tracking.fusion"].batched_fit)}
    prepared = {}
    for name, (scenes, load, track, fit) in versions.items():
        print(f"rendering {source} for {name} ...", flush=True)
        seq = scenes.generate(make_scene(scenes))[0].in_memory()
        prepared[name] = (seq, load(None), track, fit)
        track(seq, "full", prepared[name][1], cache={}, fit=fit)  # warm-up: compilation
    times = {name: [] for name in versions}
    fit_ms = {name: [] for name in versions}
    for r in range(args.repeats):
        for name in (list(versions) if r % 2 == 0 else list(versions)[::-1]):
            seq, configs, track, fit = prepared[name]
            timed = TimedFit(fit)
            seconds = track(seq, "full", configs, cache={}, fit=timed).seconds
            times[name].append([1e3 * seconds[k] / seq.num_frames for k in stages])
            fit_ms[name].append(1e3 * timed.seconds / seq.num_frames)
    t = {name: np.array(v) for name, v in times.items()}
    s35 = {name: v[:, 1:].sum(axis=1) for name, v in t.items()}
    ratio = s35["this"] / s35["against"]
    # stages 1-5 as well: a version that runs stages 1 and 3 frame by frame together splits their time differently
    s15 = {name: v.sum(axis=1) for name, v in t.items()}
    ratio_all = s15["this"] / s15["against"]
    report = {"source": source, "against": str(args.against), "repeats": args.repeats,
              "ms_per_frame": {name: dict(zip(stages, np.median(v, axis=0).tolist())) for name, v in t.items()},
              "fusion_merging_recovery_ms_per_frame": {name: float(np.median(v)) for name, v in s35.items()},
              "ratio_this_over_against": {"median": float(np.median(ratio)), "quartiles": np.percentile(ratio, [25, 75]).tolist()},
              "stages_1_to_5_ms_per_frame": {name: float(np.median(v)) for name, v in s15.items()},
              "ratio_stages_1_to_5": {"median": float(np.median(ratio_all)), "quartiles": np.percentile(ratio_all, [25, 75]).tolist()},
              # the batched pair fit inside stage 3: its time per frame and its share of stages 1-5, run by run
              "fit_ms_per_frame": {name: float(np.median(v)) for name, v in fit_ms.items()},
              "fit_share_of_stages_1_to_5": {name: float(np.median(np.array(fit_ms[name]) / s15[name])) for name in versions},
              "command": command_line(argv)}
    print(f"{source}: median of {args.repeats} alternating runs each, ms per frame")
    print(f"  {'':<10}" + "".join(f"{k:>11}" for k in stages) + f"{'stages 3-5':>12}")
    for name in versions:
        row = report["ms_per_frame"][name]
        print(f"  {name:<10}" + "".join(f"{row[k]:>11.2f}" for k in stages) + f"{report['fusion_merging_recovery_ms_per_frame'][name]:>12.2f}")
    q = report["ratio_this_over_against"]
    print(f"  stages 3-5, this / against, run by run: median {q['median']:.3f} (quartiles {q['quartiles'][0]:.3f}-{q['quartiles'][1]:.3f})")
    q = report["ratio_stages_1_to_5"]
    print(f"  stages 1-5 ({report['stages_1_to_5_ms_per_frame']['this']:.2f} against {report['stages_1_to_5_ms_per_frame']['against']:.2f}"
          f" ms/frame), run by run: median {q['median']:.3f} (quartiles {q['quartiles'][0]:.3f}-{q['quartiles'][1]:.3f})")
    share = report["fit_share_of_stages_1_to_5"]
    print("  the batched pair fit: " + ", ".join(
        f"{name} {report['fit_ms_per_frame'][name]:.2f} ms/frame ({100 * share[name]:.1f} % of stages 1-5)" for name in versions))
    write_report(args.out, report)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti-root", type=Path, default=os.environ.get("MOTSFUSION_KITTI_ROOT"),
                        help="KITTI tracking folder (default $MOTSFUSION_KITTI_ROOT; without one: the synthetic street only)")
    parser.add_argument("--seq", default="0001")
    parser.add_argument("--frames", default="0:100", help="frame range A:B of the replay (default 0:100)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-baseline", action="store_true", help="skip the scipy run")
    parser.add_argument("--against", type=Path, help="a checkout of another version: its runs alternate with this one's "
                                                      "in this process (no scipy run then)")
    add_output_options(parser, "pipeline_speed")
    args = parser.parse_args(argv)
    args.out = output_path(args, "pipeline_speed")

    if args.kitti_root and (Path(args.kitti_root) / "poses" / f"{args.seq}.txt").is_file():
        frames = parse_frame_range(args.frames, len(read_poses(args.kitti_root / "poses" / f"{args.seq}.txt")))
        make_scene = lambda scenes: scenes.replay_kitti(args.kitti_root, args.seq, frames=frames)  # noqa: E731
        source = f"KITTI replay {args.seq} frames {frames[0]}-{frames[1]}"
    else:
        make_scene = lambda scenes: scenes.synth_street(seed=0, num_frames=100)  # noqa: E731
        source = "synthetic street (no KITTI folder found)"
    if args.against is not None:
        return compare_versions(args, argv, make_scene, source)
    scene = make_scene(this_scenes)
    print(f"rendering {source} ...", flush=True)
    seq = materialised(generate(scene)[0])
    detections = float(np.mean([len(seq.detections(t)) for t in range(seq.num_frames)]))
    configs = load_config(None)

    from motsfusion_jax.tracking.fusion import batched_fit

    def run(fit=None):
        cache: dict = {}
        return track_sequence(seq, "full", configs, cache=cache, fit=fit)

    start = time.perf_counter()
    warm = run()
    first_seconds = time.perf_counter() - start
    timers = [TimedFit(batched_fit) for _ in range(args.repeats)]
    runs = [run(timer) for timer in timers]
    fit_ms = [1e3 * timer.seconds / seq.num_frames for timer in timers]
    per_stage = {k: 1e3 * float(np.median([r.seconds[k] for r in runs])) / seq.num_frames for k in warm.seconds}
    stages_3_5 = sum(per_stage[k] for k in ("fusion", "merging", "recovery"))
    report = {
        "source": source, "frames": seq.num_frames, "image_size": list(seq.image_size), "detections_per_frame": detections,
        "repeats": args.repeats, "ms_per_frame": per_stage, "fusion_merging_recovery_ms_per_frame": stages_3_5,
        "stage1_budget_ms": STAGE1_BUDGET_MS, "stages_3_5_budget_ms": STAGES_3_5_BUDGET_MS,
        "first_run_seconds_with_compilation": first_seconds,
        "fit_ms_per_frame": float(np.median(fit_ms)),
        "fit_share_of_stages_1_to_5": float(np.median([f / (1e3 * sum(r.seconds[k] for k in ("tracklets", "fusion", "merging", "recovery"))
                                                          / seq.num_frames) for f, r in zip(fit_ms, runs)])),
        "pairs_fitted": int(sum(len(m.xi) for m in warm.motions.values())),
        "merges": len(warm.merge.links), "recovered": sum(len(t.frames) for t in warm.recovered),
    }
    print(f"{source}: {seq.num_frames} frames, {detections:.1f} detections per frame, {report['pairs_fitted']} pairs; "
          f"median of {args.repeats} runs, ms per frame:")
    for k, v in per_stage.items():
        print(f"  {k:<12} {v:8.2f}")
    print(f"  the batched pair fit {report['fit_ms_per_frame']:.2f} ms/frame, {100 * report['fit_share_of_stages_1_to_5']:.1f} % of stages 1-5")
    print(f"  fusion + merging + recovery {stages_3_5:.2f} ms/frame (budget {STAGES_3_5_BUDGET_MS:.0f}); "
          f"stage 1 {per_stage['tracklets']:.2f} (budget {STAGE1_BUDGET_MS:.0f})")
    if not args.no_baseline:
        print("the same with the released per-pair scipy fit ...", flush=True)
        base = run(scipy_fit)
        base_stage = {k: 1e3 * v / seq.num_frames for k, v in base.seconds.items()}
        base_3_5 = sum(base_stage[k] for k in ("fusion", "merging", "recovery"))
        report["scipy_baseline_ms_per_frame"] = base_stage
        report["scipy_fusion_merging_recovery_ms_per_frame"] = base_3_5
        report["speedup_fusion"] = base_stage["fusion"] / per_stage["fusion"]
        report["speedup_fusion_merging_recovery"] = base_3_5 / stages_3_5
        report["difference"] = compare(warm, base)
        print(f"  scipy fusion {base_stage['fusion']:.1f} ms/frame vs batched {per_stage['fusion']:.1f}: "
              f"{report['speedup_fusion']:.1f}x; stages 3-5 {base_3_5:.1f} vs {stages_3_5:.1f}: {report['speedup_fusion_merging_recovery']:.1f}x")
        d = report["difference"]
        print(f"  results: {100 * d['identical_records_fraction']:.1f} % of records identical, links {d['links']} "
              f"({d['common_links']} common), recovered {d['recovered']}, median |xi| difference {np.round(d['median_abs_xi_difference'], 4).tolist()}")
    report["command"] = command_line(argv)
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
