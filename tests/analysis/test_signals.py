"""The processing path's differentiator (``rig.analysis.signals.central_differences``): the three-point central
stencil, exact on quadratics, and its known loss of a harmonic's acceleration on the unfiltered telemetry grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis.signals import SignalError, SignalPath, central_differences


def test_the_stencil_is_the_three_point_central_difference():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((60, 2))
    dt = 0.01
    v, a = central_differences(x, dt)
    k = np.arange(1, 59)
    np.testing.assert_allclose(v[k], (x[k + 1] - x[k - 1]) / (2 * dt), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(a[k], (x[k + 1] - 2 * x[k] + x[k - 1]) / (dt * dt), rtol=1e-12, atol=1e-6)
    np.testing.assert_array_equal(v[[0, -1]], v[[1, -2]])
    np.testing.assert_array_equal(a[[0, -1]], a[[1, -2]])


def test_a_quadratic_is_differentiated_exactly_inside():
    t = np.linspace(0.0, 1.0, 101)
    x = 3 * t ** 2 - 2 * t + 0.5
    v, a = central_differences(x, t[1] - t[0])
    np.testing.assert_allclose(v[1:-1], 6 * t[1:-1] - 2, atol=1e-9)
    np.testing.assert_allclose(a, 6.0, atol=1e-6)


@pytest.mark.parametrize("f_hz", [3.5, 7.0, 14.0])
def test_harmonics_on_the_unfiltered_telemetry_grid_lose_the_known_fraction(f_hz):
    """169 Hz grid, no position filter (the cut-off lies above 0.8 x Nyquist): a harmonic keeps
    ``(sin(w dt/2) / (w dt/2))^2 ~ 1 - (w dt)^2 / 12`` of its acceleration (2.2 % lost at 14 Hz, the fourth
    harmonic of 3.5 Hz) and ``sin(w dt) / (w dt)`` of its velocity."""
    fs = 169.4
    path = SignalPath.for_bandwidth(fs, 30.0)
    assert path.cutoff_hz is None and path.edge >= 1
    t = np.arange(600) / fs
    w = 2 * math.pi * f_hz
    wdt = w / fs
    _, v, a = path.derivatives(np.sin(w * t))
    inner = slice(path.edge, -path.edge)
    gain_a = (math.sin(wdt / 2) / (wdt / 2)) ** 2
    gain_v = math.sin(wdt) / wdt
    assert gain_a == pytest.approx(1 - wdt ** 2 / 12, abs=wdt ** 4 / 300)
    np.testing.assert_allclose(a[inner], -gain_a * w * w * np.sin(w * t[inner]), atol=1e-9 * w * w)
    np.testing.assert_allclose(v[inner], gain_v * w * np.cos(w * t[inner]), atol=1e-9 * w)
    if f_hz == 14.0:
        assert 1 - gain_a == pytest.approx(0.0225, abs=0.0005)


def test_short_inputs():
    v, a = central_differences(np.array([0.0, 1.0, 4.0, 9.0]), 1.0)
    np.testing.assert_allclose(a, [2.0, 2.0, 2.0, 2.0])
    np.testing.assert_allclose(v, [2.0, 2.0, 4.0, 4.0])
    with pytest.raises(SignalError):
        central_differences(np.array([0.0, 1.0]), 1.0)
