"""Kinematics against the report's numbers, finite differences and loop closure."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.model import Geometry, fourbar_state, phase_sweep, wing_centre_m, wing_kinematics
from rig.model.kinematics import loop_closure_residual_m

angles = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)


@pytest.fixture(scope="module")
def geom(params):
    return Geometry.from_params(params)


def test_flap_range_and_pin_difference_at_7_deg(geom):
    s = phase_sweep(geom, math.radians(7.0))
    # report §3.2 / App. 1.2: flap between +0.6 and -0.65 rad; App. 1.3.2: pins at most 4.73 deg apart
    assert s["flap_max_rad"] == pytest.approx(0.6, rel=0.05)
    assert s["flap_min_rad"] == pytest.approx(-0.65, rel=0.05)
    assert math.degrees(s["pin_diff_max_rad"]) == pytest.approx(4.73, rel=0.05)


def test_rocker_swing_and_transmission_match_design(geom):
    s = phase_sweep(geom, 0.0)
    assert s["rocker_swing_rad"] == pytest.approx(1.25, rel=0.02)
    assert s["max_transmission"] == pytest.approx(0.68, rel=0.03)
    # at phs = 0 the pins never differ
    assert s["pin_diff_max_rad"] < 1e-12


def test_pin_difference_grows_with_phase(geom):
    d = [phase_sweep(geom, math.radians(x))["pin_diff_max_rad"] for x in (2.0, 5.0, 10.0)]
    assert d[0] < d[1] < d[2]
    # small phase: the pin difference is ~ max transmission * phase
    assert d[0] == pytest.approx(0.676 * math.radians(2.0), rel=0.02)


@settings(max_examples=60, deadline=None)
@given(angles)
def test_loop_closure_residual_is_zero(geom, phi):
    assert float(loop_closure_residual_m(np.array([phi]), geom)[0]) < 1e-12
    st_ = fourbar_state(np.array([phi]), geom)
    # link lengths by hand
    assert math.hypot(st_.bx[0] - st_.ax[0], st_.by[0] - st_.ay[0]) == pytest.approx(geom.b, abs=1e-12)
    assert math.hypot(st_.bx[0] - geom.d, st_.by[0]) == pytest.approx(geom.c, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(angles)
def test_transfer_functions_against_finite_differences(geom, phi):
    h = 1e-5
    s0, sp, sm = (fourbar_state(np.array([x]), geom) for x in (phi, phi + h, phi - h))
    for f, df, ddf in (("psi", "dpsi", "ddpsi"), ("beta", "dbeta", "ddbeta")):
        fp, fm, f0 = getattr(sp, f)[0], getattr(sm, f)[0], getattr(s0, f)[0]
        dfp = math.remainder(fp - fm, 2 * math.pi) / (2 * h)
        assert getattr(s0, df)[0] == pytest.approx(dfp, abs=1e-7)
        d2 = (getattr(sp, df)[0] - getattr(sm, df)[0]) / (2 * h)
        assert getattr(s0, ddf)[0] == pytest.approx(d2, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(angles)
def test_body_jacobians_against_finite_differences(model_up, phi):
    h = 1e-6
    b0 = model_up.bodies(np.array([phi]))
    bp = model_up.bodies(np.array([phi + h]))
    bm = model_up.bodies(np.array([phi - h]))
    for name in b0:
        for pos, jac, hes in (("y", "jy", "hy"), ("z", "jz", "hz")):
            fd1 = (getattr(bp[name], pos)[0] - getattr(bm[name], pos)[0]) / (2 * h)
            fd2 = (getattr(bp[name], jac)[0] - getattr(bm[name], jac)[0]) / (2 * h)
            assert getattr(b0[name], jac)[0] == pytest.approx(fd1, abs=1e-8)
            assert getattr(b0[name], hes)[0] == pytest.approx(fd2, abs=1e-6)


def test_flap_rate_and_acceleration_against_finite_differences(geom):
    t = np.linspace(0.0, 0.5, 5001)
    w = 2 * math.pi * 3.0
    phi = np.stack([w * t + 0.3 * np.sin(5 * t), w * t - 0.12], axis=1)
    dphi = np.stack([w + 1.5 * np.cos(5 * t), np.full_like(t, w)], axis=1)
    ddphi = np.stack([-7.5 * np.sin(5 * t), np.zeros_like(t)], axis=1)
    wk = wing_kinematics(phi, geom, dphi, ddphi)
    dt = t[1] - t[0]
    fd_rate = np.gradient(wk.flap_rad, dt)
    fd_acc = np.gradient(wk.flap_rate_rad_s, dt)
    assert np.max(np.abs(fd_rate - wk.flap_rate_rad_s)[5:-5]) < 1e-3 * np.max(np.abs(wk.flap_rate_rad_s))
    assert np.max(np.abs(fd_acc - wk.flap_acc_rad_s2)[5:-5]) < 1e-3 * np.max(np.abs(wk.flap_acc_rad_s2))


def test_wing_centre_eq63_with_cos_in_z():
    th = np.array([0.0, 0.6, -0.65, math.pi / 2])
    c = wing_centre_m(th)
    assert c.shape == (4, 3)
    # wing vertical up at theta = 0: centre straight above the root (0, 0.025, 0.142)
    np.testing.assert_allclose(c[0], [0.0, 0.025, 0.342], atol=1e-15)
    # always 0.2 m from the root
    np.testing.assert_allclose(np.hypot(c[:, 1] - 0.025, c[:, 2] - 0.142), 0.2, atol=1e-15)
    # y as printed in the report: 0.2 sin(theta) + 0.025
    np.testing.assert_allclose(c[:, 1], 0.2 * np.sin(th) + 0.025, atol=1e-15)


def test_wing_half_com_matches_eq63_for_each_pin(model_up):
    """The wing-half COM the dynamics uses sits where eq. 63 puts the wing centre for that pin's flap."""
    phi = np.linspace(0, 2 * math.pi, 17)
    wk = wing_kinematics(np.stack([phi, phi], axis=1), model_up.geometry)
    b = model_up.bodies(phi)["wing"]
    c = wing_centre_m(wk.pin_flap_rad[:, 0])
    np.testing.assert_allclose(b.y, c[:, 1], atol=1e-12)
    np.testing.assert_allclose(b.z, c[:, 2], atol=1e-12)


def test_shape_errors_name_the_argument(geom):
    with pytest.raises(ValueError, match="phi must have shape"):
        wing_kinematics(np.zeros((3, 3)), geom)
