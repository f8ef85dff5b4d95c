"""The phase between the two cranks, measured from drive-time-stamped positions, and the lock controller.

Convention: crank 2 lags crank 1 by ``phs``; measured phase = angle1 − angle2 at the same instant,
in degrees, wrapped to (−180, 180]. Each drive's position sample is placed on the host time base through
its TM clock map; crank 2's position is carried to crank 1's sample instant with its measured speed.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.units import counts_to_deg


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


@dataclass
class PhaseLockGains:
    """Speed trim of crank 2 = (err/tau + ki·∫err) in counts/s, err in counts; clamped to a fraction of JV."""

    tau_s: float = 0.08
    ki_per_s2: float = 2.0
    max_trim_fraction: float = 0.05


class PhaseLock:
    """PI trim of crank 2's jog speed that holds the target phase.

    Positive error (phase smaller than the target) means crank 2 is ahead: slow it down.
    """

    def __init__(self, counts_per_rev: float, gains: PhaseLockGains | None = None) -> None:
        self.cpr = counts_per_rev
        self.g = gains or PhaseLockGains()
        self._integral = 0.0
        self._last_t: float | None = None

    def reset(self) -> None:
        self._integral = 0.0
        self._last_t = None

    def trim_counts_s(self, error_deg: float, t_ns: float, jog_counts_s: float) -> float:
        err_counts = error_deg * self.cpr / 360.0
        dt = 0.0 if self._last_t is None else max(0.0, (t_ns - self._last_t) * 1e-9)
        self._last_t = t_ns
        limit = abs(jog_counts_s) * self.g.max_trim_fraction + 50.0
        p = err_counts / self.g.tau_s
        new_int = self._integral + self.g.ki_per_s2 * err_counts * dt
        u = p + new_int
        if abs(u) < limit:  # anti-windup: integrate only while not saturated
            self._integral = new_int
        u = max(-limit, min(limit, p + self._integral))
        return -u
