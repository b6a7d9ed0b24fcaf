"""The fitting benchmark runs end to end at a tiny size and writes every promised key.

Nothing here looks at timings: only that the script works and that its
numbers are consistent (the batched fit reaches the baseline's optimum).
"""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from baseline import pose_matrix  # noqa: E402  (benchmarks/baseline.py, the released per-pair fit)


def load_benchmark():
    spec = importlib.util.spec_from_file_location("fit_speed", ROOT / "benchmarks" / "fit_speed.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generated_pairs_have_the_promised_shape():
    bench = load_benchmark()
    src, dst, valid, pose, centres, cameras = bench.make_pairs(30, seed=3)
    counts = valid.sum(1)
    assert src.shape == (30, bench.MAX_POINTS, 2) and dst.shape == src.shape
    assert counts.min() >= 20 and counts.max() <= 200
    assert np.all(valid[:, :20])  # valid points first, padding after
    assert np.all(np.abs(pose[:, 2]) < 0.5)


def test_baseline_recovers_a_noise_free_motion():
    bench = load_benchmark()
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 2)) + [3.0, 20.0]
    true = np.array([0.4, -0.2, 0.05])
    dst = src @ pose_matrix(true)[:, :2].T + true[:2]
    np.testing.assert_allclose(bench.baseline_fit(src, dst), true, atol=1e-4)


