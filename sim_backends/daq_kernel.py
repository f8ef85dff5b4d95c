"""The simulated DAQ's compiled pull (numba, optional): plant history rows -> six load-cell volts at the
sample instants, in one loop (``SimDaqSource._pull``'s numpy path, fused).

Per new row (``COLS`` order ``phi1, phi2, w1, w2, a1, a2, i1, i2``) the wrench tables' cubics (Horner, as
``PlantTables.side_loads_t``) give ``(Fy, Fz, Mx)`` per side; the folded map ``side_to_u`` (6, 6) takes the
six side loads to volts space (``U = A mix^T f``, see ``SimDaqSource._setup_rows_to_volts``). Each sample ``j``
(physics time ``s = j dts - delay`` since the first row's step) is the linear interpolation of ``U`` between
the rows around ``s`` (row 0's value before the first row, the last row's value on or after it), plus the
constant ``const_v`` (the setup weight in volts, and the offsets when no sensor effect lies between), plus the
noise drawn by the caller. Linear maps commute with the interpolation, so this equals the numpy path to
rounding (the 6 x 6 sums are in another order: ~1e-15 relative).

Samples averaged over their periods (:func:`mean_samples`) are instead the mean of that interpolant over the
window ``[s - dts/2, s + dts/2]``: the integral ``sim_backends.daq_sim.window_means`` takes, on the same
volts-space rows, summed per window in time order (``window_means`` arranges the same trapezoids for few numpy
calls: the two agree to rounding, ~1e-15 relative).

Between pulls the rows still needed are kept (``state``): at their instants only the last row (every sample not
generated yet lies after it: a pull generates every sample whose physics time its rows cover); averaged, the
rows from the one at or before the next sample's window start on (the window reaches back up to one sample
period before the last row: ``ceil(dts / period) + 1`` rows at most, :func:`state_rows` with a margin).

numba is optional (the ``fast`` extra): :func:`available` is False when it is missing or when the
environment variable ``RIG_SIM_JIT`` is ``0``; the DAQ then takes its numpy path (without numba the functions
here stay plain Python). They are compiled by :func:`sim_backends.jit.kernel`, once per machine (cached).
"""

from __future__ import annotations

import numpy as np

from sim_backends import jit
from sim_backends.jit import kernel

STATE_SIZE = 8
"""A one-row ``state`` (the instant pull's): [rows kept (0/1), the row's time since the first row's step [ns], its
volts-space load (6)]. A state of ``k`` rows (:func:`new_state`): [rows kept, their times (k), their loads (k x 6,
row by row)]."""


def available() -> bool:
    """Whether the compiled pull can be used: the kernels compiled (numba importable and ``RIG_SIM_JIT`` not 0
    at import) and not switched off since by ``RIG_SIM_JIT=0``."""
    return jit.COMPILED and jit.jit_wanted()


def state_rows(dts: float, period: float) -> int:
    """Rows a state must hold for :func:`mean_samples` at sample period ``dts`` and row period ``period`` [ns]:
    the row at or before the next window's start and those after it up to the last row, which lies within one
    sample period after that start (``ceil(dts / period) + 1``), plus a margin of two for rounding."""
    return int(np.ceil(dts / period)) + 3


def new_state(rows: int = 1) -> np.ndarray:
    """A fresh ``state`` (no row yet) holding up to ``rows`` rows (1 for :func:`interp_samples`)."""
    return np.zeros(1 + 7 * int(rows))


@kernel
def rows_to_u(rows, wt, n_tab, phi0, inv_h, side_to_u):
    """History rows (m, 8) -> volts-space loads (m, 6): Horner on the wrench tables per side (the operations of
    ``PlantTables.side_loads_t``, element by element), then ``side_to_u`` (6, 6) on (Fy1, Fz1, Mx1, Fy2, Fz2,
    Mx2)."""
    m = rows.shape[0]
    u = np.empty((m, 6))
    f = np.empty(6)
    for i in range(m):
        for side in range(2):
            xs = (rows[i, side] - phi0) * inv_h
            k = np.floor(xs)
            t = xs - k
            ki = int(k) % n_tab
            w = rows[i, 2 + side]
            a = rows[i, 4 + side]
            w2 = w * w
            for q in range(3):
                c0 = ((wt[ki, 3, q] * t + wt[ki, 2, q]) * t + wt[ki, 1, q]) * t + wt[ki, 0, q]
                c1 = ((wt[ki, 3, q + 3] * t + wt[ki, 2, q + 3]) * t + wt[ki, 1, q + 3]) * t + wt[ki, 0, q + 3]
                c2 = ((wt[ki, 3, q + 6] * t + wt[ki, 2, q + 6]) * t + wt[ki, 1, q + 6]) * t + wt[ki, 0, q + 6]
                f[side * 3 + q] = (c1 * a + c0) + c2 * w2
        for c in range(6):
            acc = 0.0
            for s in range(6):
                acc += side_to_u[c, s] * f[s]
            u[i, c] = acc
    return u


