"""One processing path for measured positions and the signals fitted against them.

Identification on measured data (the inverse-dynamic identification of Gautier and co-workers) treats a sampled
axis this way, and so does everything here:

1. **Position**: a zero-phase low-pass (Butterworth, order 4, run forward and backward) at a cut-off of
   ``CUTOFF_FACTOR`` (5) x the closed-loop bandwidth of the position loop; velocity and acceleration are central
   differences of the filtered position (``v_k = (x_k+1 - x_k-1) / 2 dt``, ``a_k = (x_k+1 - 2 x_k + x_k-1) / dt^2``).
   The cut-off sits well above the loop's band, so the filter does not bias the acceleration in the band the
   fit uses, and well below the band where encoder quantisation dominates the second difference.
2. **Parallel decimation**: the measured force (torque, current) and every regressor column pass through the
   same anti-alias filter and decimation, ``scipy.signal.decimate`` (Chebyshev I order 8 at 0.8 x the new
   Nyquist frequency, zero-phase), in stages of at most 10. Filtering is linear, so ``Y = W theta`` holds for
   the filtered ``Y`` and ``W`` with the same ``theta``; what the filter removes (control noise above the
   band, the current loop's ripple) leaves both sides alike. The default factor is ``0.8 f_nyq / (2 bw)``.
3. **Edges**: the samples within the filters' transients of either end are dropped (:attr:`SignalPath.edge`).

The bandwidth comes from what is known about the loop: a rig's drive gains, a ``--bandwidth-hz`` given by the
user, the closed-loop response from a reference-position column (:func:`bandwidth_from_reference`), or, with
nothing else, the frequency where the position's spectrum meets its noise floor (the cut-off is put there,
:func:`bandwidth_from_noise_floor`).

Pure functions of arrays; :class:`SignalError` names what is wrong with an input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

#: cut-off of the position filter / closed-loop bandwidth
CUTOFF_FACTOR = 5.0
#: Butterworth order of the position filter
FILTER_ORDER = 4
#: the position filter is skipped when its cut-off would be above this fraction of the Nyquist frequency
MAX_CUTOFF_FRACTION = 0.8
#: largest factor of one decimation stage (scipy.signal.decimate asks for several calls above ~13)
MAX_STAGE = 10
#: samples (of the stage's input) per unit factor over which a decimation stage spreads the position filter's
#: edge error into its neighbours (its impulse response falls below 1 % after about 12 per unit factor; the
#: parallel filtering itself needs no edge: ``sosfiltfilt``'s odd extension is linear, so ``Y = W theta`` holds
#: there too)
DECIMATION_TAIL_PER_FACTOR = 12
#: the default decimation keeps at least this many samples
MIN_DECIMATED_SAMPLES = 1000
#: the Butterworth filter's response has decayed to 1e-3 after this many periods of its cut-off
BUTTER_TAIL_PERIODS = 3.0


class SignalError(ValueError):
    """A measured signal cannot be used as given; the message names it and says what is allowed."""


def sample_rate_hz(t_s: np.ndarray, name: str = "t", min_samples: int = 50) -> float:
    """Sample rate of a uniformly sampled, strictly increasing time vector (a :class:`SignalError` otherwise)."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < min_samples:
        raise SignalError(f"{name}: need at least {min_samples} samples in one column, got {t.size}")
    if not np.all(np.isfinite(t)):
        i = int(np.argmax(~np.isfinite(t)))
        raise SignalError(f"{name}: sample {i + 1} is NaN or inf")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise SignalError(f"{name}: time must increase strictly; sample {i + 2} (t = {t[i + 1]:g}) follows "
                          f"t = {t[i]:g}")
    med = float(np.median(dt))
    if np.max(np.abs(dt - med)) > 0.01 * med:
        raise SignalError(f"{name}: sampling must be uniform (steps within 1 % of the median {med:g}); largest "
                          f"step {float(dt.max()):g}, smallest {float(dt.min()):g} -- resample first")
    return 1.0 / med


def default_decimation(fs_hz: float, bandwidth_hz: float, fraction: float = 0.8) -> int:
    """``fraction * f_nyquist / (2 bandwidth)`` rounded down, at least 1."""
    if not (bandwidth_hz > 0 and math.isfinite(bandwidth_hz)):
        return 1
    return max(1, int(math.floor(fraction * 0.5 * fs_hz / (2.0 * bandwidth_hz))))


def decimation_stages(factor: int) -> tuple[int, ...]:
    """``factor`` as a product of stages of at most :data:`MAX_STAGE`, largest first (a prime above it is
    rounded down to the nearest product that factors)."""
    f = int(factor)
    if f <= 1:
        return ()
    stages: list[int] = []
    rest = f
    while rest > MAX_STAGE:
        for s in range(MAX_STAGE, 1, -1):
            if rest % s == 0:
                stages.append(s)
                rest //= s
                break
        else:
            rest -= 1           # a large prime: the next lower composite
    if rest > 1:
        stages.append(rest)
    return tuple(sorted(stages, reverse=True))


