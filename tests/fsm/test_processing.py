"""Filtering, the report's sectioning, crank-angle-locked cycle averaging and harmonic fits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from drivers.fsm.processing import (
    ProcessingError,
    bandpass,
    cycle_average,
    harmonic_fit,
    interpolate_angle,
    lowpass,
    section_average,
)

FS = 1000.0


def wave(phi, mean=1.5, a1=2.0, p1=0.4, a2=0.7, p2=-1.1):
    """The test waveform as a function of crank phase: mean + a1 sin(φ + p1) + a2 sin(2φ + p2)."""
    return mean + a1 * np.sin(phi + p1) + a2 * np.sin(2 * phi + p2)


def test_harmonic_fit_recovers_known_coefficients():
    phi = (np.arange(72) + 0.5) * 2 * np.pi / 72
    h = harmonic_fit(wave(phi), n_harmonics=3)
    assert h.mean == pytest.approx(1.5)
    np.testing.assert_allclose(h.amplitude, [2.0, 0.7, 0.0], atol=1e-12)
    np.testing.assert_allclose(h.phase_rad[:2], [0.4, -1.1], atol=1e-12)
    np.testing.assert_allclose(h.evaluate(phi), wave(phi), atol=1e-12)


def test_section_average_report_procedure():
    # f = 2 Hz: whole cycles per 1 s section, so sections line up; 25 s -> 25 sections, 23 kept.
    f = 2.0
    t = np.arange(int(25 * FS)) / FS
    rng = np.random.default_rng(2)
    x = wave(2 * np.pi * f * t) + rng.normal(0, 0.3, t.size)
    sa = section_average(x, FS)
    assert (sa.n_sections, sa.n_dropped) == (23, 2)
    h = harmonic_fit(sa.mean, phase_rad=2 * np.pi * f * sa.t_s, n_harmonics=2)
    # noise on the mean: 0.3/sqrt(23) per sample; fitted coefficients much tighter
    assert h.mean == pytest.approx(1.5, abs=0.01)
    np.testing.assert_allclose(h.amplitude, [2.0, 0.7], atol=0.01)
    np.testing.assert_allclose(h.phase_rad, [0.4, -1.1], atol=0.02)
    assert np.median(sa.std) == pytest.approx(0.3, rel=0.1)  # section-to-section spread = the noise


def test_section_average_of_a_multichannel_array_and_errors():
    x = np.zeros((6, 3500))
    x[2] = 1.0
    sa = section_average(x, FS)
    assert sa.mean.shape == (6, 1000) and sa.sections.shape == (1, 6, 1000)
    assert np.all(sa.mean[2] == 1.0)
    with pytest.raises(ProcessingError, match="need at least 3 s"):
        section_average(np.zeros(2999), FS)


def test_bandpass_passes_the_band_and_removes_the_mean():
    f = 2.0
    t = np.arange(int(25 * FS)) / FS
    x = wave(2 * np.pi * f * t)
    y = bandpass(x, FS, f)
    mid = slice(int(5 * FS), int(20 * FS))  # away from the edges (the report drops the first/last sections)
    np.testing.assert_allclose(y[mid], x[mid] - 1.5, atol=0.01)
    # a component at 20f (above 8f) is suppressed
    hf = bandpass(np.sin(2 * np.pi * 20 * f * t), FS, f)
    assert np.max(np.abs(hf[mid])) < 0.05


def test_lowpass_keeps_the_mean():
    f = 2.0
    t = np.arange(int(10 * FS)) / FS
    x = wave(2 * np.pi * f * t)
    y = lowpass(x + 0.5 * np.sin(2 * np.pi * 30 * f * t), FS, f)  # 60 Hz ripple, cut-off 16 Hz
    mid = slice(int(2 * FS), int(8 * FS))
    np.testing.assert_allclose(y[mid], x[mid], atol=0.01)
    assert y[mid].mean() == pytest.approx(1.5, abs=0.01)


def test_filter_validates_frequency_against_rate():
    with pytest.raises(ProcessingError, match=r"8·f = 800 Hz must be below the Nyquist frequency 500 Hz.*f < 62.5 Hz"):
        bandpass(np.zeros(1000), FS, 100.0)
    with pytest.raises(ProcessingError, match="f_hz"):
        lowpass(np.zeros(1000), FS, 0.0)


def drifting_angle(t, f0=2.0):
    """Crank angle with a slow speed drift (±4 % at 0.07 Hz) plus an off-nominal mean speed (f0·1.031)."""
    return 2 * np.pi * (1.031 * f0 * t + 0.04 * f0 / (2 * np.pi * 0.07) * (1 - np.cos(2 * np.pi * 0.07 * t)))


def test_cycle_average_recovers_waveform_under_phase_drift_where_sections_smear():
    t = np.arange(int(25 * FS)) / FS
    theta = drifting_angle(t)
    rng = np.random.default_rng(7)
    x = wave(theta) + rng.normal(0, 0.2, t.size)
    ca = cycle_average(x, theta, n_bins=72)
    # 72 bins: averaging over a bin of width 5° attenuates harmonic k by sinc(k·2.5°) ≥ 0.9987 (k ≤ 2)
    truth = wave(ca.phase_rad)
    err_cycle = np.max(np.abs(ca.mean - truth))
    assert err_cycle < 0.05
    assert ca.n_cycles == int(np.floor(theta[-1] / (2 * np.pi))) - 0  # every whole revolution from angle 0
    h = harmonic_fit(ca.mean, ca.phase_rad, n_harmonics=2)
    np.testing.assert_allclose(h.amplitude, [2.0, 0.7], atol=0.01)
    # The report's method on the same data: 1 s sections start at different crank phases and smear out.
    sa = section_average(x, FS)
    hs = harmonic_fit(sa.mean, phase_rad=2 * np.pi * 2.0 * sa.t_s, n_harmonics=2)
    assert abs(hs.amplitude[0] - 2.0) > 0.5  # the fundamental is more than 25 % low
    # per-sample error of the section mean against the waveform at the section's nominal phase
    err_section = np.max(np.abs(sa.mean - wave(2 * np.pi * 2.0 * sa.t_s)))
    assert err_section > 20 * err_cycle


def test_cycle_average_confidence_intervals():
    t = np.arange(int(20 * FS)) / FS
    theta = 2 * np.pi * 1.37 * t + 0.3  # non-integer cycles per second and per record
    rng = np.random.default_rng(11)
    sigma = 0.5
    x = wave(theta) + rng.normal(0, sigma, t.size)
    ca = cycle_average(x, theta, n_bins=36, confidence=0.95)
    # whole revolutions inside [0.3, 2π·27.4 + 0.3]: k = 1 .. 26 -> 26 cycles (k = 0 starts before the data)
    assert ca.n_cycles == 26
    # an independent computation of the interval from the per-cycle bin means
    per = ca.per_cycle
    half = stats.t.ppf(0.975, per.shape[0] - 1) * per.std(axis=0, ddof=1) / np.sqrt(per.shape[0])
    np.testing.assert_allclose(ca.ci_half, half, rtol=1e-9)
    # coverage: the true bin-averaged waveform lies within the interval in most bins
    fine = np.linspace(0, 2 * np.pi, 36 * 200, endpoint=False)
    truth = wave(fine).reshape(36, 200).mean(axis=1)
    inside = np.mean((truth >= ca.ci_low) & (truth <= ca.ci_high))
    assert inside >= 0.85


def test_cycle_average_multichannel_and_errors():
    t = np.arange(int(5 * FS)) / FS
    theta = 2 * np.pi * 2 * t
    x = np.stack([wave(theta), -wave(theta)])
    ca = cycle_average(x, theta, n_bins=24)
    assert ca.mean.shape == (2, 24) and ca.per_cycle.shape == (ca.n_cycles, 2, 24)
    np.testing.assert_allclose(ca.mean[0], -ca.mean[1])
    with pytest.raises(ProcessingError, match="no complete revolution"):
        cycle_average(np.zeros(100), np.linspace(0.1, 3.0, 100))
    with pytest.raises(ProcessingError, match="must increase"):
        cycle_average(np.zeros(100), np.linspace(30, 0, 100))


def test_interpolate_angle_linear_nan_outside_and_precise_for_large_times():
    t0 = 9_876_543_210_123_456  # ~114 days of host monotonic ns: float64 alone would lose ns here
    t_enc = t0 + np.array([0, 1_000_000, 2_000_000, 4_000_000], dtype=np.int64)
    ang = np.array([0.0, 1.0, 3.0, 4.0])
    t_daq = t0 + np.array([-1, 500_000, 1_500_000, 3_000_000, 4_000_000, 4_000_001], dtype=np.int64)
    out = interpolate_angle(t_enc, ang, t_daq)
    assert np.isnan(out[0]) and np.isnan(out[-1])
    np.testing.assert_allclose(out[1:-1], [0.5, 2.0, 3.5, 4.0], atol=1e-12)
    with pytest.raises(ProcessingError, match="strictly increasing"):
        interpolate_angle(np.array([0, 0, 1]), np.zeros(3), np.array([0]))
