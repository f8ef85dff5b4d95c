"""Stopping both drives at the end of a run: the one sequence every run type uses.

One line to both drives, written back to back (the drive executes the commands as they arrive, whether or not
its reply comes back in time): optional leading commands (``TC=0`` for a current-mode run), then ``ST;MO=0;``.
A drive whose line did not come back clean gets ``MO=0`` once more on its own (idempotent, retried by the
driver); then MO is read back from each drive. Each step catches and reports its own errors so the next still
runs. (The guard process, ``rig/runner/guard.py``, does the same from outside with raw port writes.)
"""

from __future__ import annotations

from typing import Sequence

from drivers.elmo import Command, ElmoDrive, ElmoError, ElmoException, codes
from drivers.elmo.drive import transact_concurrently


def stop_both(drives: Sequence[ElmoDrive], *, first: Sequence[Command] = (), end_partial: bool = True,
              quiet_s: float | None = None, timeout_s: float | None = None) -> tuple[list[str], list[bool | None]]:
    """``[;]`` + ``first`` + ``ST;MO=0;`` to every drive, ``MO=0`` alone where that failed, MO read back.

    ``end_partial``: write a bare ``;`` first, ending any half command an interrupted tick left in a drive (else
    the stop would be glued to it and refused). Returns the problems (one text each) and per drive whether its
    motor reads off (None: it could not be read)."""
    problems: list[str] = []
    if end_partial:
        for d in drives:
            d.end_partial_message()
    line = [*first, Command("ST"), Command("MO", None, 0)]
    res = transact_concurrently([(d, list(line)) for d in drives], quiet_s=quiet_s, timeout_s=timeout_s)
    for d, r in zip(drives, res):
        if isinstance(r, ElmoError) and r.command == "ST;" and r.code == codes.EC_MOTOR_MUST_BE_ON:
            continue  # ST with the motor already off: MO=0 on the same line still ran
        if isinstance(r, ElmoException):
            try:
                d.motor_off()
            except ElmoException as exc:
                problems.append(f"{d.name}: {exc}")
    off: list[bool | None] = []
    for d in drives:
        try:
            is_off = d.query_int("MO") == 0
        except ElmoException:
            off.append(None)  # cannot confirm over a lost line
            continue
        off.append(is_off)
        if not is_off:
            problems.append(f"{d.name}: MO still 1 after MO=0")
    return problems, off


def all_off(off: Sequence[bool | None]) -> bool | None:
    """True when every motor reads off, False when one reads on, None when one could not be read."""
    if any(o is False for o in off):
        return False
    return None if any(o is None for o in off) else True
