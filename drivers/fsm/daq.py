"""The DAQ source contract: blocks of load-cell volts with a host time stamp and a sample index.

Every source (NI-DAQmx, the simulator's loopback socket, an array replay) yields :class:`DaqBlock` objects
from ``read_block(n)``. Times are host-monotonic nanoseconds (the same clock as the drive telemetry), the
sample clock being mapped to the host once at ``start()``: sample ``k`` is at ``t0 + k / rate``.
``first_index`` counts samples since start, so a gap between two blocks is visible and countable.

Errors are typed: :class:`DaqError` is the base; :class:`DaqNotAvailable`, :class:`DaqOverrun`,
:class:`DaqTimeout`, :class:`DaqEndOfData` (a replay or socket stream ended), :class:`DaqProtocolError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

SIM_HINT = "use the simulated rig instead: set 'backend: sim' in the rig file, or run 'rig demo'"


class DaqError(RuntimeError):
    """Something went wrong with the data acquisition; the message says what and what to do."""


class DaqNotAvailable(DaqError):
    """The DAQ driver (NI-DAQmx) or the device is not available on this machine."""


class DaqOverrun(DaqError):
    """Samples were lost because they were not read in time; ``lost_samples`` counts them per channel."""

    def __init__(self, lost_samples: int, message: str | None = None, first_lost_index: int | None = None):
        self.lost_samples = int(lost_samples)
        self.first_lost_index = first_lost_index
        super().__init__(
            message
            or f"DAQ overrun: {self.lost_samples} samples per channel were lost (not read in time); "
            "read larger blocks more often or enlarge the buffer"
        )


class DaqTimeout(DaqError):
    """No (or not enough) samples arrived within the timeout."""


class DaqEndOfData(DaqError):
    """The source has no more samples (a replay finished, or the stream was closed by the other side)."""


class DaqProtocolError(DaqError):
    """Bytes on the DAQ socket do not follow the wire format."""


@dataclass(frozen=True)
class DaqBlock:
    """One block of samples from a DAQ source.

    ``t0_ns``: host-monotonic time of the first sample; ``rate_hz``: sample rate; ``volts``: (channels, n)
    float64; ``first_index``: index of the first sample since start.
    """

    t0_ns: int
    rate_hz: float
    volts: np.ndarray
    first_index: int

    @property
    def n(self) -> int:
        """Samples per channel in this block."""
        return int(self.volts.shape[1])

    @property
    def n_channels(self) -> int:
        return int(self.volts.shape[0])

    @property
    def end_index(self) -> int:
        """Index one past the last sample (the next block's ``first_index`` when there is no gap)."""
        return self.first_index + self.n

    def times_ns(self) -> np.ndarray:
        """Host time of every sample (int64 ns)."""
        return self.t0_ns + np.round(np.arange(self.n) * (1e9 / self.rate_hz)).astype(np.int64)


@runtime_checkable
class DaqSource(Protocol):
    """What the FSM reader needs of a DAQ source (also a context manager: exit closes it)."""

    rate_hz: float
    n_channels: int

    def start(self) -> None: ...

    def read_block(self, n: int, timeout_s: float = 1.0) -> DaqBlock: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "DaqSource": ...

    def __exit__(self, *exc) -> None: ...


def block_t0_ns(start_t0_ns: int, first_index: int, rate_hz: float) -> int:
    """Host time of sample ``first_index`` when sample 0 was at ``start_t0_ns``."""
    return int(start_t0_ns + round(first_index * 1e9 / rate_hz))


class DaqSourceBase:
    """Template for sources: idempotent start/stop/close, context manager, argument checks.

    Subclasses implement ``_start``, ``_read(n, timeout_s) -> DaqBlock``, ``_stop`` and ``_close``.
    ``__enter__`` returns the source without starting it; ``__exit__`` closes it (stopping first).
    """

    rate_hz: float
    n_channels: int

    def __init__(self) -> None:
        self._started = False
        self._closed = False

    @property
    def started(self) -> bool:
        return self._started

    def start(self) -> None:
        if self._closed:
            raise DaqError("DAQ source is closed; create a new one to acquire again")
        if not self._started:
            self._start()
            self._started = True

    def read_block(self, n: int, timeout_s: float = 1.0) -> DaqBlock:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"read_block: n must be an integer >= 1 samples, got {n!r}")
        if not timeout_s >= 0:
            raise ValueError(f"read_block: timeout_s must be >= 0 s, got {timeout_s!r}")
        if self._closed:
            raise DaqError("DAQ source is closed; create a new one to acquire again")
        if not self._started:
            raise DaqError("DAQ source not started: call start() before read_block()")
        return self._read(int(n), float(timeout_s))

    def stop(self) -> None:
        if self._started:
            self._started = False
            self._stop()

    def close(self) -> None:
        if self._closed:
            return
        try:
            self.stop()
        finally:
            self._closed = True
            self._close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # hooks
    def _start(self) -> None:  # pragma: no cover - overridden
        pass

    def _read(self, n: int, timeout_s: float) -> DaqBlock:  # pragma: no cover - overridden
        raise NotImplementedError

    def _stop(self) -> None:
        pass

    def _close(self) -> None:
        pass
