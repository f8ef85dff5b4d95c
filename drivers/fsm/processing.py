"""Processing of wrench time series (pure numpy/scipy).

- The report's procedure (§7): zero-phase band-pass 0.1f–8f, 1 s sections, drop the first and last, average
  the rest — :func:`bandpass`, :func:`section_average`.
- A low-pass-only variant (cut at 8f) that keeps the mean (mean thrust/lift) — :func:`lowpass`.
- Crank-angle-locked cycle averaging: bin by crank phase, average per bin over complete revolutions, with
  t-based confidence intervals — :func:`cycle_average` (+ :func:`interpolate_angle` to put encoder angles
  on DAQ sample times). Unlike fixed 1 s sections it stays phase-aligned under speed drift and for any f.
- :func:`harmonic_fit`: mean + amplitude/phase of the first k harmonics, ``x = mean + Σ A_k sin(kφ + ψ_k)``.

Signals are arrays whose LAST axis is time (e.g. a (6, n) wrench array or an (n,) channel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal, stats


class ProcessingError(ValueError):
    """Bad input to a processing function; the message names the argument and the allowed range."""


# ----------------------------------------------------------------------------------------------------------
# filtering


def _check_rate(fs_hz: float) -> None:
    if not (isinstance(fs_hz, (int, float)) and math.isfinite(fs_hz) and fs_hz > 0):
        raise ProcessingError(f"fs_hz must be a positive sample rate in Hz, got {fs_hz!r}")


def _check_f(f_hz: float, fs_hz: float, high_factor: float) -> None:
    if not (isinstance(f_hz, (int, float)) and math.isfinite(f_hz) and f_hz > 0):
        raise ProcessingError(f"f_hz (flapping frequency) must be > 0 Hz, got {f_hz!r}")
    nyq = fs_hz / 2.0
    if high_factor * f_hz >= nyq:
        raise ProcessingError(
            f"upper cut-off {high_factor:g}·f = {high_factor * f_hz:g} Hz must be below the Nyquist frequency "
            f"{nyq:g} Hz (sample rate {fs_hz:g} S/s): allowed f < {nyq / high_factor:g} Hz at this rate"
        )


def _filtfilt(sos: np.ndarray, x: np.ndarray, low_hz: float | None, fs_hz: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    if n < 16:
        raise ProcessingError(f"signal too short to filter: {n} samples (need at least 16)")
    # Pad by ~3 periods of the lowest corner (or 3 periods of the upper corner for a low-pass) so the edge
    # transients stay small; capped by the signal length (sosfiltfilt's limit).
    period_samples = int(math.ceil(fs_hz / low_hz)) if low_hz else 0
    padlen = min(n - 1, max(3 * (2 * sos.shape[0] + 1), 3 * period_samples))
    return signal.sosfiltfilt(sos, x, axis=-1, padtype="odd", padlen=padlen)


def bandpass(x: np.ndarray, fs_hz: float, f_hz: float, low_factor: float = 0.1, high_factor: float = 8.0,
             order: int = 2) -> np.ndarray:
    """The report's zero-phase band-pass ``low_factor·f .. high_factor·f`` (Butterworth, ``sosfiltfilt``).

    ``order`` is per band edge of the prototype (the band-pass is 2·order, doubled again by filtfilt);
    the report does not state one; 2 keeps the 0.1f edge's ringing short. Removes the mean.
    """
    _check_rate(fs_hz)
    _check_f(f_hz, fs_hz, high_factor)
    if not 0 < low_factor < high_factor:
        raise ProcessingError(f"need 0 < low_factor < high_factor, got {low_factor}, {high_factor}")
    lo, hi = low_factor * f_hz, high_factor * f_hz
    sos = signal.butter(order, [lo, hi], btype="bandpass", fs=fs_hz, output="sos")
    return _filtfilt(sos, x, lo, fs_hz)


def lowpass(x: np.ndarray, fs_hz: float, f_hz: float, high_factor: float = 8.0, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass at ``high_factor·f``: like :func:`bandpass` but keeps the mean."""
    _check_rate(fs_hz)
    _check_f(f_hz, fs_hz, high_factor)
    sos = signal.butter(order, high_factor * f_hz, btype="lowpass", fs=fs_hz, output="sos")
    return _filtfilt(sos, x, high_factor * f_hz, fs_hz)


