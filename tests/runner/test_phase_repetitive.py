"""The repetitive (crank-angle-locked) trim: its learning law on synthetic errors, its speed command."""

from __future__ import annotations

import cmath
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.config import ConfigError, parse_campaign
from rig.runner.phase import (RepetitiveGains, RepetitiveTrim, harmonic_gains, learn_profile, profile_deg)

CPR = 36000


def _simulate(true_coeffs, n, gain, noise_deg=0.0, plant=None, seed=1, dtheta=0.37):
    """Closed loop: residual = disturbance(θ) + plant·C(θ), C learned from the residual at irregular θ."""
    rng = random.Random(seed)
    h = len(true_coeffs)
    plant = plant or [1.0] * h
    c = [0j] * h
    theta = 0.0
    for _ in range(n):
        theta = (theta + dtheta * (0.7 + 0.6 * rng.random())) % (2 * math.pi)
        applied = profile_deg([p * ck for p, ck in zip(plant, c)], theta)
        r = profile_deg(true_coeffs, theta) + applied + rng.gauss(0.0, noise_deg)
        c = learn_profile(c, theta, r, gain, [1.0] * h)
    return c


def test_profile_is_the_fourier_series_by_hand():
    # C(θ) = Re(c1 e^{jθ}) + Re(c2 e^{2jθ}); c1 = 0.1, c2 = 0.05j -> 0.1 cos θ − 0.05 sin 2θ
    c = [0.1 + 0j, 0.05j]
    for th in (0.0, 0.3, 1.0, 2.5, 4.0):
        assert profile_deg(c, th) == pytest.approx(0.1 * math.cos(th) - 0.05 * math.sin(2 * th), abs=1e-12)


def test_learned_profile_converges_to_minus_the_disturbance():
    true = [0.006 * cmath.exp(-2.7j), 0.003j, 0.015 * cmath.exp(1.45j), 0.025 * cmath.exp(1.6j),
            0.016 * cmath.exp(1.0j), 0.012 * cmath.exp(1.27j)]
    c = _simulate(true, 3000, 0.005, noise_deg=0.02)
    for ck, dk in zip(c, true):
        assert abs(ck + dk) < 0.15 * abs(dk) + 0.002


def test_converges_through_a_plant_that_attenuates_and_shifts():
    # the drives pass less of the higher harmonics, with phase errors well inside ±90°
    true = [0.01 + 0.01j, -0.02 + 0j, 0.0 + 0.015j]
    plant = [cmath.rect(0.9, 0.1), cmath.rect(0.6, -0.5), cmath.rect(0.4, 0.8)]
    c = _simulate(true, 6000, 0.01, plant=plant)
    for ck, dk, p in zip(c, true, plant):
        assert abs(p * ck + dk) < 0.05 * abs(dk)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), sigma=st.floats(0.01, 0.2))
def test_no_learning_from_aperiodic_noise(seed, sigma):
    # pure noise, not locked to θ: each harmonic wanders by |c| ≈ √(2·gain)·σ = 0.063·σ (RMS), nothing is learned
    c = _simulate([0j] * 6, 2000, 0.002, noise_deg=sigma, seed=seed)
    assert math.sqrt(sum(abs(x) ** 2 for x in c) / len(c)) < 0.12 * sigma
    assert max(abs(x) for x in c) < 0.3 * sigma


def test_harmonic_weights_follow_the_moving_average_and_drop_its_nulls():
    # SF = 50 ms is a 50-ms moving average: |H(f)| = |sinc(f·0.05)|, nulls at 20 and 40 Hz
    w = harmonic_gains(6, 7.0, 0.050)
    assert w[0] == pytest.approx(1 / (math.sin(math.pi * 0.35) / (math.pi * 0.35)))
    assert w[2:] == [0.0] * 4  # 21, 28, 35, 42 Hz: the smoothing passes < 30 % or flips sign
    assert harmonic_gains(6, 7.0, 0.0) == [1.0] * 6


