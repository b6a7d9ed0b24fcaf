"""The command line skeleton."""

import re
import subprocess
import sys

import pytest

from motsfusion_jax.front.cli import main


def test_info_reports_the_jax_backend(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "motsfusion-jax" in out and "backend cpu" in out and "device" in out


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: motsfusion-jax" in capsys.readouterr().err


def test_module_entry_point_runs():
    done = subprocess.run([sys.executable, "-m", "motsfusion_jax", "--version"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("motsfusion-jax ")


@pytest.mark.slow
def test_tracking_in_worker_processes_and_ray_tasks_writes_the_same_files(tmp_path):
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    root = tmp_path / "root"
    for name, seed in (("a", 1), ("b", 2)):
        write_sequence(synth_street(seed=seed, num_frames=5, name=name), SensorConfig(seed=seed), root, progress=False)
    outs, said = {}, {}
    try:
        import ray  # noqa: F401  (the [ray] extra, not the [test] one)
        runs = ("1", "2", "ray")
    except ImportError:
        runs = ("1", "2")
    for run in runs:
        out = tmp_path / f"w{run}"
        how = ["--executor", "ray", "--workers", "2", "--boxes-out", str(tmp_path / "ray-boxes")] if run == "ray" else [
            "--workers", run, "--boxes-out", str(tmp_path / f"w{run}-boxes")]
        done = subprocess.run([sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(root), "--out", str(out),
                               "--mode", "full", *how], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        outs[run], said[run] = out, done
    assert "in 2 worker processes" in said["2"].stderr
    for run in runs[1:]:  # the workers' stages reach the driver's bar
        assert re.search(r"(2D tracklets|fusion|recovery) [ab] \d+/\d+", said[run].stderr), said[run].stderr
    for name in ("a", "b"):
        assert (outs["1"] / f"{name}.txt").read_bytes() == (outs["2"] / f"{name}.txt").read_bytes()
    if "ray" not in runs:
        pytest.skip("Ray is not installed (pip install -e '.[ray]'): worker processes checked, Ray tasks not")
    assert "as Ray tasks" in said["ray"].stderr
    for name in ("a", "b"):
        assert (outs["1"] / f"{name}.txt").read_bytes() == (outs["ray"] / f"{name}.txt").read_bytes()
        assert (tmp_path / "w1-boxes" / f"{name}.txt").read_bytes() == (tmp_path / "ray-boxes" / f"{name}.txt").read_bytes()
        assert (outs["ray"] / "details" / f"{name}.json").is_file()
        assert f"-> {outs['ray'] / name}.txt" in said["ray"].stdout  # the line names the results folder, not the task's scratch
    assert not list(outs["ray"].rglob("*.tmp"))


def test_address_needs_the_ray_executor(tmp_path, capsys):
    assert main(["track", "--seq-root", str(tmp_path), "--out", str(tmp_path / "o"), "--address", "auto"]) == 2
    assert "--address needs --executor ray" in capsys.readouterr().err


def _compile_something(env_extra, tmp_path):
    """A fresh process that compiles one small program, with these environment settings."""
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "MOTSFUSION_CACHE", "XDG_CACHE_HOME")}
    env.update(env_extra)
    code = ("import numpy as np\nfrom motsfusion_jax.core import cache_folder, enable_compilation_cache, recentre\n"
            "enable_compilation_cache()\nrecentre(np.zeros((3, 3), np.float32), np.ones((3, 2), np.float32)).block_until_ready()\n"
            "print(cache_folder())\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.slow
def test_persistent_compilation_cache_folder_follows_the_environment(tmp_path):
    ours, theirs, home = tmp_path / "ours", tmp_path / "theirs", tmp_path / "xdg"
    assert _compile_something({"MOTSFUSION_CACHE": str(ours)}, tmp_path) == str(ours)
    assert any(ours.iterdir())  # the program was written for the next process
    jax_own = {"JAX_COMPILATION_CACHE_DIR": str(theirs), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    assert _compile_something({"MOTSFUSION_CACHE": str(ours), **jax_own}, tmp_path) == str(theirs)
    assert any(theirs.iterdir())  # JAX's own settings win
    assert _compile_something({"XDG_CACHE_HOME": str(home)}, tmp_path) == str(home / "motsfusion-jax" / "jax")
    assert any((home / "motsfusion-jax" / "jax").iterdir())
    off = tmp_path / "off"
    assert _compile_something({"MOTSFUSION_CACHE": "", "XDG_CACHE_HOME": str(off)}, tmp_path) == "None"
    assert not off.exists()


def test_replay_of_an_absent_sequence_lists_those_there_and_the_one_meant(tmp_path, capsys):
    (tmp_path / "poses").mkdir()
    for name in ("0001", "0017"):
        (tmp_path / "poses" / f"{name}.txt").write_text("")
    assert main(["replay", "--kitti-root", str(tmp_path), "--seq", "17", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no sequence 17" in err and "the sequences there: 0001, 0017; did you mean 0017?" in err
    assert main(["replay", "--kitti-root", str(tmp_path), "--seq", "0002", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "the sequences there: 0001, 0017)" in err and "did you mean" not in err
    assert not (tmp_path / "out").exists()


def test_eval_on_ground_truth_of_the_other_layout_names_the_option_to_give(tmp_path, capsys):
    boxes, masks, results = tmp_path / "boxes", tmp_path / "masks", tmp_path / "results"
    (boxes / "label_02").mkdir(parents=True)
    (boxes / "label_02" / "0001.txt").write_text("")
    (masks / "instances_txt").mkdir(parents=True)
    (masks / "instances_txt" / "0001.txt").write_text("")
    results.mkdir()
    assert main(["eval", "--gt", str(boxes), "--results", str(results)]) == 2
    assert "holds KITTI tracking labels: give --boxes" in capsys.readouterr().err
    assert main(["eval", "--boxes", "--gt", str(masks), "--results", str(results)]) == 2
    err = capsys.readouterr().err
    assert "label_02: no ground-truth sequences found" in err and "leave out --boxes" in err and "Traceback" not in err


def test_track_on_a_seqmap_naming_an_absent_sequence_says_so_and_names_the_one_meant(tmp_path, capsys):
    for d in ("calib", "poses"):
        (tmp_path / "root" / d).mkdir(parents=True)
        (tmp_path / "root" / d / "0017.txt").write_text("")
    (tmp_path / "map.seqmap").write_text("17 empty 000000 000002\n")
    assert main(["track", "--seq-root", str(tmp_path / "root"), "--seqmap", str(tmp_path / "map.seqmap"),
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "names 1 sequence(s)" in err and "(17: no calib/ or poses/ file)" in err and "did you mean 0017?" in err
    assert "validate" not in err and not (tmp_path / "out").exists()
