"""The README is the test: its install and test commands drive CI, and every Python block marked
``<!-- readme:run -->`` must run as written."""

import pathlib
import re

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"<!-- readme:run -->\n```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_runnable_blocks_and_ci_markers():
    text = README.read_text()
    assert "<!-- ci:install -->" in text and "<!-- ci:test -->" in text
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
@pytest.mark.slow
def test_readme_block_runs(index):
    exec(compile(BLOCKS[index], f"README.md block {index}", "exec"), {"__name__": "__readme__"})
