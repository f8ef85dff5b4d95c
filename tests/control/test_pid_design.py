"""The one-parameter PID design (eqs. 47–56) against hand computations from the printed formulas."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control.pid_design import (
    DesignError,
    DesignPlant,
    SeriesPid,
    design_series,
    parallel_to_series,
    reference_eq54,
    series_to_parallel,
    servo_error_rad,
    wc_from_servo_error,
)

REPORT = {"wc": 793.0, "kp": 1461.0, "ki": 2.1559e5, "kd": 1.8192}


def test_eq48_by_hand_at_793():
    s = design_series(793.0, 0.0026, 0.2, 2.0)
    r5 = math.sqrt(5.0)
    assert s.tau_z == pytest.approx(r5 / 793.0, rel=1e-12)
    assert s.tau_i == pytest.approx(2 * r5 / 793.0, rel=1e-12)
    assert s.tau_p == pytest.approx(1 / (793.0 * r5), rel=1e-12)
    assert s.kp == pytest.approx(0.0026 * 793.0 ** 2 / r5, rel=1e-12)   # 731.2 A/rad


def test_parallel_gains_from_limits_of_eq47():
    """Ki = lim_{s->0} s K(s); K(inf) = Kp + Kd/tau; residue at s = -1/tau is -Kd/tau^2 — all from eq. 47."""
    kp, tz, ti, tp = 731.2, 2.82e-3, 5.64e-3, 5.64e-4
    par = series_to_parallel(SeriesPid(kp, tz, ti, tp))
    ki = kp / ti                          # s K(s) at s = 0
    k_inf = kp * tz * ti / (ti * tp)      # s -> inf
    s0 = -1.0 / tp                        # residue: (s - s0) K(s) at s0 = kp (s0 tz+1)(s0 ti+1)/(s0 ti tp)
    res = kp * (s0 * tz + 1) * (s0 * ti + 1) / (s0 * ti * tp)
    kd = -res * tp * tp
    kp_par = k_inf - kd / tp
    assert par.ki == pytest.approx(ki, rel=1e-12)
    assert par.kd == pytest.approx(kd, rel=1e-10)
    assert par.kp == pytest.approx(kp_par, rel=1e-10)


def test_report_printed_gains_do_not_follow_from_793():
    par = series_to_parallel(design_series(793.0, 0.0026))
    # hand: kp = 731.2, K2 = 1.5 kp, K3 = kp/tau_i, tau = tau_p
    kp = 0.0026 * 793 ** 2 / math.sqrt(5)
    tz, tp = math.sqrt(5) / 793, 1 / (793 * math.sqrt(5))
    assert par.kp == pytest.approx(1.5 * kp - kp / (2 * tz) * tp, rel=1e-12)   # 1023.7, report 1461
    assert abs(par.kp - REPORT["kp"]) / REPORT["kp"] > 0.25
    assert abs(par.ki - REPORT["ki"]) / REPORT["ki"] > 0.35


def test_report_wc_793_is_eq52_with_m_eq_in_place_of_m():
    p = DesignPlant.table1()
    assert wc_from_servo_error(p, mass_kg=p.m_eq_a_s2_rad)["wc_rad_s"] == pytest.approx(REPORT["wc"], rel=2e-3)


def test_eq52_by_hand_at_the_end_of_the_region():
    """At t = t_m/2: r' = omega0, r'' = 0, r''' = -32 h_m / t_m^3 (h_m = omega0 t_m / 2)."""
    p = DesignPlant.table1()
    hm = 44 * 0.1 / 2
    jerk = -32 * hm / 0.1 ** 3
    wc_hand = (2.0 * abs(1.6 * 44 + 0.0441 * jerk) / (0.2 * 8.7e-4 * 0.0441)) ** (1 / 3)
    got = wc_from_servo_error(p)
    assert got["wc_rad_s"] == pytest.approx(wc_hand, rel=1e-9)   # 924.8 rad/s
    assert got["t_at_max_s"] == pytest.approx(0.05, abs=1e-9)


def test_report_printed_gains_follow_from_eq52_wc_and_a_5pct_larger_m_eq():
    wc = wc_from_servo_error(DesignPlant.table1(), e_rad=math.radians(0.05))["wc_rad_s"]
    par = series_to_parallel(design_series(wc, 0.0026))
    scale = [REPORT["kp"] / par.kp, REPORT["ki"] / par.ki, REPORT["kd"] / par.kd]
    # one common factor (= m_eq 0.00273 instead of 0.0026) explains all three within 0.3 %
    assert max(scale) / min(scale) < 1.003
    assert 1.04 < np.mean(scale) < 1.06


def test_servo_error_at_designed_wc_equals_e():
    p = DesignPlant.table1()
    wc = wc_from_servo_error(p)["wc_rad_s"]
    t = np.linspace(0.025, 0.05, 501)[1:]
    e = servo_error_rad(p, wc, t)
    assert np.max(np.abs(e)) == pytest.approx(8.7e-4, rel=1e-6)


def test_reference_eq54_is_smooth_and_reaches_omega0():
    tm, w0 = 0.1, 44.0
    eps = 1e-9
    for tk in (tm / 4, tm / 2):
        a = reference_eq54(np.array([tk - eps]), tm, w0)
        b = reference_eq54(np.array([tk + eps]), tm, w0)
        for k in range(3):   # r, r', r'' continuous
            assert a[k][0] == pytest.approx(b[k][0], abs=1e-3)
    t = np.linspace(0.0, 0.08, 8001)
    r, r1, r2, _ = reference_eq54(t, tm, w0)
    assert r1[-1] == pytest.approx(w0)
    assert np.allclose(np.gradient(r, t)[5:-5], r1[5:-5], atol=1e-3)
    assert np.allclose(np.gradient(r1, t)[5:-5], r2[5:-5], atol=1.0)


@settings(max_examples=60, deadline=None)
@given(wc=st.floats(10, 5e4), m_eq=st.floats(1e-4, 1e-1), alpha=st.floats(0.05, 0.5), beta=st.floats(1.1, 10))
def test_series_parallel_round_trip(wc, m_eq, alpha, beta):
    s = design_series(wc, m_eq, alpha, beta)
    par = series_to_parallel(s)
    w = np.logspace(-2, 2, 50) * wc
    assert np.allclose(par.response(w), s.response(w), rtol=1e-9)
    back = parallel_to_series(par)
    for a, b in ((back.kp, s.kp), (back.tau_z, s.tau_z), (back.tau_i, s.tau_i), (back.tau_p, s.tau_p)):
        assert a == pytest.approx(b, rel=1e-6)


def test_parallel_state_space_matches_response():
    par = series_to_parallel(design_series(800.0, 0.0026))
    A, B, C, D = par.state_space()
    for w in (1.0, 100.0, 800.0, 1e4):
        h = (C @ np.linalg.solve(1j * w * np.eye(2) - A, B) + D)[0, 0]
        assert h == pytest.approx(par.response(w), rel=1e-9)


@pytest.mark.parametrize("kw,field", [({"wc_rad_s": -1}, "wc_rad_s"), ({"alpha": 1.5}, "alpha"),
                                      ({"beta": 0.5}, "beta"), ({"m_eq_a_s2_rad": 0}, "m_eq_a_s2_rad")])
def test_bad_design_input_names_the_field(kw, field):
    args = {"wc_rad_s": 800.0, "m_eq_a_s2_rad": 0.0026, "alpha": 0.2, "beta": 2.0, **kw}
    with pytest.raises(DesignError, match=field):
        design_series(**args)


def test_plant_from_model_params_matches_table1():
    p = DesignPlant.from_params()
    t = DesignPlant.table1()
    assert p.m_kg == pytest.approx(t.m_kg, rel=2e-3)   # 0.0183/2 + 0.07/2
    assert p.torque_per_amp_nm_a == pytest.approx(0.0205 * 18 * 0.75)
    assert p.d_backemf == pytest.approx((0.0205 * 18 * 0.75) ** 2 / 1.39)
    assert p.w_n_rad_s == pytest.approx(6.28, rel=0.01)   # model's upside-down pendulum
