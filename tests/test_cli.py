"""The command line skeleton."""

import subprocess
import sys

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


def test_tracking_in_worker_processes_writes_the_same_files(tmp_path):
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    root = tmp_path / "root"
    for name, seed in (("a", 1), ("b", 2)):
        write_sequence(synth_street(seed=seed, num_frames=5, name=name), SensorConfig(seed=seed), root, progress=False)
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        done = subprocess.run([sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(root), "--out", str(out),
                               "--mode", "2d", "--workers", str(workers)], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        outs[workers] = out
    assert "in 2 worker processes" in done.stderr
    for name in ("a", "b"):
        assert (outs[1] / f"{name}.txt").read_bytes() == (outs[2] / f"{name}.txt").read_bytes()
        assert (outs[2] / "details" / f"{name}.json").is_file()
