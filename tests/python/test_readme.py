"""The Python code of README.md and docs/python.md runs as written."""

import pathlib
import re

README = pathlib.Path(__file__).resolve().parents[2] / "README.md"


def test_the_readmes_python_block_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README.md has no ```python block"
    scope: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)
    episode = scope["episode"]
    assert episode.steps > 0


def test_the_python_docs_open_with_the_traced_model_and_it_runs_as_written():
    docs = README.parent / "docs" / "python.md"
    blocks = re.findall(r"```python\n(.*?)```", docs.read_text(), flags=re.S)
    assert "tmppi.MPPI(" in blocks[0], "docs/python.md shows the traced path first"
    scope: dict = {}
    exec(compile(blocks[0], "docs/python.md", "exec"), scope)
    mppi = scope["mppi"]
    assert mppi.compiled and mppi.U.shape == (15, 1)