@pytest.mark.slow
def test_benchmark_writes_its_report(tmp_path):
    bench = load_benchmark()
    out = tmp_path / "fit.json"
    assert bench.main(["--pairs", "24", "--baseline-pairs", "6", "--repeats", "1", "--rounds", "3",
                       "--sweep-pairs", "64", "--sweep-points", "20", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    for key in (
        "pairs", "points_per_pair_max", "baseline_us_per_pair", "batched_us_per_pair", "speedup",
        "baseline_median_trans_err_m", "batched_median_trans_err_m",
        "baseline_median_rot_err_rad", "batched_median_rot_err_rad",
    ):
        assert key in report
    assert report["pairs"] == 24 and report["points_per_pair_max"] == 200
    # the sweep: every objective against the read-once bound on the same arrays
    assert [(r["pairs"], r["points"]) for r in report["sweep"]] == [(64, 20)] * 4
    assert {r["objective"] for r in report["sweep"]} == set(bench.OBJECTIVES)
    for row in report["sweep"]:
        lo, hi = row["over_bound_range"]
        assert row["us_per_pair"] > 0 and row["bound_us_per_pair"] > 0 and lo <= row["over_bound"] <= hi
    assert report["made"]["command"] == report["command"] and report["made"]["packages"]["jax"]  # what made it
    # the speed-up is the median of the alternating rounds' ratios, each round's baseline over its batched time
    rounds = report["objectives"]["plain"]["rounds"]
    ratios = [b / f for b, f in zip(rounds["baseline_us_per_pair"], rounds["batched_us_per_pair"])]
    assert len(ratios) == report["rounds"] == 3 and report["speedup"] == np.median(ratios)
    assert report["speedup_range"] == [min(ratios), max(ratios)]
    # same least-squares optimum on the same pairs
    assert abs(report["batched_median_trans_err_m"] - report["baseline_median_trans_err_m"]) < 1e-3
    # and for every objective, scipy on that objective reaches what fit_se2 finds
    assert set(report["objectives"]) == {"plain", "whitened", "huber", "whitened+huber"}
    for name, row in report["objectives"].items():
        assert row["speedup_range"][0] <= row["speedup"] <= row["speedup_range"][1]
        assert row["median_centre_difference_to_baseline_m"] < 0.02, (name, row)


@pytest.mark.slow
def test_whitened_baseline_reaches_the_batched_information_fit():
    from baseline import baseline_fit_pairs

    from motsfusion_jax.core import fit_se2

    rng = np.random.default_rng(1)
    n = 40
    src = np.zeros((2, n, 3))
    src[..., 0], src[..., 2] = rng.normal(size=(2, n)) * 1.5 + 4.0, rng.normal(size=(2, n)) * 0.8 + 35.0
    true = np.array([0.3, 1.1, 0.02])
    dst = src.copy()
    dst[..., [0, 2]] = src[..., [0, 2]] @ pose_matrix(true)[:, :2].T + true[:2] + rng.normal(scale=0.1, size=(2, n, 2))
    a = rng.normal(size=(2, n, 2, 2))
    info = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(2)  # random positive-definite information matrices
    valid = np.ones((2, n), bool)
    base = baseline_fit_pairs(src, dst, valid, info)
    fit = fit_se2(src, dst, valid, information=info)
    np.testing.assert_allclose(base["xi"], np.asarray(fit.xi), atol=1e-3)  # BFGS stops at about 1e-4 relative
    np.testing.assert_allclose(base["reduced_chi2"], np.asarray(fit.reduced_chi2), rtol=1e-4)


def test_lof_benchmark_writes_its_report(tmp_path):
    spec = importlib.util.spec_from_file_location("lof_speed", ROOT / "benchmarks" / "lof_speed.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "lof.json"
    assert bench.main(["--frames", "6", "--repeats", "1", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["identical_masks"] is True and report["chunks"] >= 1
    assert report["speedup"] == report["top_k_ms_per_chunk"] / report["host_ms_per_chunk"]


@pytest.mark.slow
def test_device_check_runs_and_compares_against_a_cpu_process(tmp_path):
    """The GPU check at a tiny size on the CPU, the comparison forced: a CPU process against itself
    must give the same records and metrics."""
    spec = importlib.util.spec_from_file_location("device_check", ROOT / "benchmarks" / "device_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "device.json"
    assert module.main(["--pairs", "32", "--repeats", "1", "--lof-frames", "4", "--frames", "0:5", "--compare", "always",
                        "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["backend"] == "cpu" and set(report["fit"]["32"]) == {"plain_us_per_pair", "whitened_us_per_pair"}
    assert report["lof"]["ms_per_chunk"] > 0 and report["tracker"]["frames"] == 5
    c = report["comparison"]
    assert c["identical_metrics"] and c["only_on_device"] == c["only_on_cpu"] == 0 and c["records"][0] > 0


@pytest.mark.slow
def test_scaling_benchmark_runs_track_per_setting_and_estimates_a_cluster(tmp_path):
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    root = tmp_path / "root"
    for name, seed in (("a", 1), ("b", 2)):
        write_sequence(synth_street(seed=seed, num_frames=4, name=name), SensorConfig(seed=seed), root, progress=False)
    spec = importlib.util.spec_from_file_location("scaling", ROOT / "benchmarks" / "scaling.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "scaling.json"
    assert module.main(["--seq-root", str(root), "--settings", "local1,local2", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["frames"] == 8 and report["runs"]["local2"]["identical_files"]
    assert all(r["peak_rss_gb"] > 0.05 for r in report["runs"].values())  # a JAX process, not the wrapper's own size
    minutes = [row["minutes"] for row in report["cluster_estimate"]]
    assert minutes == sorted(minutes, reverse=True) and minutes[-1] > 0  # more machines never take longer
    # the longest sequence (0019, 1059 frames) bounds the cluster: one task cannot be split
    longest = report["startup_s"] + 1059 * report["seconds_per_frame_per_core_all_busy"]
    assert abs(minutes[-1] * 60 - longest) < 1e-6 * longest + 1e-9


@pytest.mark.slow
def test_e2e_benchmark_times_decoding_track_and_replay_side_by_side(tmp_path):
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    root = tmp_path / "root"
    write_sequence(synth_street(seed=1, num_frames=4, name="a"), SensorConfig(seed=1), root, progress=False)
    spec = importlib.util.spec_from_file_location("e2e_speed", ROOT / "benchmarks" / "e2e_speed.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    kitti = ROOT.parent / "shared" / "kitti"
    replay = ["--kitti-root", str(kitti), "--replay-seq", "0001", "--replay-frames", "0:2"] if (kitti / "poses" / "0001.txt").is_file() else []
    out = tmp_path / "e2e.json"
    assert module.main(["--seq-root", str(root), "--seq", "a", "--repeats", "1", "--memory-frames", "3", *replay, "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["frames"] == 4 and report["decode"]["one_thread"]["files"] == 4 + 3 + 3  # disparity, both flows
    assert report["track"]["identical_results"] and len(report["track"]["warm_wall_s"]) == 1
    assert report["in_memory"]["frames"] == 3 and set(report["in_memory"]["stages_s"]) >= {"tracklets", "fusion", "recovery"}
    assert all(v > 0 for v in report["ms_per_frame"].values())
    if replay:
        assert report["replay"]["frames"] == 2 and report["replay"]["render_encode_write"]["bytes"] > 0
