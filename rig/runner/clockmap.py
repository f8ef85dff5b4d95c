"""Map a drive's TM counter onto the host clock: a running linear fit that absorbs offset and skew.

Each drive's TM is a free-running 32-bit microsecond counter on its own crystal (tens of ppm off, so two
drives drift apart by ~0.1°/s of phase at 7 Hz per 40 ppm). Every telemetry read gives a pair
(TM, host time at which the drive sampled it); a least-squares line ``host_ns = a + b·tm_us`` over a
sliding window maps any TM onto the host time base. Host times carry serial-latency jitter, which is
positive and skewed: after a first fit, pairs whose residual exceeds 3 robust sigmas are dropped and the
line refitted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TM_WRAP = 2**32
_add, _max, _min = np.add.reduce, np.maximum.reduce, np.minimum.reduce


@dataclass(frozen=True)
class ClockFit:
    offset_ns: float  # host ns at tm_us = tm_ref_us
    ns_per_us: float  # 1000 * (1 + skew)
    tm_ref_us: float
    residual_ns: float  # RMS residual of the pairs kept
    n: int

    @property
    def skew_ppm(self) -> float:
        """How much faster host time runs than this drive's TM (ppm)."""
        return (self.ns_per_us / 1000.0 - 1.0) * 1e6


class TmUnwrapper:
    """Unwraps the 32-bit TM counter into a monotonic microsecond count."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._wraps = 0

    def __call__(self, tm_us: int) -> int:
        tm = int(tm_us) % TM_WRAP
        if self._last is not None and tm < self._last and self._last - tm > TM_WRAP // 2:
            self._wraps += 1
        self._last = tm
        return tm + self._wraps * TM_WRAP


class ClockMap:
    """Running TM → host-ns map of one drive."""

    def __init__(self, window: int = 2000, refit_every: int = 10) -> None:
        if window < 4:
            raise ValueError(f"clock-map window must hold at least 4 pairs, got {window}")
        # ring buffers of the last ``window`` pairs (order does not matter to the fit; the newest is kept apart)
        self._window = window
        self._tm_buf = np.zeros(window, dtype=np.float64)
        self._host_buf = np.zeros(window, dtype=np.float64)
        self._n = 0  # pairs held
        self._pos = 0  # next slot
        self._last_tm = 0
        self._last_host = 0
        self._unwrap = TmUnwrapper()
        self._refit_every = max(1, refit_every)
        self._since_fit = 0
        self.fit: ClockFit | None = None

    def plausible(self, tm_us: int, host_ns: int) -> bool:
        """Does this TM fit the last pair (it must advance like the host clock, within 1 % + 20 ms)? A TM whose
        digits were garbled on the line would otherwise fake a counter wrap and shift the whole map."""
        if not self._n:
            return True
        d_host = host_ns - self._last_host
        d_tm_ns = ((int(tm_us) - self._last_tm) % TM_WRAP) * 1000
        return abs(d_tm_ns - d_host) <= 0.01 * abs(d_host) + 20_000_000

    def add(self, tm_us: int, host_ns: int) -> int:
        """Add a pair; returns the unwrapped TM."""
        tm = self._unwrap(tm_us)
        self._last_tm, self._last_host = tm, int(host_ns)
        self._tm_buf[self._pos] = tm
        self._host_buf[self._pos] = self._last_host
        self._pos = (self._pos + 1) % self._window
        self._n = min(self._n + 1, self._window)
        self._since_fit += 1
        if self.fit is None and self._n >= 4 or self._since_fit >= self._refit_every:
            self._refit()
        return tm

    def unwrap(self, tm_us: int) -> int:
        return self._unwrap(tm_us)

    def _refit(self) -> None:
        """The robust fit over the window: a least-squares line, then the pairs within 3 robust sigmas (MAD) of
        it refitted once. The numbers are those of the plain masked computation (tests/runner/
        test_host_tick_paths.py); the cheaper path only avoids repeated work: no all-true masks, each masked
        subset taken once, the residuals of the last fit reused for the RMS, reductions called directly."""
        self._since_fit = 0
        n = self._n
        if n < 2:
            return
        ref = float(self._last_tm)
        x = self._tm_buf[:n] - ref
        h0 = float(self._last_host)
        y = self._host_buf[:n] - h0
        # keep=None: every pair (x, y and r themselves instead of copies through an all-true mask: same numbers)
        keep: np.ndarray | None = None
        n_keep = n
        xk, yk = x, y
        for _ in range(2):
            if n_keep < 2 or _max(xk) == _min(xk):  # np.ptp(xk) == 0
                return
            b, a = _line_fit(xk, yk)
            r = y - (a + b * x)
            rk = r if keep is None else r[keep]
            mad = _median(np.abs(rk - _median(rk))) * 1.4826
            lim = 3.0 * max(mad, 1.0)
            new_keep = np.abs(r) <= lim
            n_new = int(np.count_nonzero(new_keep))
            if n_new < max(2, n // 2) or (n_new == n if keep is None
                                          else n_new == n_keep and np.array_equal(new_keep, keep)):
                break
            keep, n_keep = new_keep, n_new
            xk, yk = x[keep], y[keep]
        # the kept pairs' residuals of the last line: elementwise the same numbers as y[keep] - (a + b·x[keep])
        rk = r if keep is None else r[keep]
        self.fit = ClockFit(offset_ns=h0 + a, ns_per_us=b, tm_ref_us=ref,
                            residual_ns=float(np.sqrt(_add(rk * rk) / rk.size)), n=n_keep)

    def to_host_ns(self, tm_unwrapped_us: float) -> float:
        """Host time (ns) of an unwrapped TM value. Before two pairs exist, raises."""
        f = self.fit
        if f is None:
            raise RuntimeError("the clock map has no fit yet; add at least 4 (TM, host) pairs")
        return f.offset_ns + f.ns_per_us * (tm_unwrapped_us - f.tm_ref_us)


def _line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares line y = a + b·x (slope, intercept), closed form about the means — what
    ``np.polyfit(x, y, 1)`` returns, at a fraction of its cost."""
    n = x.size
    mx, my = _add(x) / n, _add(y) / n  # x.mean(), y.mean(): the same pairwise sum and division, without the wrapper
    dx = x - mx
    b = float(np.dot(dx, y - my) / np.dot(dx, dx))
    return b, float(my - b * mx)


def _median(a: np.ndarray) -> float:
    """``np.median`` by partition (several times faster on the clock map's 2000 pairs)."""
    n = len(a)
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    p = np.partition(a, (h - 1, h))
    return 0.5 * float(p[h - 1] + p[h])
