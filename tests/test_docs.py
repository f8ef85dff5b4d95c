"""The Python examples in docs/ run as written."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


@pytest.mark.parametrize("doc", ["quickstart_simulated_drive.md"])
def test_doc_examples_run(doc, capsys):
    blocks = python_blocks(DOCS / doc)
    assert blocks, f"{doc} has no python example"
    for code in blocks:
        exec(compile(code, f"{doc}", "exec"), {"__name__": "__doc_example__"})
    out = capsys.readouterr().out
    assert "EC=57 (motor must be off)" in out
