"""Zero-phase smoothing and differentiation of sampled positions (Savitzky-Golay), and sampling checks."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter


class TraceInputError(ValueError):
    """The data handed to the tracer cannot be used; the message names the field and what is allowed."""


def sample_rate_hz(t_s: np.ndarray, name: str = "t") -> float:
    """Sample rate of a uniformly sampled, increasing time vector (error otherwise)."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 50:
        raise TraceInputError(f"{name}: need at least 50 samples in one column, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise TraceInputError(f"{name}: contains NaN or inf")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise TraceInputError(f"{name}: must increase strictly; sample {i + 1} (t = {t[i + 1]:g} s) does not")
    med = float(np.median(dt))
    if np.max(np.abs(dt - med)) > 0.01 * med:
        raise TraceInputError(f"{name}: sampling must be uniform (steps within 1 % of the median {med:g} s); "
                              f"largest step {float(dt.max()):g} s, smallest {float(dt.min()):g} s -- resample first")
    return 1.0 / med


def signal_bandwidth_hz(x: np.ndarray, fs_hz: float, fraction: float = 0.99) -> float:
    """Frequency below which ``fraction`` of the power of the velocity (first difference of x) lies."""
    v = np.diff(np.asarray(x, float))
    v = v - v.mean()
    P = np.abs(np.fft.rfft(v * np.hanning(v.size))) ** 2
    f = np.fft.rfftfreq(v.size, 1.0 / fs_hz)
    c = np.cumsum(P)
    if c[-1] <= 0:
        return fs_hz / 20.0
    return float(f[min(int(np.searchsorted(c, fraction * c[-1])), f.size - 1)])


def sg_window(fs_hz: float, bandwidth_hz: float, polyorder: int = 4, cutoff_factor: float = 4.0,
              n: int | None = None) -> int:
    """Odd Savitzky-Golay window whose -3 dB cut-off is ``cutoff_factor * bandwidth_hz``.

    Uses Schafer's approximation ``f_c / (fs/2) = (p + 1) / (3.2 M - 4.6)`` for a window of 2M + 1 samples."""
    fc = max(cutoff_factor * bandwidth_hz, 1e-9)
    M = ((polyorder + 1) * fs_hz / (2.0 * fc) + 4.6) / 3.2
    w = 2 * int(math.ceil(M)) + 1
    w = max(w, polyorder + 3 if (polyorder + 3) % 2 else polyorder + 4)
    if n is not None:
        w = min(w, (n // 4) * 2 + 1)
    return w


def derivatives(x: np.ndarray, fs_hz: float, window: int, polyorder: int = 4
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(smoothed x, velocity, acceleration) by one zero-phase Savitzky-Golay fit (along axis 0)."""
    dt = 1.0 / fs_hz
    xs = savgol_filter(x, window, polyorder, deriv=0, axis=0, mode="interp")
    v = savgol_filter(x, window, polyorder, deriv=1, delta=dt, axis=0, mode="interp")
    a = savgol_filter(x, window, polyorder, deriv=2, delta=dt, axis=0, mode="interp")
    return xs, v, a


def smooth(u: np.ndarray, window: int, polyorder: int = 4) -> np.ndarray:
    """The same zero-phase Savitzky-Golay smoothing applied to a measured input (so both sides of the
    regression see the same filter)."""
    return savgol_filter(u, window, polyorder, deriv=0, axis=0, mode="interp")
