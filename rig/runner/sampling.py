"""When did the drive actually sample the PX it reports?

A drive answers a query with the position of its latest control-loop sample. Its loop runs on the same
crystal as its TM counter, so the samples fall at fixed TM residues: TM ≡ φ (mod the loop period). φ is
unknown and differs between drives, and it matters: at 7 Hz one loop period (250 µs) is 0.63° of crank
angle, so ignoring it leaves a phase bias of up to ±0.6° that drifts as the two crystals slide past each
other.

``SamplePhase`` finds φ from the telemetry itself: with the wrong φ the positions, placed at their assumed
sample instants, scatter around a straight line by up to one period × speed; with the right φ they lie on
it to within one count. A grid search over φ minimises the scatter of short piecewise-quadratic fits (which
absorb speed changes and a constant acceleration, so φ is found during the frequency ramp: with straight
pieces the ramp's curvature — ½·a·t² ≈ 600 counts over a 16-sample piece at 8 Hz/s — hid the 60-count effect
until the ramp's samples had left the window, ~3.5 s after the ramp), using only samples taken while the crank
turns fast enough to tell. Until φ is found and the window is full the fit is repeated every ``chunk``
samples, then every ``refit_every``. Any phase between the two query residues that flank the true one fits a
window equally well (a time shift common to a piece's samples leaves its scatter unchanged), so each fit gives an
interval: the run of best coarse phases, its ends found on a grid 10× finer. The phase is the middle of what
every full window so far allows (their intersection): with a host that ticks steadily the residues cluster in a
few drifting bands and one window's interval can be tens of µs wide — at 4 Hz 10 µs is 0.014° of phase — while
the intersection narrows to about a µs as the bands move past.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class SamplePhase:
    EDGE_SLACK_US = 0.5  # a query's TM is known to about a µs (TM counts whole µs): each plateau is widened by it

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
        self._feasible: tuple[float, float] | None = None  # the phases every fit so far allows, µs
        self.contrast: float = 0.0  # scatter reduction of the best phase vs the median phase (diagnostic)
        # the pieces' sums of the last fit, for the coarse and the fine grid (the same results, computed once)
        self._coarse, self._fine = PieceCache(), PieceCache()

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
        # while the window fills (and until φ is found), refit every piece: the first estimates rest on few
        # samples and the crank still speeds up (more counts per period: a sharper minimum)
        every = self.chunk if self.phase_us is None or len(self._tm) < (self._tm.maxlen or 0) else self.refit_every
        if self._since >= every and len(self._tm) >= 4 * self.chunk:
            self._since = 0
            self._fit()

    def _fit(self) -> None:
        n = (len(self._tm) // self.chunk) * self.chunk
        tm = np.asarray(self._tm, dtype=np.float64)[-n:]
        px = np.asarray(self._px, dtype=np.float64)[-n:]
        rss = self._coarse.chunk_rss(tm, px, self._grid, self.period_us, self.chunk)
        best = int(np.argmin(rss))
        med = float(np.median(rss))
        self.contrast = med / rss[best] if rss[best] > 0 else float("inf")
        if self.contrast <= 2.0:  # only trust a clear minimum
            return
        run = plateau_run(rss, best)
        if run is None:
            return
        lo_us, hi_us = self._edges(tm, px, run)
        # a window still filling (the frequency ramp) is no lasting constraint: only full windows are intersected
        prior = self._feasible if len(self._tm) >= (self._tm.maxlen or 0) else None
        self._feasible = intersect_circular(prior, (lo_us - self.EDGE_SLACK_US, hi_us + self.EDGE_SLACK_US),
                                            self.period_us)
        self.phase_us = (0.5 * (self._feasible[0] + self._feasible[1])) % self.period_us

    def _edges(self, tm: np.ndarray, px: np.ndarray, run: tuple[int, int]) -> tuple[float, float]:
        """The interval of phases that fit this window best, on a grid 10× finer across the coarse plateau and
        one coarse step beyond each of its ends (a narrower plateau between two coarse points has a lower
        scatter than any coarse point: it is found there).

        The scatter changes only where φ crosses a query's residue (which sample that query is assigned), so
        the best phases form a plateau between two residues. A time shift common to every sample leaves a
        quadratic piece's scatter unchanged, so any phase on the plateau fits equally well; its middle is the
        estimate least likely to be off by more than the plateau's half width. Returns ``(lo, hi)`` in µs with
        ``lo <= hi`` (``hi`` may pass the period)."""
        step = float(self._grid[1] - self._grid[0]) if len(self._grid) > 1 else self.period_us
        first, length = run
        lo_c = float(self._grid[first])
        fine = lo_c - step + np.arange(10 * (length + 1) + 1) * (step / 10.0)
        rss = self._fine.chunk_rss(tm, px, np.mod(fine, self.period_us), self.period_us, self.chunk)
        best = int(np.argmin(rss))
        tol = 1e-9 * max(1.0, abs(float(rss[best])))
        lo = hi = best
        while lo > 0 and rss[lo - 1] <= rss[best] + tol:
            lo -= 1
        while hi < len(fine) - 1 and rss[hi + 1] <= rss[best] + tol:
            hi += 1
        return float(fine[lo]), float(fine[hi])


def plateau_run(rss: np.ndarray, best: int) -> tuple[int, int] | None:
    """The circular run of grid points around ``best`` whose scatter equals ``rss[best]`` (to 1e-9 relative):
    ``(first index, length)``. None when the whole grid is flat (nothing tells the phase)."""
    g = len(rss)
    floor = float(rss[best])
    tol = 1e-9 * max(1.0, abs(floor))
    flat = rss <= floor + tol
    if bool(flat.all()):
        return None
    first = best
    while flat[(first - 1) % g]:
        first -= 1
    last = best
    while flat[(last + 1) % g]:
        last += 1
    return first % g, last - first + 1


def intersect_circular(old: tuple[float, float] | None, new: tuple[float, float],
                       period: float) -> tuple[float, float]:
    """The intersection of two intervals of phase on a circle of ``period`` (each ``(lo, hi)``, shorter than the
    period), ``new`` where they do not meet (or ``old`` is None).

    The drive's loop runs on the crystal that counts its TM, so its sample phase is one constant; each window's
    plateau is a constraint on it, and their intersection narrows it as the queries' residues move. Intervals
    that do not meet mean the phase changed (the drive was reset, its TM set): the newest window wins."""
    if old is None:
        return new
    mid_old, mid_new = 0.5 * (old[0] + old[1]), 0.5 * (new[0] + new[1])
    shift = period * round((mid_old - mid_new) / period)
    lo, hi = max(old[0], new[0] + shift), min(old[1], new[1] + shift)
    if lo > hi:
        return new
    return lo, hi


def chunk_rss(tm_us: np.ndarray, px: np.ndarray, grid_us: np.ndarray, period_us: float, chunk: int) -> np.ndarray:
    """For each candidate sample phase in ``grid_us``: the residual sum of squares of quadratic fits of PX over
    the assumed sample instants, piece by piece (``chunk`` consecutive samples; ``len(tm_us)`` a multiple of it).

    The quadratic is fitted on orthogonal polynomials of the centred instants (1, s, s² less its projections),
    so each piece costs a few sums: rss = Σy² − (Σ s·y)²/Σ s² − (Σ q·y)²/Σ q², all centred."""
    return piece_rss(tm_us, px, grid_us, period_us, chunk).sum(axis=1)


class PieceCache:
    """:func:`chunk_rss` for a sliding window, each piece's column of :func:`piece_rss` computed once: the window
    moves on by whole pieces between fits (16 samples while it fills), so most pieces were computed at the last
    fit. Each piece is computed on its own samples alone, so the sums are the very same numbers (the same
    operations, element by element and piece by piece, in the same order); only the pieces of the last call are
    kept. One cache per grid."""

    def __init__(self) -> None:
        self._cols: dict[bytes, np.ndarray] = {}
        self._grid: bytes | None = None

    def chunk_rss(self, tm_us: np.ndarray, px: np.ndarray, grid_us: np.ndarray, period_us: float,
                  chunk: int) -> np.ndarray:
        grid_key = grid_us.tobytes() + np.float64(period_us).tobytes() + chunk.to_bytes(4, "little")
        if grid_key != self._grid:
            self._cols, self._grid = {}, grid_key
        k = len(tm_us) // chunk
        tm_b, px_b = tm_us.tobytes(), px.tobytes()
        w_tm, w_px = tm_us.itemsize * chunk, px.itemsize * chunk
        keys = [tm_b[j * w_tm:(j + 1) * w_tm] + px_b[j * w_px:(j + 1) * w_px] for j in range(k)]
        old = self._cols
        missing = [j for j, key in enumerate(keys) if key not in old]
        per = np.empty((len(grid_us), k))  # C order, as piece_rss's result: the same sum over axis 1
        if missing:
            idx = np.concatenate([np.arange(j * chunk, (j + 1) * chunk) for j in missing])
            fresh = piece_rss(tm_us[idx], px[idx], grid_us, period_us, chunk)
            for c, j in enumerate(missing):
                per[:, j] = fresh[:, c]
        new: dict[bytes, np.ndarray] = {}
        for j, key in enumerate(keys):
            col = old.get(key)
            if col is None:
                col = new.get(key)
                if col is None:
                    col = per[:, j].copy()
            else:
                per[:, j] = col
            new[key] = col
        self._cols = new
        return per.sum(axis=1)


def piece_rss(tm_us: np.ndarray, px: np.ndarray, grid_us: np.ndarray, period_us: float, chunk: int) -> np.ndarray:
    """The residual sum of squares of each piece (columns) for each candidate phase (rows): :func:`chunk_rss`
    before the sum over the pieces. Shape ``(len(grid_us), len(tm_us) // chunk)``, C order.

    The (G, n) intermediates are computed in place (two buffers): the same operations on the same values as the
    plain expressions, element by element, without a fresh array per step."""
    g = len(grid_us)
    s = np.subtract(tm_us[None, :], grid_us[:, None])
    if (float(period_us).is_integer() and period_us > 0 and len(tm_us) and len(grid_us)
            and float(np.min(tm_us)) >= float(np.max(grid_us)) and float(np.max(tm_us)) < _EXACT_BELOW):
        mod_whole(s, float(period_us), out=s)  # np.mod's numbers at a third of its cost
    else:
        np.mod(s, period_us, out=s)
    np.subtract(tm_us[None, :], s, out=s)  # (G, n) sample instants: tm − ((tm − φ) mod P)
    s = s.reshape(g, -1, chunk)
    np.subtract(s, s.mean(axis=2, keepdims=True), out=s)
    y = px.reshape(-1, chunk)[None, :, :]
    yc = y - y.mean(axis=2, keepdims=True)
    q = s * s
    sxx = q.sum(axis=2)  # (s * s).sum(axis=2): the same products, computed once
    np.subtract(q, q.mean(axis=2, keepdims=True), out=q)
    w = np.multiply(q, s)  # the scratch buffer of the products below
    with np.errstate(divide="ignore", invalid="ignore"):
        c = w.sum(axis=2) / sxx
        np.multiply(c[:, :, None], s, out=w)
        np.subtract(q, w, out=q)  # q less its projection on s
        qq = np.multiply(q, q, out=w).sum(axis=2)
        sxy = np.multiply(s, yc, out=w).sum(axis=2)
        qy = np.multiply(q, yc, out=w).sum(axis=2)
        syy = (yc * yc).sum(axis=2)
        rss = np.where((sxx > 0) & (qq > 0), syy - sxy**2 / sxx - qy**2 / qq, np.inf)
    return rss


_EXACT_BELOW = 2.0**52


def mod_whole(a: np.ndarray, p: float, out: np.ndarray | None = None) -> np.ndarray:
    """``np.mod(a, p)`` for ``0 <= a < 2**52`` and ``p`` a positive whole number: the very same numbers (the
    exact remainder), from a division, a floor and a subtraction instead of ``fmod`` (~3× cheaper here).

    Why exact: k = floor(fl(a/p)) is the true quotient q or q + 1 (rounding is monotone and whole numbers are
    representable); k·p is exact (a whole number below 2**53); a − k·p is exact by Sterbenz's lemma (k·p within
    a factor 2 of a; or k = 0); when k = q + 1 the difference is negative and adding p gives the true remainder,
    a representable number (a itself, or a − q·p, exact as above), hence exactly. ``np.mod`` returns the exact
    remainder too (``fmod`` is exact and, for a >= 0, needs no sign fix-up; a zero remainder is +0.0 in both)."""
    k = np.divide(a, p)
    np.floor(k, out=k)
    np.multiply(k, p, out=k)
    out = np.subtract(a, k, out=out)
    neg = out < 0.0
    if neg.any():
        np.add(out, p, out=out, where=neg)
    return out
