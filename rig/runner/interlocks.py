"""Interlocks: small checks run every tick; the first that trips ends the run with its reason.

In the spirit of Bluesky's suspenders, but they never resume on their own: a tripped interlock stops the
motors (ST, then MO=0) and the run ends with one line saying why.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.elmo import codes
from rig.config import SafetyConfig


@dataclass(slots=True)
class DriveReading:
    name: str
    px_counts: int
    vx_counts_s: float
    iq_a: float
    mf: int | None = None  # read every few ticks
    mo: int | None = None


class Interlock:
    """``check`` returns None, or the reason to stop."""

    name = "interlock"

    def check(self, t_ns: int, drives: list[DriveReading], phase_error_deg: float | None,
              phase_checked: bool) -> str | None:
        raise NotImplementedError


class DriveFault(Interlock):
    """A latched motor failure (MF != 0) or a motor that turned itself off."""

    name = "drive fault"

    def check(self, t_ns, drives, phase_error_deg, phase_checked):
        for d in drives:
            if d.mf:
                return f"drive fault on {d.name}: {codes.decode_mf(d.mf)}"
            if d.mo == 0:
                return f"drive fault on {d.name}: the motor turned off by itself (MO=0)"
        return None


class OverCurrent(Interlock):
    """|IQ| above the continuous limit for longer than the peak duration, or above the peak limit."""

    name = "over-current"

    def __init__(self, safety: SafetyConfig) -> None:
        self.cont = safety.continuous_current_a
        self.peak = safety.peak_current_a
        self.peak_ns = int(safety.peak_duration_s * 1e9)
        self._since: dict[str, int] = {}

    def check(self, t_ns, drives, phase_error_deg, phase_checked):
        for d in drives:
            i = abs(d.iq_a)
            if i > self.peak:
                return f"over-current on {d.name}: |IQ| = {i:.2f} A above the peak limit {self.peak:g} A"
            if i > self.cont:
                t0 = self._since.setdefault(d.name, t_ns)
                if t_ns - t0 > self.peak_ns:
                    return (f"over-current on {d.name}: |IQ| = {i:.2f} A above the continuous limit "
                            f"{self.cont:g} A for more than {self.peak_ns * 1e-9:g} s")
            else:
                self._since.pop(d.name, None)
        return None


class PhaseErrorLimit(Interlock):
    """The measured phase off its target by more than the limit (only once a step has settled)."""

    name = "phase error"

    def __init__(self, safety: SafetyConfig) -> None:
        self.limit = safety.max_phase_error_deg

    def check(self, t_ns, drives, phase_error_deg, phase_checked):
        if phase_checked and phase_error_deg is not None and abs(phase_error_deg) > self.limit:
            return (f"limit: phase error {phase_error_deg:+.2f}° beyond safety.max_phase_error_deg = "
                    f"{self.limit:g}°")
        return None


def default_interlocks(safety: SafetyConfig) -> list[Interlock]:
    return [DriveFault(), OverCurrent(safety), PhaseErrorLimit(safety)]