# ----------------------------------------------------------------------------------------------------------
# the report's sectioning


@dataclass(frozen=True)
class SectionAverage:
    """Average of fixed-length sections: ``mean``/``std`` (..., m), ``sections`` (k, ..., m), ``t_s`` (m,)."""

    mean: np.ndarray
    std: np.ndarray
    sections: np.ndarray
    t_s: np.ndarray
    n_sections: int
    n_dropped: int


def section_average(x: np.ndarray, fs_hz: float, section_s: float = 1.0, drop_first: int = 1,
                    drop_last: int = 1) -> SectionAverage:
    """Cut ``x`` into whole sections of ``section_s`` (the report: 1 s), drop the first/last, average the rest.

    A trailing partial section is ignored. ``std`` is the section-to-section spread (ddof=1; 0 for one).
    """
    _check_rate(fs_hz)
    x = np.asarray(x, dtype=np.float64)
    m = int(round(section_s * fs_hz))
    if m < 1:
        raise ProcessingError(f"section_s = {section_s} s is shorter than one sample at {fs_hz} S/s")
    if drop_first < 0 or drop_last < 0:
        raise ProcessingError("drop_first and drop_last must be >= 0")
    total = x.shape[-1] // m
    keep = total - drop_first - drop_last
    if keep < 1:
        raise ProcessingError(
            f"signal of {x.shape[-1] / fs_hz:g} s has {total} whole {section_s:g} s sections; dropping "
            f"{drop_first} + {drop_last} leaves none: need at least {(drop_first + drop_last + 1) * section_s:g} s"
        )
    secs = x[..., : total * m].reshape(x.shape[:-1] + (total, m))
    secs = np.moveaxis(secs, -2, 0)[drop_first: total - drop_last]
    mean = secs.mean(axis=0)
    std = secs.std(axis=0, ddof=1) if keep > 1 else np.zeros_like(mean)
    return SectionAverage(mean=mean, std=std, sections=secs, t_s=np.arange(m) / fs_hz,
                          n_sections=keep, n_dropped=total - keep)


# ----------------------------------------------------------------------------------------------------------
# crank-angle-locked cycle averaging


def interpolate_angle(t_enc_ns: np.ndarray, angle_rad: np.ndarray, t_daq_ns: np.ndarray) -> np.ndarray:
    """Unwrapped crank angle (rad) at the DAQ sample times, linear between encoder samples.

    ``t_enc_ns`` must be strictly increasing. DAQ times outside the encoder span get NaN (no
    extrapolation); :func:`cycle_average` ignores those samples. Times are int64 ns on the host clock;
    they are shifted to the first encoder time before the float conversion, so no precision is lost.
    """
    te = np.asarray(t_enc_ns, dtype=np.int64)
    a = np.asarray(angle_rad, dtype=np.float64)
    td = np.asarray(t_daq_ns, dtype=np.int64)
    if te.ndim != 1 or a.shape != te.shape:
        raise ProcessingError(f"t_enc_ns and angle_rad must be 1-D of equal length, got {te.shape} and {a.shape}")
    if te.size < 2:
        raise ProcessingError("need at least 2 encoder samples to interpolate")
    if np.any(np.diff(te) <= 0):
        raise ProcessingError("t_enc_ns must be strictly increasing (sort the telemetry, drop duplicates)")
    ref = te[0]
    xe = (te - ref).astype(np.float64)
    xd = (td - ref).astype(np.float64)
    out = np.interp(xd, xe, a)
    out[(xd < xe[0]) | (xd > xe[-1])] = np.nan
    return out


