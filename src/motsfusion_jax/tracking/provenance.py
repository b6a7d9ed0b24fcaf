"""What made a result: the package version, its git checkout, the effective configuration, the mode and the inputs.

Every details file `track` writes (``details/SEQ.json``) carries a ``provenance`` object
(`provenance`); ``motsfusion-jax eval`` prints the provenance of the results it scores.
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path

from ..version import __version__
from .config import TrackerConfig
from .motion_files import describe


@functools.cache
def git_describe() -> str | None:
    """``git describe --always --dirty --tags`` of the checkout the package runs from; None outside one (an
    installed wheel) or without git."""
    here = Path(__file__).resolve().parent
    try:
        done = subprocess.run(["git", "-C", str(here), "describe", "--always", "--dirty", "--tags"], capture_output=True,
                              text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return (done.stdout.strip() or None) if done.returncode == 0 else None


def provenance(config: TrackerConfig, mode: str, evidence: str, input_root: str | Path | None = None) -> dict:
    """What made a result: ``version``, ``git`` (None outside a checkout), ``config`` (the full effective
    configuration as TOML text, `TrackerConfig.toml`), ``mode``, ``evidence``, ``motion_model``
    (`motion_files.describe`) and ``input_root`` (the sequence folder, None for a sequence in memory)."""
    return {"version": __version__, "git": git_describe(), "config": config.toml(), "mode": mode, "evidence": evidence,
            "motion_model": describe(config.merging.motion_model),
            "input_root": None if input_root is None else str(Path(input_root).resolve())}


#: the packages whose versions a measurement records (`run_provenance`)
MEASURED_WITH = ("jax", "jaxlib", "numpy", "scipy", "optimistix", "equinox", "opencv", "trackeval")
_DISTRIBUTIONS = {"opencv": ("opencv-python-headless", "opencv-python", "opencv-contrib-python")}  # whichever is installed


def public_command(command: str, kitti_root: str | Path | None = None) -> str:
    """``command`` with the KITTI folder (``kitti_root``, else ``$MOTSFUSION_KITTI_ROOT``) written as
    ``$MOTSFUSION_KITTI_ROOT``, so that a committed result names no machine's paths."""
    import os

    root = kitti_root or os.environ.get("MOTSFUSION_KITTI_ROOT")
    words = command.split(" ")
    if root is None and "--kitti-root" in words[:-1]:
        root = words[words.index("--kitti-root") + 1]
    if not root:
        return command
    root = Path(root).resolve()
    out = []
    for word in words:
        try:
            path = Path(word).resolve() if word and not word.startswith("-") else None
        except (OSError, RuntimeError):
            path = None
        if path is not None and (path == root or root in path.parents):
            word = "$MOTSFUSION_KITTI_ROOT" + ("/" + path.relative_to(root).as_posix() if path != root else "")
        out.append(word)
    return " ".join(out)


def run_provenance(command: str) -> dict:
    """What made a measurement (a benchmark's or an experiment's results JSON): the ``git`` checkout, the
    package ``version``, ``python`` and the ``packages`` it ran on (`MEASURED_WITH`), and the ``command``
    (`public_command`)."""
    import platform
    from importlib import metadata

    packages = {}
    for name in MEASURED_WITH:
        packages[name] = None
        for distribution in _DISTRIBUTIONS.get(name, (name,)):
            try:
                packages[name] = metadata.version(distribution)
                break
            except metadata.PackageNotFoundError:
                continue
    return {"git": git_describe(), "version": __version__, "python": platform.python_version(), "packages": packages,
            "command": public_command(command)}


def summary(found: dict) -> str:
    """One line of a provenance object (the configuration by its sha256)."""
    config = hashlib.sha256(found.get("config", "").encode()).hexdigest()[:12]
    model = found.get("motion_model", {})
    model = model.get("name") or (f"{model['file']} (sha256 {model['sha256'][:12]})" if "file" in model else model.get("object", "?"))
    git = f" (git {found['git']})" if found.get("git") else ""
    return (f"motsfusion-jax {found.get('version', '?')}{git}, mode {found.get('mode', '?')}, {found.get('evidence', '?')} evidence, "
            f"motion model {model}, configuration sha256 {config}, inputs {found.get('input_root') or 'in memory'}")
