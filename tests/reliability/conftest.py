"""Collects the fault matrix's figures; ``RIG_FAULT_MATRIX_JSON=path`` writes them out at the end of the
session (``bench/fault_matrix.py`` runs the matrix that way and turns the file into docs/reliability.md)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

CELLS: list[dict] = []


@pytest.fixture(scope="session", autouse=True)
def _matrix_figures():
    yield
    out = os.environ.get("RIG_FAULT_MATRIX_JSON")
    if out and CELLS:
        Path(out).write_text(json.dumps(CELLS, indent=1) + "\n", encoding="utf-8")


@pytest.fixture
def cell_log():
    return CELLS
