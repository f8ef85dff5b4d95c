"""Shared bits of the bad-input fuzz tests: the example budget and the per-target case counter."""

from __future__ import annotations

import os
import signal
from collections import defaultdict
from contextlib import contextmanager

FUZZ_COUNTS: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))

HANG_S = 20  # a single case taking longer than this is a hang (not a performance limit: cases take ms)


def examples(ci_default: int) -> int:
    """The number of cases per target: ``RIG_FUZZ_EXAMPLES`` (bench/fuzz_report.py) or the CI default."""
    return int(os.environ.get("RIG_FUZZ_EXAMPLES", ci_default))


def count(target: str, outcome: str) -> None:
    FUZZ_COUNTS[target][outcome] += 1


@contextmanager
def no_hang(what: str):
    """Fail (rather than hang the suite) if one case runs for more than HANG_S seconds."""

    def boom(*_):
        raise TimeoutError(f"{what}: no result within {HANG_S} s (a hang)")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(HANG_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
