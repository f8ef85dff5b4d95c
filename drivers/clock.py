"""Clocks shared by the simulator and the host code.

``RealClock`` reads ``time.monotonic_ns`` and really sleeps. ``VirtualClock`` only moves when someone
sleeps on it (or advances it), so a simulated rig and the code that drives it run faster than real time
and deterministically. Both expose the same three methods; pass one object to everything that needs time.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """What the simulator, the transports and the runner need of a clock."""

    virtual: bool

    def now_ns(self) -> int:
        """Monotonic time in nanoseconds."""
        ...

    def sleep_until_ns(self, t_ns: int) -> None:
        """Return once ``now_ns() >= t_ns``."""
        ...

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of this clock's time."""
        ...


class RealClock:
    """The host's monotonic clock."""

    virtual = False

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        while True:
            dt = t_ns - time.monotonic_ns()
            if dt <= 0:
                return
            time.sleep(dt * 1e-9)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock:
    """A clock that advances only when slept on.

    ``sleep_until_ns(t)`` sets the time to ``max(now, t)`` at once. Several threads may use one virtual
    clock; time stays monotonic, but only single-threaded use is deterministic.
    """

    virtual = True

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        return self._now

    def sleep_until_ns(self, t_ns: int) -> None:
        with self._lock:
            if t_ns > self._now:
                self._now = int(t_ns)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.sleep_until_ns(self._now + int(round(seconds * 1e9)))

    def advance(self, seconds: float) -> None:
        """Move time forward by ``seconds`` (same as ``sleep``; reads better in tests)."""
        self.sleep(seconds)
