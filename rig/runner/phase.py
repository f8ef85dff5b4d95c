"""The phase between the two cranks: measured from drive-time-stamped positions, filtered, and held.

Convention: crank 2 lags crank 1 by ``phs``; measured phase = angle1 − angle2 at the same instant,
in degrees, wrapped to (−180, 180], in the direction of motion. Each drive's position sample is placed on
the host time base through its TM clock map; crank 2's position is carried to crank 1's sample instant with
its measured speed.

A raw measurement is noisy: a drive reports the position of its last control-loop sample, so each PX is
up to one loop period (250 µs at 4 kHz) old — 0.6° of crank angle at 7 Hz. ``PhaseEstimator`` is a small
Kalman-style (α–β) filter whose prediction uses the speed difference the runner itself commands (so its own
trims show up at once, without filter lag) plus an estimated drift (crystal skew); measurements only correct
what is not commanded. ``PhaseTrajectory`` turns an online phase step into a smooth planned path with its
feed-forward speed trim, and ``PhaseLock`` closes the loop on what remains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.units import counts_to_deg, deg_to_counts


def wrap_deg(x: float) -> float:
    """Wrap an angle to (−180, 180]."""
    y = (x + 180.0) % 360.0 - 180.0
    return 180.0 if y == -180.0 else y


@dataclass(frozen=True)
class AxisSample:
    t_ns: float  # host time of the sample (from the TM map)
    px_counts: int
    vx_counts_s: float


def measured_phase_deg(a: AxisSample, b: AxisSample, counts_per_rev: float) -> float:
    """angle1 − angle2 at ``a``'s instant (b carried there with its speed)."""
    px_b = b.px_counts + b.vx_counts_s * (a.t_ns - b.t_ns) * 1e-9
    return wrap_deg(counts_to_deg(a.px_counts - px_b, counts_per_rev))


class PhaseEstimator:
    """α–β filter of the phase with the commanded speed difference as known input.

    ``alpha`` weighs each new measurement (0.03: noise reduced about 8×, unknown changes followed with a
    time constant of ~33 samples); ``beta`` follows a constant drift (two crystals tens of ppm apart).
    ``lag_s`` models how the drive applies a new jog speed (its SF smoothing) as a first-order lag.
    """

    def __init__(self, alpha: float = 0.03, beta: float | None = None, lag_s: float = 0.025) -> None:
        if not 0 < alpha <= 1:
            raise ValueError(f"estimator alpha must be in (0, 1], got {alpha}")
        self.alpha = alpha
        self.beta = beta if beta is not None else alpha * alpha / (2.0 - alpha)
        self.lag_s = lag_s
        self.phase_deg: float | None = None
        self.drift_deg_s = 0.0
        self._u_eff = 0.0
        self._t: float | None = None

    def reset(self) -> None:
        self.phase_deg = None
        self.drift_deg_s = 0.0
        self._t = None

    def update(self, t_ns: float, measured_deg: float, commanded_rate_deg_s: float, adapt_drift: bool = True) -> float:
        """Add a measurement at ``t_ns``; ``commanded_rate_deg_s`` = (speed1 − speed2) commanded since the
        previous update, in °/s. ``adapt_drift=False`` holds the drift estimate (during planned phase moves,
        where the residual is the drive's transient, not the crystals' drift). Returns the filtered phase."""
        if self.phase_deg is None or self._t is None:
            self.phase_deg = measured_deg
            self._t = t_ns
            self._u_eff = commanded_rate_deg_s
            return measured_deg
        dt = max(0.0, (t_ns - self._t) * 1e-9)
        self._t = t_ns
        if self.lag_s > 0:
            a = 1.0 - math.exp(-dt / self.lag_s)
            u_prev = self._u_eff
            self._u_eff += a * (commanded_rate_deg_s - self._u_eff)
            u = 0.5 * (u_prev + self._u_eff)
        else:
            u = commanded_rate_deg_s
        pred = self.phase_deg + (u + self.drift_deg_s) * dt
        r = wrap_deg(measured_deg - pred)
        self.phase_deg = pred + self.alpha * r
        if dt > 0 and adapt_drift:
            self.drift_deg_s += self.beta * r / dt
        return self.phase_deg