def _trim_run(coeffs, f_hz=7.0, tick_s=0.009, n=400, jitter=0.0, seed=3):
    """Drive the trim at a steady crank speed: returns (times, phase contribution integrated as run, θ)."""
    rng = random.Random(seed)
    rt = RepetitiveTrim(CPR, 0.010, RepetitiveGains(harmonics=len(coeffs), max_trim_fraction=0.1))
    rt.reset(f_hz)
    rt.coeffs = list(coeffs)
    rt.n_learned = 1
    w = 2 * math.pi * f_hz
    t = 0.0
    trims = []  # (start of effect, trim deg/s)
    jog = f_hz * CPR
    for _ in range(n):
        # a sample of crank 1 half a tick before the JV is built
        ts = t - tick_s / 2
        rt._t_s, rt._theta_s = ts * 1e9, (w * ts) % (2 * math.pi)
        trims.append((t, rt.trim_counts_s(t * 1e9, jog) * 360.0 / CPR))
        t += tick_s * (1 + jitter * (rng.random() - 0.5))
    return trims, w, rt


@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_trim_realises_the_profile_with_its_lead(jitter):
    # a JV built at call i runs from call i+1 to call i+2: integrate that, shifted by SF/2, and compare with C
    coeffs = [0.01 + 0.005j, 0.0, 0.02j, 0.03 + 0j]
    trims, w, rt = _trim_run(coeffs, jitter=jitter)
    acc = 0.0
    errs = []
    for i in range(len(trims) - 2):
        t_end = trims[i + 2][0]  # the end of trim i's interval
        acc += -trims[i][1] * (trims[i + 2][0] - trims[i + 1][0])
        if i > 20:
            errs.append(acc - profile_deg(coeffs, w * (t_end + rt.sf_s / 2)))
    # phase contribution tracks C at the interval ends: exact on a steady tick; with a jittered tick, off by
    # at most what C changes in the jitter of one interval (no drift: the errors do not add up)
    amp = sum(abs(c) for c in coeffs)
    change_per_tick = sum(k * abs(c) for k, c in enumerate(coeffs, start=1)) * w * 0.009
    assert max(abs(e) for e in errs) < 0.01 * amp + jitter * change_per_tick
    assert abs(sum(errs) / len(errs)) < 0.01 * amp


def test_trim_sign_slows_crank_2_when_the_profile_rises():
    trims, w, rt = _trim_run([0.05 + 0j], n=50)
    # C = 0.05 cos θ: its derivative −0.05 sin θ; where C rises the phase must grow: crank 2 slower (trim < 0)
    ok = 0
    for t, tr in trims[10:]:
        th_mid = w * (t + 1.5 * rt._tick_s + rt.sf_s / 2)
        slope = -0.05 * math.sin(th_mid)
        if abs(slope) > 0.02:
            assert (tr < 0) == (slope > 0)
            ok += 1
    assert ok > 10


def test_frequency_change_clears_the_profile():
    rt = RepetitiveTrim(CPR, 0.01)
    for i in range(200):
        rt.observe(i * 9e6, i * 2270, 0.05 * math.cos(i * 2270 / CPR * 2 * math.pi * 3), 7.0)
    assert max(abs(c) for c in rt.coeffs) > 0.01
    rt.observe(201 * 9e6, 0, 0.0, 4.0, learn=False)
    assert rt.coeffs == [0j] * 6 and rt.n_learned == 0


def test_bad_gains_are_refused_with_the_field():
    with pytest.raises(ValueError, match="harmonics"):
        RepetitiveTrim(CPR, 0.01, RepetitiveGains(harmonics=0))
    with pytest.raises(ValueError, match="learn_gain"):
        RepetitiveTrim(CPR, 0.01, RepetitiveGains(learn_gain=0.9))


def test_campaign_option_validated():
    base = {"name": "x", "steps": [{"f_hz": 1.0, "phs_deg": 0.0, "dwell_s": 1.0}]}
    assert parse_campaign(base).phase_lock.repetitive is False
    c = parse_campaign({**base, "phase_lock": {"repetitive": True, "harmonics": 4}})
    assert c.phase_lock.repetitive and c.phase_lock.harmonics == 4
    for bad, field in (({"harmonics": 0}, "phase_lock.harmonics"), ({"learn_gain": 2}, "phase_lock.learn_gain"),
                       ({"repetitve": True}, "phase_lock.repetitve")):
        with pytest.raises(ConfigError, match=field):
            parse_campaign({**base, "phase_lock": bad})
