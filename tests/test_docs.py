"""Every fenced ``bash`` and ``python`` block of README.md and docs/*.md runs as pasted, page by page and in
order, in an empty folder, given only ``MOTSFUSION_KITTI_ROOT`` (the shared sample data beside the clone).

- A page's python blocks run in one namespace, in order (docs/api.md's are `test_api`'s).
- A page's bash blocks run in order in one bash (``set -euo pipefail``), ``.venv/bin/`` and ``motsfusion-jax``
  being this environment's.  The quick start's two commands (a fresh virtual environment, then the demo or
  the test suite) are what `.ci/run` and test_front's demo run, so they are left out here.
- The bash pages track whole sequences, so they are slow-marked; a fast variant runs each on a few frames
  (the substitutions in `FAST`), so that the fast subset checks them too.
- ``text`` blocks are synopses (``[--mode ...]``), not commands.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
QUICK_START = "python3.11 -m venv .venv"
FENCE = re.compile(r"^( *)```(bash|python)\n(.*?)^\1```", re.S | re.M)

#: the fast variant of a page's commands: a few frames instead of whole sequences
FAST = {
    "README.md": [("--seq 0001 --out scenes/", "--seq 0001 --frames 0:8 --out scenes/"),
                  ("synth --out my-seqs/ --frames 30", "synth --out my-seqs/ --frames 8"),
                  ("--seq-root $MOTSFUSION_KITTI_ROOT --boxes-out boxes/", "--seq-root $MOTSFUSION_KITTI_ROOT --seqmap short.seqmap --boxes-out boxes/"),
                  ("--gt $MOTSFUSION_KITTI_ROOT --results boxes/", "--gt $MOTSFUSION_KITTI_ROOT --seqmap short.seqmap --results boxes/")],
    "tracking.md": [("synth --out street ", "synth --out street --frames 8 ")],
}
SHORT_SEQMAP = "0012 empty 000000 000077\n"  # the shortest of the twelve, for the fast box recipe


def blocks(page: Path, language: str) -> list[str]:
    return [textwrap.dedent(code) for _, lang, code in FENCE.findall(page.read_text()) if lang == language]


def kitti_root() -> Path | None:
    given = os.environ.get("MOTSFUSION_KITTI_ROOT")
    root = Path(given) if given else REPO.parent / "shared" / "kitti"
    return root if (root / "calib").is_dir() else None


PYTHON_PAGES = [p for p in PAGES if p.name != "api.md" and blocks(p, "python")]
BASH_PAGES = [p for p in PAGES if any(QUICK_START not in code for code in blocks(p, "bash"))]


def test_the_pages_have_their_blocks():
    assert [p.name for p in PYTHON_PAGES] == ["README.md", "core.md", "scenes.md", "tracking.md"]
    assert [p.name for p in BASH_PAGES] == ["README.md", "tracking.md"]


@pytest.mark.slow
@pytest.mark.parametrize("page", PYTHON_PAGES, ids=lambda p: p.name)
def test_a_pages_python_runs_as_pasted(page, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs__"}
    for k, code in enumerate(blocks(page, "python")):
        exec(compile(code, f"{page.name}, python block {k + 1}", "exec"), namespace)
    capsys.readouterr()


def _run_bash(page: Path, tmp_path: Path, fast: bool) -> None:
    script = [code for code in blocks(page, "bash") if QUICK_START not in code]
    if fast:
        for old, new in FAST.get(page.name, []):
            assert any(old in code for code in script), f"{page.name} no longer has {old!r}: update FAST"
            script = [code.replace(old, new) for code in script]
    text = "\n".join(script)
    env = dict(os.environ)
    if "$MOTSFUSION_KITTI_ROOT" in text:
        root = kitti_root()
        if root is None:
            pytest.skip("no KITTI sample data (../shared/kitti or $MOTSFUSION_KITTI_ROOT)")
        env["MOTSFUSION_KITTI_ROOT"] = str(root)
    venv = Path(sys.executable).parent.parent
    (tmp_path / ".venv").symlink_to(venv, target_is_directory=True)  # `.venv/bin/...` as the README writes it
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"  # `motsfusion-jax ...` as the docs write it
    (tmp_path / "short.seqmap").write_text(SHORT_SEQMAP)
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", text], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode == 0, f"{page.name}'s commands failed:\n{text}\n--- stderr ---\n{done.stderr[-4000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("page", BASH_PAGES, ids=lambda p: p.name)
def test_a_pages_commands_run_as_pasted(page, tmp_path):
    _run_bash(page, tmp_path, fast=False)


@pytest.mark.parametrize("page", BASH_PAGES, ids=lambda p: p.name)
def test_a_pages_commands_run_on_a_few_frames(page, tmp_path):
    _run_bash(page, tmp_path, fast=True)


def test_every_folder_the_pages_commands_write_is_ignored_by_git():
    # following the README leaves a clean checkout
    if subprocess.run(["git", "-C", str(REPO), "rev-parse"], capture_output=True).returncode != 0:
        pytest.skip("not a git checkout")
    written = {m for page in BASH_PAGES for code in blocks(page, "bash")
               for m in re.findall(r"--(?:out|boxes-out) ([^\s$]+)", code)}
    written |= {"motsfusion-demo/"}  # the demo's default
    assert written >= {"my-seqs/", "results/full", "pictures/", "boxes/", "scenes/", "street"}
    for path in sorted(written):
        top = path.split("/")[0]
        assert subprocess.run(["git", "-C", str(REPO), "check-ignore", "-q", "--no-index", f"{top}/"]).returncode == 0, \
            f"{top}/ (written by a documented command) is not in .gitignore"
