"""docs/api.md's examples run as they stand."""

import re
from pathlib import Path

import pytest

API = Path(__file__).resolve().parents[1] / "docs" / "api.md"
BLOCKS = re.findall(r"```python\n(.*?)```", API.read_text(), re.S)


def test_the_page_has_its_examples():
    assert len(BLOCKS) == 5


@pytest.mark.slow
@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_each_example_runs(k, capsys):
    exec(compile(BLOCKS[k], f"docs/api.md, example {k + 1}", "exec"), {})
    assert capsys.readouterr().out.strip()