@dataclass(frozen=True)
class SignalPath:
    """The processing settings of one dataset (see the module docstring). ``cutoff_hz`` None: no position
    filter (the cut-off would be above ``MAX_CUTOFF_FRACTION`` of Nyquist)."""

    fs_hz: float
    bandwidth_hz: float
    cutoff_hz: float | None
    factor: int = 1
    edge: int = 0                       # raw samples dropped at each end
    bandwidth_source: str = "given"

    @classmethod
    def for_bandwidth(cls, fs_hz: float, bandwidth_hz: float, *, decimation: int | None = None,
                      source: str = "given", cutoff_hz: float | None = None, n: int | None = None) -> "SignalPath":
        """Settings for a loop of ``bandwidth_hz``: cut-off ``CUTOFF_FACTOR x`` it (or ``cutoff_hz``), the default
        decimation (or ``decimation``; for ``n`` samples at most ``n / MIN_DECIMATED_SAMPLES``), and the edge to
        drop."""
        if not (bandwidth_hz > 0 and math.isfinite(bandwidth_hz)):
            raise SignalError(f"bandwidth must be a positive number of Hz, got {bandwidth_hz!r}")
        if decimation is not None and (int(decimation) != decimation or decimation < 1):
            raise SignalError(f"decimation must be a whole number >= 1, got {decimation!r}")
        fc = CUTOFF_FACTOR * bandwidth_hz if cutoff_hz is None else float(cutoff_hz)
        if fc >= MAX_CUTOFF_FRACTION * 0.5 * fs_hz:
            fc_eff = None
        else:
            fc_eff = fc
        if decimation is None:
            q = default_decimation(fs_hz, bandwidth_hz)
            if n is not None:
                q = max(1, min(q, n // MIN_DECIMATED_SAMPLES))
        else:
            q = int(decimation)
        edge = 2
        if fc_eff is not None:
            edge += int(math.ceil(BUTTER_TAIL_PERIODS * fs_hz / fc_eff))
        acc = 1
        for s in decimation_stages(q):
            edge += DECIMATION_TAIL_PER_FACTOR * s * acc
            acc *= s
        return cls(float(fs_hz), float(bandwidth_hz), fc_eff, int(np.prod(decimation_stages(q)) or 1), edge, source)

    # ---------------------------------------------------------------------------------------------- position
    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(filtered x, velocity, acceleration) along axis 0; the first and last sample repeat their neighbour's
        differences (they lie in the dropped edge)."""
        x = np.asarray(x, dtype=float)
        if self.cutoff_hz is not None:
            sos = signal.butter(FILTER_ORDER, self.cutoff_hz, fs=self.fs_hz, output="sos")
            xf = signal.sosfiltfilt(sos, x, axis=0)
        else:
            xf = x.copy()
        return (xf, *central_differences(xf, 1.0 / self.fs_hz))

    # ---------------------------------------------------------------------------------------------- columns
    def decimate(self, X: np.ndarray) -> np.ndarray:
        """``X`` (n,) or (n, k) through the anti-alias filter and decimation (all columns alike)."""
        return decimate_columns(X, self.factor)

    def n_out(self, n: int) -> int:
        """Length of a decimated column of ``n`` samples."""
        m = n
        for s in decimation_stages(self.factor):
            m = -(-m // s)
        return m

    def kept(self, n: int) -> slice:
        """The decimated samples of an ``n``-sample column that lie outside the dropped edges."""
        e = -(-self.edge // self.factor)
        m = self.n_out(n)
        if m - 2 * e < 8:
            raise SignalError(f"only {n} samples: after dropping {self.edge} at each end for the filters and "
                              f"decimating by {self.factor}, fewer than 8 remain -- record longer or give a "
                              f"higher bandwidth")
        return slice(e, m - e)

    def reduce(self, X: np.ndarray) -> np.ndarray:
        """Decimate and drop the edges."""
        X = np.asarray(X, dtype=float)
        return self.decimate(X)[self.kept(X.shape[0])]

    def raw_index(self, n: int) -> np.ndarray:
        """Raw sample index of each kept decimated sample."""
        k = self.kept(n)
        return np.arange(self.n_out(n))[k] * self.factor

    def as_dict(self) -> dict:
        return {"cutoff_hz": self.cutoff_hz, "bandwidth_hz": self.bandwidth_hz,
                "bandwidth_source": self.bandwidth_source, "filter": f"Butterworth order {FILTER_ORDER}, zero-phase"
                if self.cutoff_hz is not None else "none (cut-off above 0.8 x Nyquist)",
                "decimation": {"factor": self.factor, "stages": list(decimation_stages(self.factor)),
                               "rate_hz": self.fs_hz / self.factor, "edge_samples_dropped": self.edge}}


def central_differences(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(velocity, acceleration) by three-point central differences along axis 0 (ends copied from their
    neighbours). A harmonic of ``w`` keeps ``sin(w dt) / (w dt)`` of its velocity and
    ``(sin(w dt / 2) / (w dt / 2))^2 = 1 - (w dt)^2 / 12 + ...`` of its acceleration; where no position filter runs
    (rig recordings on the telemetry grid) the acceleration of 14 Hz on a 169 Hz grid comes out 2.2 % low."""
    x = np.asarray(x, dtype=float)
    if x.shape[0] < 3:
        raise SignalError(f"need at least 3 samples to differentiate, got {x.shape[0]}")
    v = np.empty_like(x)
    a = np.empty_like(x)
    v[1:-1] = (x[2:] - x[:-2]) / (2.0 * dt)
    a[1:-1] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt * dt)
    v[0], v[-1] = v[1], v[-2]
    a[0], a[-1] = a[1], a[-2]
    return v, a


def decimate_columns(X: np.ndarray, factor: int) -> np.ndarray:
    """``scipy.signal.decimate`` (IIR, zero-phase) along axis 0 in stages (:func:`decimation_stages`)."""
    out = np.asarray(X, dtype=float)
    for s in decimation_stages(factor):
        out = signal.decimate(out, s, ftype="iir", axis=0, zero_phase=True)
    return out


# --------------------------------------------------------------------------------------------- bandwidth
def loop_bandwidth_hz(w_rad_s: np.ndarray, T: np.ndarray) -> float | None:
    """The lowest frequency [Hz] where ``|T(jw)|`` first falls below 1/sqrt 2 (None if it never does)."""
    mag = np.abs(np.asarray(T))
    below = np.nonzero(mag < 1.0 / math.sqrt(2.0))[0]
    if below.size == 0 or below[0] == 0:
        return None
    k = int(below[0])
    m0, m1 = mag[k - 1], mag[k]
    f = (m0 - 1.0 / math.sqrt(2.0)) / (m0 - m1) if m0 != m1 else 0.0
    w = w_rad_s[k - 1] * (w_rad_s[k] / w_rad_s[k - 1]) ** f
    return float(w / (2 * math.pi))


def bandwidth_from_reference(reference: np.ndarray, position: np.ndarray, fs_hz: float) -> float | None:
    """Closed-loop bandwidth from a reference and the measured position: the first -3 dB point of the H1
    estimate ``P_rq / P_rr`` (Welch, Hann windows of up to 4096 samples). None when the response never falls
    to -3 dB in the band where the reference has power (then the loop is faster than the excitation shows)."""
    r = np.asarray(reference, float)
    q = np.asarray(position, float)
    nper = int(min(4096, max(64, r.size // 4)))
    f, Prq = signal.csd(r, q, fs=fs_hz, nperseg=nper, detrend="linear")
    _, Prr = signal.welch(r, fs=fs_hz, nperseg=nper, detrend="linear")
    ok = Prr > 1e-12 * float(Prr.max())
    if not np.any(ok[1:]):
        return None
    H = np.where(ok, Prq / np.where(ok, Prr, 1.0), 0.0)
    # the response must start near 1 (a position loop follows its reference at low frequency)
    if abs(abs(H[1]) - 1.0) > 0.3:
        return None
    w = 2 * math.pi * f[1:]
    mask = ok[1:]
    return loop_bandwidth_hz(w[mask], H[1:][mask])


def bandwidth_from_noise_floor(position: np.ndarray, fs_hz: float, factor: float = CUTOFF_FACTOR,
                               above: float = 10.0) -> float:
    """The highest frequency where the position's power spectrum is ``above`` times its noise floor (the
    median level of the top 40 % of the band, where quantisation and sensor noise are flat), divided by
    ``factor`` -- so the default cut-off lands where the signal meets the noise."""
    x = np.asarray(position, float)
    nper = int(min(2048, max(64, x.size // 8)))
    f, P = signal.welch(x, fs=fs_hz, nperseg=nper, detrend="linear")
    floor = float(np.median(P[f > 0.6 * 0.5 * fs_hz]))
    idx = np.nonzero(P > above * max(floor, 1e-300))[0]
    f_cross = float(f[idx.max()]) if idx.size else 0.5 * fs_hz
    f_cross = max(f_cross, 4.0 * fs_hz / x.size)
    return f_cross / factor
