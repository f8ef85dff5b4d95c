"""The processing path's differentiator (``rig.analysis.signals.differentiate``): the five-point central stencil,
exact on polynomials up to degree 4 to the ends, and the acceleration's harmonics kept on the unfiltered
telemetry grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis.signals import STENCIL, SignalError, SignalPath, differentiate


def test_the_stencil_is_the_five_point_central_difference():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((60, 2))
    dt = 0.01
    v, a = differentiate(x, dt)
    k = np.arange(2, 58)
    v5 = (x[k - 2] - 8 * x[k - 1] + 8 * x[k + 1] - x[k + 2]) / (12 * dt)
    a5 = (-x[k - 2] + 16 * x[k - 1] - 30 * x[k] + 16 * x[k + 1] - x[k + 2]) / (12 * dt * dt)
    np.testing.assert_allclose(v[k], v5, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(a[k], a5, rtol=1e-10, atol=1e-6)


def test_a_quartic_is_differentiated_exactly_up_to_the_ends():
    t = np.linspace(0.0, 1.0, 101)
    x = 3 * t ** 4 - 2 * t ** 3 + t - 0.5
    v, a = differentiate(x, t[1] - t[0])
    np.testing.assert_allclose(v, 12 * t ** 3 - 6 * t ** 2 + 1, atol=1e-9)
    np.testing.assert_allclose(a, 36 * t ** 2 - 12 * t, atol=1e-6)


@pytest.mark.parametrize("f_hz", [3.5, 7.0, 14.0])
def test_harmonics_on_the_unfiltered_telemetry_grid_keep_their_acceleration(f_hz):
    """169 Hz grid, no position filter (the cut-off lies above 0.8 x Nyquist): the fourth harmonic of 3.5 Hz
    keeps its acceleration within 0.1 % (the three-point second difference loses 2.2 % there)."""
    fs = 169.4
    path = SignalPath.for_bandwidth(fs, 30.0)
    assert path.cutoff_hz is None and path.edge >= STENCIL // 2
    t = np.arange(600) / fs
    w = 2 * math.pi * f_hz
    _, v, a = path.derivatives(np.sin(w * t))
    inner = slice(path.edge, -path.edge)
    assert np.max(np.abs(a[inner] + w * w * np.sin(w * t[inner]))) <= 1e-3 * w * w
    assert np.max(np.abs(v[inner] - w * np.cos(w * t[inner]))) <= 3e-3 * w


def test_short_inputs():
    v, a = differentiate(np.array([0.0, 1.0, 4.0, 9.0]), 1.0)
    np.testing.assert_allclose(a, [2.0, 2.0, 2.0, 2.0])
    np.testing.assert_allclose(v[1:-1], [2.0, 4.0])
    with pytest.raises(SignalError):
        differentiate(np.array([0.0, 1.0]), 1.0)
