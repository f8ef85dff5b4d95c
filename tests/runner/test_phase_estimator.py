"""The phase estimator's outlier gate (pure law + filter on synthetic measurements) and the PI lock's integral."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.runner.phase import PhaseEstimator, PhaseLock, PhaseLockGains, innovation_gate

TICK_NS = 8_300_000  # ~120 telemetry ticks a second


def _measurements(n, rng, outlier_deg=0.63, outlier_rate=0.02, noise_deg=0.005, true_deg=7.0):
    """True phase constant; raw = truth + noise, and a share of samples one loop period off (speed × 250 µs:
    0.63° at 7 Hz) — a query that fell within a few µs of the drive's sample instant."""
    raw = true_deg + rng.normal(0.0, noise_deg, n)
    hit = rng.random(n) < outlier_rate
    raw[hit] += rng.choice([-outlier_deg, outlier_deg], hit.sum())
    return raw, hit


def _run(est, raw):
    return np.array([est.update(k * TICK_NS, x, 0.0) for k, x in enumerate(raw)])


def test_gate_keeps_one_period_outliers_out_of_the_estimate():
    rng = np.random.default_rng(3)
    raw, hit = _measurements(3000, rng)
    gated = _run(PhaseEstimator(), raw)[200:]
    plain = _run(PhaseEstimator(gate_sigmas=None), raw)[200:]
    # each outlier moves the ungated estimate by alpha × 0.63 = 0.019°
    assert np.abs(plain - 7.0).max() > 0.015
    assert np.abs(gated - 7.0).max() < 0.006


def test_gate_counts_what_it_rejected():
    rng = np.random.default_rng(4)
    raw, hit = _measurements(3000, rng)
    est = PhaseEstimator()
    _run(est, raw)
    # after the first few hundred samples (σ starts wide) every outlier is left out, and hardly anything else
    assert 0.8 * hit.sum() <= est.n_rejected <= hit.sum() + 15
    assert est.sigma_deg < 0.02


def test_a_real_jump_gets_through_after_max_rejects():
    """A jam or a fault moves the phase for good: after ``max_rejects`` rejections the filter takes it."""
    est = PhaseEstimator(max_rejects=3)
    rng = np.random.default_rng(5)
    raw = 7.0 + rng.normal(0, 0.005, 1500)
    raw[1000:] += 1.0
    out = _run(est, raw)
    assert out[1002] == pytest.approx(out[999], abs=0.002)  # the first samples of the jump are held off
    # then it follows with the filter's own time constant (1/alpha ≈ 33 samples): e^{-400/33} of 1° is left
    assert out[1400] == pytest.approx(8.0, abs=0.01)


def test_gate_opens_for_noisy_measurements():
    """Before the drives' sample phases are known the raw phase scatters by ±0.3° (7 Hz): the gate, sized by
    the innovations' RMS, must not throw those away (the filter would run blind)."""
    rng = np.random.default_rng(6)
    raw = 7.0 + rng.uniform(-0.3, 0.3, 2000)
    est = PhaseEstimator()
    out = _run(est, raw)
    assert est.n_rejected < 0.01 * len(raw)
    assert np.abs(out[500:] - 7.0).max() < 0.08


def test_innovation_gate_by_hand():
    # var = 0.01² -> gate = max(0.03, 4·0.01) = 0.04
    ok, var, rej = innovation_gate(0.039, 1e-4, 0, 4.0, 0.03, 3, 0.1)
    assert ok and rej == 0 and var == pytest.approx(1e-4 + 0.1 * (0.039**2 - 1e-4))
    ok, var, rej = innovation_gate(0.5, 1e-4, 0, 4.0, 0.03, 3, 0.1)
    assert not ok and rej == 1 and var == pytest.approx(1e-4 + 0.1 * (0.04**2 - 1e-4))  # clipped to the gate
    ok, _, rej = innovation_gate(0.5, 1e-4, 3, 4.0, 0.03, 3, 0.1)
    assert ok and rej == 0  # the fourth in a row is taken
    ok, _, _ = innovation_gate(0.029, 0.0, 0, 4.0, 0.03, 3, 0.1)
    assert ok  # the floor of the gate


@settings(max_examples=50, deadline=None)
@given(rs=st.lists(st.floats(-5, 5, allow_nan=False), min_size=1, max_size=200), max_rejects=st.integers(0, 5))
def test_never_more_than_max_rejects_in_a_row(rs, max_rejects):
    var, rej, run, longest = 1e-6, 0, 0, 0
    for r in rs:
        ok, var, rej = innovation_gate(r, var, rej, 4.0, 0.03, max_rejects, 0.02)
        run = 0 if ok else run + 1
        longest = max(longest, run)
        assert var >= 0 and math.isfinite(var)
    assert longest <= max_rejects


def test_estimator_rejects_bad_options():
    with pytest.raises(ValueError, match="gate_sigmas"):
        PhaseEstimator(gate_sigmas=0)
    with pytest.raises(ValueError, match="sigma_memory"):
        PhaseEstimator(sigma_memory=0)
    with pytest.raises(ValueError, match="max_rejects"):
        PhaseEstimator(max_rejects=-1)


def _skew_run(ki, seconds=10.0, dt=0.0083):
    """Toy loop: crank 2 runs its commanded speed 20 ppm fast (two crystals); the lock sees the phase exactly."""
    cpr, v = 36000, 252000.0  # 7 Hz
    lock = PhaseLock(cpr, PhaseLockGains(ki_per_s2=ki))
    phase, errs = 7.0, []
    for k in range(int(seconds / dt)):
        err = 7.0 - phase
        trim = lock.trim_counts_s(err, k * dt * 1e9, v)
        phase += (v - (v + trim) * (1 + 20e-6)) * dt * 360.0 / cpr
        errs.append(err)
    return np.array(errs)


def test_p_alone_leaves_the_skew_standing_and_the_integral_removes_it():
    """20 ppm at 7 Hz = 5.04 counts/s; P alone leaves 5.04·tau = 0.756 counts = 0.0076° (by hand); the
    integral then removes it like e^{−ki·tau·t} (the PI zero, 0.15 rad/s: a 6.7 s time constant)."""
    g = PhaseLockGains()
    standing = 252000 * 20e-6 * g.tau_s * 360 / 36000
    p_only = _skew_run(0.0)
    assert np.abs(p_only[-100:]).mean() == pytest.approx(standing, rel=0.05)
    pi = _skew_run(g.ki_per_s2, seconds=20.0)
    for t in (3.0, 10.0, 15.0):
        assert abs(pi[int(t / 0.0083)]) == pytest.approx(standing * math.exp(-g.ki_per_s2 * g.tau_s * t), rel=0.1)