@kernel
def interp_samples(u, n0, period, j0, n, dts, delay, const_v, noise, noise_pos, state):
    """Samples ``j0 .. j0+n-1`` (6, n) from volts-space rows ``u`` (m, 6) at steps ``n0 .. n0+m-1`` (times
    ``step * period`` [ns]) and the last row of the previous pull (``state``), as the numpy path computes them:
    sample time ``s = j dts - delay``; between rows ``lo + (hi - lo) (s - t_lo) / (t_hi - t_lo)``; before the
    first row known, that row's value; at or after the last row, the last row's value; then ``+ const_v`` (6,)
    and ``+ noise[:, noise_pos + i]`` for sample i (no noise when ``noise`` has no column). ``state`` becomes
    the last row."""
    m = u.shape[0]
    out = np.empty((6, n))
    have_prev = state[0] != 0.0
    add_noise = noise.shape[1] > 0
    # row r of the combined sequence: r = -1 the previous pull's last row (if any), r = 0..m-1 the new rows
    r = -1 if have_prev else 0
    r_last = m - 1
    t_first = state[1] if have_prev else n0 * period
    for i in range(n):
        s = (j0 + i) * dts - delay
        # advance r to the last row at or before s (rows only move forward: the samples are in time order)
        while r < r_last and (n0 + r + 1) * period <= s:
            r += 1
        t_lo = state[1] if r < 0 else (n0 + r) * period
        if r == r_last or s < t_first:  # the last row (or on/after it), or before the first row known
            for c in range(6):
                lo = state[2 + c] if r < 0 else u[r, c]
                out[c, i] = lo
        else:
            t_hi = (n0 + r + 1) * period
            frac = (s - t_lo) / (t_hi - t_lo)
            for c in range(6):
                lo = state[2 + c] if r < 0 else u[r, c]
                out[c, i] = (u[r + 1, c] - lo) * frac + lo
        for c in range(6):
            out[c, i] += const_v[c]
        if add_noise:
            for c in range(6):
                out[c, i] += noise[c, noise_pos + i]
    if m:
        state[0] = 1.0
        state[1] = (n0 + m - 1) * period
        for c in range(6):
            state[2 + c] = u[m - 1, c]
    return out


@kernel
def _value_at(tt, uu, r, last, x, out):
    """``out`` (6,) = the interpolant of rows (``tt``, ``uu``) at ``x``, ``r`` the row at or before ``x`` (0 before
    the first row): that row's value before the first row or from the last row on, else the chord."""
    if r == last or x < tt[0]:
        for c in range(6):
            out[c] = uu[r, c]
    else:
        t_lo = tt[r]
        frac = (x - t_lo) / (tt[r + 1] - t_lo)
        for c in range(6):
            lo = uu[r, c]
            out[c] = lo + (uu[r + 1, c] - lo) * frac


