"""Collects the fault matrix's figures and the fuzz targets' case counts.

``RIG_FAULT_MATRIX_JSON=path`` writes the matrix cells out at the end of the session (``bench/fault_matrix.py``
runs the matrix that way and turns the file into docs/reliability.md); ``RIG_FUZZ_COUNTS_JSON=path`` writes
``{target: {outcome: count}}`` of the fuzz tests (``bench/fuzz_report.py``), whose example budget is
``RIG_FUZZ_EXAMPLES`` (default: the modest CI numbers in the tests).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.reliability.fuzzing import FUZZ_COUNTS

CELLS: list[dict] = []


@pytest.fixture(scope="session", autouse=True)
def _matrix_figures():
    yield
    out = os.environ.get("RIG_FAULT_MATRIX_JSON")
    if out and CELLS:
        Path(out).write_text(json.dumps(CELLS, indent=1) + "\n", encoding="utf-8")
    out = os.environ.get("RIG_FUZZ_COUNTS_JSON")
    if out and FUZZ_COUNTS:
        Path(out).write_text(json.dumps({k: dict(v) for k, v in FUZZ_COUNTS.items()}, indent=1) + "\n",
                             encoding="utf-8")


@pytest.fixture
def cell_log():
    return CELLS
