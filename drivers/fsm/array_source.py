"""``ArrayDaqSource``: replay an array of volts as a DAQ source (tests, benchmarks, recordings)."""

from __future__ import annotations

import numpy as np

from drivers.fsm.daq import DaqBlock, DaqEndOfData, DaqSourceBase, block_t0_ns


class ArrayDaqSource(DaqSourceBase):
    """Serve ``volts`` (channels, N) as consecutive blocks at ``rate_hz``.

    ``t0_ns``: host time of sample 0; ``None`` means ``clock.now_ns()`` at ``start()`` (or 0 without a clock).
    With a ``clock`` (``drivers.clock``), ``read_block`` waits until the block's last sample would have been
    acquired (so a virtual clock advances with the data); without one it returns at once. The last block may
    be shorter than asked; after it, ``read_block`` raises :class:`DaqEndOfData`. Blocks are read-only views.
    """

    def __init__(self, volts: np.ndarray, rate_hz: float, t0_ns: int | None = 0, clock=None) -> None:
        super().__init__()
        v = np.asarray(volts, dtype=np.float64)
        if v.ndim != 2 or v.shape[0] < 1:
            raise ValueError(f"ArrayDaqSource: volts must have shape (channels, n), got {v.shape}")
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise ValueError(f"ArrayDaqSource: rate_hz must be > 0, got {rate_hz!r}")
        self._volts = v.view()
        self._volts.flags.writeable = False
        self.rate_hz = float(rate_hz)
        self.n_channels = int(v.shape[0])
        self._t0_arg = t0_ns
        self._clock = clock
        self._t0_ns = 0
        self._pos = 0

    @property
    def n_total(self) -> int:
        return int(self._volts.shape[1])

    @property
    def position(self) -> int:
        """Index of the next sample to be served."""
        return self._pos

    def _start(self) -> None:
        if self._t0_arg is not None:
            self._t0_ns = int(self._t0_arg)
        else:
            self._t0_ns = int(self._clock.now_ns()) if self._clock is not None else 0
        self._pos = 0

    def _read(self, n: int, timeout_s: float) -> DaqBlock:
        if self._pos >= self.n_total:
            raise DaqEndOfData(f"array replay finished after {self.n_total} samples")
        i0 = self._pos
        i1 = min(i0 + n, self.n_total)
        if self._clock is not None:
            self._clock.sleep_until_ns(block_t0_ns(self._t0_ns, i1, self.rate_hz))
        self._pos = i1
        return DaqBlock(t0_ns=block_t0_ns(self._t0_ns, i0, self.rate_hz), rate_hz=self.rate_hz,
                        volts=self._volts[:, i0:i1], first_index=i0)
