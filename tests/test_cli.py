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
