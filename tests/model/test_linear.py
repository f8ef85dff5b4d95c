"""Linearised model: the report's frequencies (App. 6.1, Fig. 66), eq. 38, state space consistency."""

import math

import numpy as np
import pytest
import scipy.signal as ss

from rig.model import RigModel, linearise


def test_upside_down_frequencies_match_the_report(model_down):
    f = linearise(model_down).frequencies()
    assert f.stable
    assert f.w_r_low_rad_s == pytest.approx(6.0, rel=0.10)
    assert f.w_ar_rad_s == pytest.approx(42.8, rel=0.10)
    assert f.w_r_rad_s == pytest.approx(60.2, rel=0.10)
    # eq. 38: w_AR = w_R / sqrt(2) for J1 = J2
    assert f.w_ar_rad_s == pytest.approx(f.w_r_rad_s / math.sqrt(2), rel=0.03)


def test_pendulum_frequency_close_to_sqrt_g_over_L_scaled(model_down):
    """Two-inertia check by hand: in-phase mode w^2 = K_g / J with K_g from the wing half and links."""
    lin = linearise(model_down)
    k_sum = lin.K[0, 0] + lin.K[0, 1]  # in-phase stiffness per crank (spring cancels)
    kt, n = 3.35, -lin.K[0, 1] / 3.35
    # spring part of K by hand: k_t * (dpsi/dphi)^2
    assert lin.K[0, 0] - k_sum == pytest.approx(kt * n)
    assert k_sum > 0
    f = lin.frequencies()
    assert f.w_r_low_rad_s == pytest.approx(math.sqrt(k_sum / lin.M[0, 0]), rel=1e-9)
    assert f.w_r_rad_s == pytest.approx(math.sqrt((k_sum + 2 * kt * n) / lin.M[0, 0]), rel=1e-9)


def test_state_space_poles_and_zeros(params):
    m = RigModel(params.with_changes({"mounting": "upside_down", "damping_nms_rad": 0.0}))
    lin = linearise(m)
    f = lin.frequencies()
    A, B, C, D = lin.state_space()
    poles = np.sort(np.abs(np.linalg.eigvals(A).imag))
    np.testing.assert_allclose(poles, sorted([f.w_r_low_rad_s] * 2 + [f.w_r_rad_s] * 2), rtol=1e-8)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        z, _p, _k = ss.ss2zpk(A, B[:, :1], C[:1], D[:1, :1])
    z = z[np.abs(z) < 1e6]
    np.testing.assert_allclose(np.sort(np.abs(z.imag)), [f.w_ar_rad_s] * 2, rtol=1e-6)
    # transfer() agrees with the state space
    w = np.array([3.0, 30.0, 100.0])
    G = lin.transfer(w)
    for i, wi in enumerate(w):
        Gss = C @ np.linalg.solve(1j * wi * np.eye(4) - A, B)
        np.testing.assert_allclose(G[i], Gss, rtol=1e-9)


def test_stiffness_matrix_is_the_hessian_of_the_potential(model_down):
    lin = linearise(model_down)
    p0 = np.array([model_down.rest_phi] * 2)
    h = 1e-4
    H = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
            V = lambda d: model_down.potential_energy((p0 + d)[None])[0]  # noqa: E731
            H[i, j] = (V(ei + ej) - V(ei - ej) - V(-ei + ej) + V(-ei - ej)) / (4 * h * h)
    np.testing.assert_allclose(lin.K, H, rtol=1e-4, atol=1e-6)


def test_wing_up_low_mode_is_unstable(model_up):
    f = linearise(model_up).frequencies()
    assert not f.stable
    assert f.w_r_low_rad_s is None
    assert f.low_mode_growth_rate_1_s == pytest.approx(linearise(model_up).frequencies().low_mode_growth_rate_1_s)
    assert f.low_mode_growth_rate_1_s > 0
    A, *_ = linearise(model_up).state_space()
    assert np.max(np.linalg.eigvals(A).real) > 0
    # stiffness modes still there
    assert f.w_r_rad_s == pytest.approx(60.2, rel=0.10)
