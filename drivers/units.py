"""The one place for unit conversions between drive units and SI / degrees.

Drive positions are encoder counts, speeds counts/s, accelerations counts/s². The report's rig uses
36000 counts per crank revolution (500 CPT x 4 quadrature x 18 gearbox), i.e. 100 counts = 1°.
Every function takes ``counts_per_rev`` so another rig (another gearbox, encoder) only changes config.
"""

from __future__ import annotations

import math

DEFAULT_COUNTS_PER_REV = 36000
TWO_PI = 2.0 * math.pi


def counts_per_rev_from_parts(encoder_cpt: int, quadrature: int = 4, gear_ratio: float = 18.0) -> float:
    """Counts per output (crank) revolution for an encoder before the gearbox."""
    return encoder_cpt * quadrature * gear_ratio


def counts_to_deg(counts: float, counts_per_rev: float = DEFAULT_COUNTS_PER_REV):
    """Encoder counts (or counts/s, counts/s²) to degrees (or °/s, °/s²) at the crank."""
    return counts * (360.0 / counts_per_rev)


def deg_to_counts(deg: float, counts_per_rev: float = DEFAULT_COUNTS_PER_REV):
    """Degrees at the crank to encoder counts (not rounded)."""
    return deg * (counts_per_rev / 360.0)


def counts_to_rad(counts: float, counts_per_rev: float = DEFAULT_COUNTS_PER_REV):
    """Encoder counts (or counts/s, counts/s²) to radians (rad/s, rad/s²) at the crank."""
    return counts * (TWO_PI / counts_per_rev)


def rad_to_counts(rad: float, counts_per_rev: float = DEFAULT_COUNTS_PER_REV):
    """Radians at the crank to encoder counts (not rounded)."""
    return rad * (counts_per_rev / TWO_PI)


def hz_to_counts_per_s(f_hz: float, counts_per_rev: float = DEFAULT_COUNTS_PER_REV) -> float:
    """Crank revolutions per second to counts/s (4 Hz -> 144000, 7 Hz -> 252000 with the default)."""
    return f_hz * counts_per_rev


def counts_per_s_to_hz(speed_counts_s: float, counts_per_rev: float = DEFAULT_COUNTS_PER_REV) -> float:
    """Counts/s to crank revolutions per second."""
    return speed_counts_s / counts_per_rev


def rpm_to_counts_per_s(rpm: float, counts_per_motor_rev: float) -> float:
    """Motor rpm to counts/s, for tuning steps given in rpm (App. 7.1 uses 250 rpm)."""
    return rpm / 60.0 * counts_per_motor_rev


def us_to_ns(us: float) -> int:
    return int(round(us * 1000.0))


def ns_to_s(ns: int) -> float:
    return ns * 1e-9


def s_to_ns(s: float) -> int:
    return int(round(s * 1e9))