@dataclass(frozen=True)
class CycleAverage:
    """Crank-phase-locked average.

    ``phase_rad`` (n_bins,) bin centres in [0, 2π); ``mean``, ``std``, ``ci_low``, ``ci_high``, ``ci_half``
    (..., n_bins); ``per_cycle`` (n_cycles, ..., n_bins) each revolution's bin means (NaN for an empty bin);
    ``n_cycles``; ``cycle_count`` (n_bins,) cycles contributing to each bin; ``confidence``.
    """

    phase_rad: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    ci_half: np.ndarray
    per_cycle: np.ndarray
    n_cycles: int
    cycle_count: np.ndarray
    confidence: float
    first_cycle: int


def cycle_average(x: np.ndarray, angle_rad: np.ndarray, n_bins: int = 72, confidence: float = 0.95,
                  phase_offset_rad: float = 0.0) -> CycleAverage:
    """Average ``x`` (..., n) over complete crank revolutions, binned by crank phase.

    ``angle_rad`` (n,): the unwrapped crank angle at each sample (increasing overall; NaN samples are
    ignored). A revolution k spans angles ``[2πk, 2π(k+1)) + phase_offset_rad``; only revolutions fully
    inside the data are used. Per revolution, each bin's value is the mean of its samples; the result is the
    mean over revolutions with a two-sided ``confidence`` interval from the revolution-to-revolution spread
    (Student t, n_cycles − 1 dof). Works for any speed, speed drift and non-integer cycles per record.
    """
    x = np.asarray(x, dtype=np.float64)
    th = np.asarray(angle_rad, dtype=np.float64)
    if th.ndim != 1 or th.shape[0] != x.shape[-1]:
        raise ProcessingError(f"angle_rad must be 1-D with one angle per sample ({x.shape[-1]}), got {th.shape}")
    if not (isinstance(n_bins, (int, np.integer)) and 2 <= n_bins <= 100000):
        raise ProcessingError(f"n_bins must be an integer in 2..100000, got {n_bins!r}")
    if not 0 < confidence < 1:
        raise ProcessingError(f"confidence must be in (0, 1), got {confidence!r}")
    ok = np.isfinite(th)
    if not ok.any():
        raise ProcessingError("angle_rad has no finite values")
    rel = (th - phase_offset_rad) / (2 * np.pi)
    lo, hi = np.nanmin(rel), np.nanmax(rel)
    finite = th[ok]
    if finite.size < 2 or finite[-1] <= finite[0]:
        raise ProcessingError("angle_rad must increase (one turning direction); for the other pass -angle_rad")
    k0 = int(math.ceil(lo))       # first revolution that starts inside the data
    k1 = int(math.floor(hi))      # revolutions k0 .. k1-1 end inside the data
    n_cyc = k1 - k0
    if n_cyc < 1:
        raise ProcessingError(f"data span {hi - lo:.3f} revolutions contains no complete revolution "
                              f"(need at least 1, 2 for confidence intervals)")
    kf = np.floor(rel)
    use = ok & (kf >= k0) & (kf < k1)
    cyc = (kf[use] - k0).astype(np.int64)
    b = np.minimum(((rel[use] - kf[use]) * n_bins).astype(np.int64), n_bins - 1)
    flat = cyc * n_bins + b
    size = n_cyc * n_bins
    counts = np.bincount(flat, minlength=size).astype(np.float64)
    lead = x.shape[:-1]
    xs = x.reshape(-1, x.shape[-1])[:, use]
    sums = np.empty((xs.shape[0], size))
    for i in range(xs.shape[0]):
        sums[i] = np.bincount(flat, weights=xs[i], minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        per = sums / counts  # NaN where a cycle has no sample in a bin
    per = per.reshape(xs.shape[0], n_cyc, n_bins)
    present = (counts.reshape(n_cyc, n_bins) > 0)
    ncount = present.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nansum(per, axis=1) / ncount
        dev = np.where(present[None], per - mean[:, None, :], 0.0)
        var = (dev**2).sum(axis=1) / (ncount - 1)
        std = np.sqrt(var)
        tq = stats.t.ppf(0.5 + confidence / 2, np.maximum(ncount - 1, 1))
        half = np.where(ncount > 1, tq * std / np.sqrt(ncount), np.nan)
    mean[:, ncount == 0] = np.nan
    shape = lead + (n_bins,)
    per_out = np.moveaxis(per, 1, 0).reshape((n_cyc,) + shape)
    mean, std, half = mean.reshape(shape), std.reshape(shape), half.reshape(shape)
    phase = phase_offset_rad + (np.arange(n_bins) + 0.5) * (2 * np.pi / n_bins)
    return CycleAverage(phase_rad=phase, mean=mean, std=std, ci_low=mean - half, ci_high=mean + half,
                        ci_half=half, per_cycle=per_out, n_cycles=n_cyc, cycle_count=ncount,
                        confidence=confidence, first_cycle=k0)


# ----------------------------------------------------------------------------------------------------------
# harmonics


@dataclass(frozen=True)
class HarmonicFit:
    """``x(φ) ≈ mean + Σ_k amplitude[k-1] · sin(k φ + phase_rad[k-1])``; shapes (...,) and (..., k)."""

    mean: np.ndarray
    amplitude: np.ndarray
    phase_rad: np.ndarray
    residual_rms: np.ndarray

    def evaluate(self, phi_rad: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi_rad, dtype=np.float64)
        k = np.arange(1, self.amplitude.shape[-1] + 1)
        arg = k * phi[..., None] if phi.ndim else k * phi
        out = np.asarray(self.mean)[..., None] + np.sum(
            self.amplitude[..., None, :] * np.sin(arg + self.phase_rad[..., None, :]), axis=-1)
        return out


def harmonic_fit(values: np.ndarray, phase_rad: np.ndarray | None = None, n_harmonics: int = 3) -> HarmonicFit:
    """Least-squares fit of the mean and the first ``n_harmonics`` harmonics over the last axis.

    ``phase_rad``: the phase of each value (default: the bin centres ``(j + ½)·2π/N`` of a cycle average).
    NaN values are left out of the fit. Amplitudes are ≥ 0; phases in (−π, π].
    """
    y = np.asarray(values, dtype=np.float64)
    n = y.shape[-1]
    phi = (np.arange(n) + 0.5) * (2 * np.pi / n) if phase_rad is None else np.asarray(phase_rad, dtype=np.float64)
    if phi.shape != (n,):
        raise ProcessingError(f"phase_rad must have one phase per value ({n}), got {phi.shape}")
    if not (isinstance(n_harmonics, (int, np.integer)) and n_harmonics >= 0 and 2 * n_harmonics + 1 <= n):
        raise ProcessingError(f"n_harmonics must be in 0..{(n - 1) // 2} for {n} values, got {n_harmonics!r}")
    k = np.arange(1, n_harmonics + 1)
    cols = [np.ones(n)]
    for kk in k:
        cols += [np.sin(kk * phi), np.cos(kk * phi)]
    X = np.stack(cols, axis=1)
    flat = y.reshape(-1, n)
    coef = np.full((flat.shape[0], X.shape[1]), np.nan)
    resid = np.full(flat.shape[0], np.nan)
    for i, row in enumerate(flat):
        good = np.isfinite(row)
        if good.sum() < X.shape[1]:
            continue
        c, *_ = np.linalg.lstsq(X[good], row[good], rcond=None)
        coef[i] = c
        resid[i] = float(np.sqrt(np.mean((X[good] @ c - row[good]) ** 2)))
    s, c = coef[:, 1::2], coef[:, 2::2]  # A sin(kφ+ψ) = A cosψ sin kφ + A sinψ cos kφ
    lead = y.shape[:-1]
    return HarmonicFit(mean=coef[:, 0].reshape(lead), amplitude=np.hypot(s, c).reshape(lead + (n_harmonics,)),
                       phase_rad=np.arctan2(c, s).reshape(lead + (n_harmonics,)), residual_rms=resid.reshape(lead))