class PhaseTrajectory:
    """A smooth move of the phase target from ``start`` to ``end``: raised-cosine speed bump.

    ``reference(t)`` is the planned phase; ``feedforward_counts_s(t)`` the trim of crank 2 that realises it
    (negative = slow crank 2 down = more lag = larger phase).
    """

    def __init__(self, start_deg: float, end_deg: float, t0_ns: float, jog_counts_s: float,
                 counts_per_rev: float, max_trim_fraction: float = 0.04, min_duration_s: float = 0.3) -> None:
        self.start = start_deg
        self.end = end_deg
        self.t0 = t0_ns
        self.cpr = counts_per_rev
        delta_counts = abs(deg_to_counts(end_deg - start_deg, counts_per_rev))
        peak_allowed = max(1.0, abs(jog_counts_s) * max_trim_fraction)
        # the bump's peak speed is 2·Δ/T
        self.duration_s = max(min_duration_s, 2.0 * delta_counts / peak_allowed) if delta_counts else 0.0

    def done(self, t_ns: float) -> bool:
        return (t_ns - self.t0) * 1e-9 >= self.duration_s

    def _s(self, t_ns: float) -> float:
        if self.duration_s <= 0:
            return 1.0
        x = min(1.0, max(0.0, (t_ns - self.t0) * 1e-9 / self.duration_s))
        return x - math.sin(2 * math.pi * x) / (2 * math.pi)

    def reference(self, t_ns: float) -> float:
        return self.start + (self.end - self.start) * self._s(t_ns)

    def feedforward_counts_s(self, t_ns: float) -> float:
        if self.duration_s <= 0 or self.done(t_ns) or t_ns < self.t0:
            return 0.0
        x = (t_ns - self.t0) * 1e-9 / self.duration_s
        rate_deg_s = (self.end - self.start) / self.duration_s * (1 - math.cos(2 * math.pi * x))
        return -deg_to_counts(rate_deg_s, self.cpr)


@dataclass
class PhaseLockGains:
    """Speed trim of crank 2 = −(err/tau + ki·∫err), err in counts; clamped to a fraction of the jog speed."""

    tau_s: float = 0.15
    ki_per_s2: float = 1.0
    max_trim_fraction: float = 0.05


class PhaseLock:
    """PI trim of crank 2's jog speed that holds the (filtered) phase on its reference.

    Positive error (phase smaller than the reference) means crank 2 is not lagging enough: slow it down.
    """

    def __init__(self, counts_per_rev: float, gains: PhaseLockGains | None = None) -> None:
        self.cpr = counts_per_rev
        self.g = gains or PhaseLockGains()
        self._integral = 0.0
        self._last_t: float | None = None

    def reset(self) -> None:
        self._integral = 0.0
        self._last_t = None

    def trim_counts_s(self, error_deg: float, t_ns: float, jog_counts_s: float, integrate: bool = True) -> float:
        """``integrate=False`` holds the integral (during planned moves, where errors are transient)."""
        err_counts = error_deg * self.cpr / 360.0
        dt = 0.0 if self._last_t is None else max(0.0, (t_ns - self._last_t) * 1e-9)
        self._last_t = t_ns
        limit = abs(jog_counts_s) * self.g.max_trim_fraction + 50.0
        p = err_counts / self.g.tau_s
        new_int = self._integral + self.g.ki_per_s2 * err_counts * dt
        if integrate and abs(p + new_int) < limit:  # anti-windup: integrate only while not saturated
            self._integral = new_int
        u = max(-limit, min(limit, p + self._integral))
        return -u
