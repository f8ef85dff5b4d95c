"""When did the drive actually sample the PX it reports?

A drive answers a query with the position of its latest control-loop sample. Its loop runs on the same
crystal as its TM counter, so the samples fall at fixed TM residues: TM ≡ φ (mod the loop period). φ is
unknown and differs between drives, and it matters: at 7 Hz one loop period (250 µs) is 0.63° of crank
angle, so ignoring it leaves a phase bias of up to ±0.6° that drifts as the two crystals slide past each
other.

``SamplePhase`` finds φ from the telemetry itself: with the wrong φ the positions, placed at their assumed
sample instants, scatter around a straight line by up to one period × speed; with the right φ they lie on
it to within one count. A grid search over φ minimises the scatter of short piecewise-linear fits (which
absorb speed changes), using only samples taken while the crank turns fast enough to tell.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class SamplePhase:
    def __init__(self, period_us: float = 250.0, window: int = 400, chunk: int = 16,
                 refit_every: int = 100, grid_step_us: float = 2.5, min_counts_per_period: float = 3.0) -> None:
        if period_us <= 0:
            raise ValueError(f"loop period must be positive, got {period_us} µs")
        self.period_us = float(period_us)
        self.chunk = chunk
        self.refit_every = refit_every
        self.min_counts = min_counts_per_period
        self._tm: deque[float] = deque(maxlen=window)
        self._px: deque[int] = deque(maxlen=window)
        self._since = 0
        self._grid = np.arange(0.0, self.period_us, grid_step_us)
        self.phase_us: float | None = None
        self.contrast: float = 0.0  # scatter reduction of the best phase vs the median phase (diagnostic)

    def sample_tm(self, tm_query_us: float) -> float:
        """TM of the loop sample a query at ``tm_query_us`` reported (mid-period guess until φ is known)."""
        if self.phase_us is None:
            return tm_query_us - 0.5 * self.period_us
        return tm_query_us - (tm_query_us - self.phase_us) % self.period_us

    def add(self, tm_query_us: float, px_counts: int, speed_counts_s: float) -> None:
        if abs(speed_counts_s) * self.period_us * 1e-6 < self.min_counts:
            return
        self._tm.append(float(tm_query_us))
        self._px.append(int(px_counts))
        self._since += 1
        if self._since >= self.refit_every and len(self._tm) >= 4 * self.chunk:
            self._since = 0
            self._fit()

    def _fit(self) -> None:
        n = (len(self._tm) // self.chunk) * self.chunk
        tm = np.asarray(self._tm, dtype=np.float64)[-n:]
        px = np.asarray(self._px, dtype=np.float64)[-n:]
        # candidate sample instants for every phase on the grid: (G, n)
        s = tm[None, :] - np.mod(tm[None, :] - self._grid[:, None], self.period_us)
        s = s.reshape(len(self._grid), -1, self.chunk)
        y = px.reshape(-1, self.chunk)[None, :, :]
        s = s - s.mean(axis=2, keepdims=True)
        yc = y - y.mean(axis=2, keepdims=True)
        sxx = (s * s).sum(axis=2)
        sxy = (s * yc).sum(axis=2)
        syy = (yc * yc).sum(axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            rss = np.where(sxx > 0, syy - sxy**2 / sxx, np.inf).sum(axis=1)
        best = int(np.argmin(rss))
        med = float(np.median(rss))
        self.contrast = med / rss[best] if rss[best] > 0 else float("inf")
        if self.contrast > 2.0:  # only trust a clear minimum
            self.phase_us = float(self._grid[best])