@kernel
def mean_samples(u, n0, period, j0, n, dts, delay, const_v, noise, noise_pos, state):
    """Samples ``j0 .. j0+n-1`` (6, n), each the mean over ``[s - dts/2, s + dts/2]`` (``s = j dts - delay``) of
    the linear interpolant of the rows kept in ``state`` followed by the volts-space rows ``u`` (m, 6) at steps
    ``n0 .. n0+m-1`` (times ``step * period`` [ns]); the first row's value before it, the last row's from it
    on (``sim_backends.daq_sim.window_means``'s integral, summed in time order): the part before the first row,
    the trapezoid from the window's start to the next row (or to its end, within one interval), those of the
    whole intervals inside, the one from the last row inside to the end; divided by ``dts``. Then ``+ const_v`` (6,) and
    ``+ noise[:, noise_pos + i]`` for sample i (no noise when ``noise`` has no column). ``state`` (of
    :func:`state_rows` rows, see :func:`new_state`) becomes the rows from the one at or before the next sample's
    window start on."""
    m = u.shape[0]
    cap = (state.shape[0] - 1) // 7
    k = int(state[0])
    n_rows = k + m
    # the combined sequence: the kept rows, then the new ones
    tt = np.empty(n_rows)
    uu = np.empty((n_rows, 6))
    for r in range(k):
        tt[r] = state[1 + r]
        for c in range(6):
            uu[r, c] = state[1 + cap + 6 * r + c]
    for r in range(m):
        tt[k + r] = (n0 + r) * period
        for c in range(6):
            uu[k + r, c] = u[r, c]
    out = np.empty((6, n))
    if n_rows == 0:
        return out
    last = n_rows - 1
    t_first = tt[0]
    half = 0.5 * dts
    add_noise = noise.shape[1] > 0
    ua = np.empty(6)
    ub = np.empty(6)
    ra = 0  # the row at or before the window's start (0 before the first row; the windows move forward)
    for i in range(n):
        s = (j0 + i) * dts - delay
        a = s - half
        b = s + half
        while ra < last and tt[ra + 1] <= a:
            ra += 1
        rb = ra  # the row at or before the window's end
        while rb < last and tt[rb + 1] <= b:
            rb += 1
        _value_at(tt, uu, ra, last, a, ua)
        _value_at(tt, uu, rb, last, b, ub)
        ta = a if a > t_first else t_first  # before the first row the value is constant: (t_first - a) u0
        w0 = ta - a
        if ra == rb:  # the window within one row interval (or before the first row, or after the last)
            w1 = (b - ta) * 0.5
            for c in range(6):
                acc = w0 * ua[c]
                acc += w1 * (ua[c] + ub[c])
                out[c, i] = acc
        else:
            w1 = (tt[ra + 1] - ta) * 0.5
            w2 = (b - tt[rb]) * 0.5
            for c in range(6):
                acc = w0 * ua[c]
                acc += w1 * (ua[c] + uu[ra + 1, c])
                for j in range(ra + 1, rb):
                    acc += (tt[j + 1] - tt[j]) * 0.5 * (uu[j, c] + uu[j + 1, c])
                acc += w2 * (uu[rb, c] + ub[c])
                out[c, i] = acc
        for c in range(6):
            out[c, i] = out[c, i] / dts + const_v[c]
        if add_noise:
            for c in range(6):
                out[c, i] += noise[c, noise_pos + i]
    # keep the rows from the one at or before the next sample's window start (computed as the next pull will)
    a_next = ((j0 + n) * dts - delay) - half
    r_keep = ra
    while r_keep < last and tt[r_keep + 1] <= a_next:
        r_keep += 1
    n_keep = n_rows - r_keep
    if n_keep > cap:
        raise ValueError("daq_kernel.mean_samples: the state holds too few rows for the sample period")
    state[0] = n_keep
    for q in range(n_keep):
        state[1 + q] = tt[r_keep + q]
        for c in range(6):
            state[1 + cap + 6 * q + c] = uu[r_keep + q, c]
    return out


@kernel
def pull_tables(rows, n0, period, wt, n_tab, phi0, inv_h, side_to_u, j0, n, dts, delay, const_v, noise,
                noise_pos, state, average):
    """Volts (6, n) of samples ``j0 .. j0+n-1`` from new history rows (m, 8) at steps ``n0 ..`` on the plant's
    tables (``wt``: ``PlantTables.wrench_t``, (n_tab, 4, 9)): :func:`rows_to_u` then :func:`mean_samples` when
    ``average`` (samples averaged over their periods), else :func:`interp_samples` (which see); updates
    ``state``."""
    u = rows_to_u(rows, wt, n_tab, phi0, inv_h, side_to_u)
    if average:
        return mean_samples(u, n0, period, j0, n, dts, delay, const_v, noise, noise_pos, state)
    return interp_samples(u, n0, period, j0, n, dts, delay, const_v, noise, noise_pos, state)
