"""Cascade equivalent, drive units, margins and closed-loop poles."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control import drive_units as du
from rig.control.cascade import (
    CascadeGains,
    cascade_from_series,
    closed_loop_poles,
    from_drive_units,
    margins,
    to_drive_units,
)
from rig.control.design import design_pid
from rig.control.pid_design import SeriesPid, design_series, series_to_parallel


def test_drive_units_copy_agrees_with_the_simulator():
    from sim_backends.whistle import scaling as sc

    for name in ("KP2_A_PER_COUNT_S", "KI2_RAD_S", "KP3_PER_S", "FF1_A_PER_COUNT_S2", "REF_M_EQ_A_PER_COUNT_S2",
                 "REF_COUNTS_PER_REV", "REF_M_EQ_A_S2_PER_RAD"):
        assert getattr(du, name) == pytest.approx(getattr(sc, name), rel=1e-15), name


def test_report_gains_give_the_documented_loop_figures():
    c = from_drive_units(du.REPORT_GAINS)
    m_eq = 0.0026
    assert c.kvp / m_eq == pytest.approx(754.0, rel=2e-3)   # speed crossover 120 Hz (docs/drive_gain_units.md)
    assert c.wi == pytest.approx(177.0)
    assert c.kpp == pytest.approx(187.5)
    assert c.kff_a == pytest.approx(m_eq, rel=1e-12)        # FF[1]=10 <=> m_eq


@settings(max_examples=40, deadline=None)
@given(wc=st.floats(50, 5000), beta=st.floats(1.1, 10))
def test_cascade_equals_series_pid_without_filter(wc, beta):
    s = design_series(wc, 0.0026, 0.2, beta)
    c = cascade_from_series(s, 0.0026)
    s0 = SeriesPid(s.kp, s.tau_z, s.tau_i, 0.0)
    w = np.logspace(-1, 1, 40) * wc
    assert np.allclose(c.response(w), s0.response(w), rtol=1e-9)
    assert np.allclose(c.as_parallel().response(w), s0.response(w), rtol=1e-9)
    back = from_drive_units(to_drive_units(c))
    for a, b in ((back.kvp, c.kvp), (back.wi, c.wi), (back.kpp, c.kpp), (back.kff_a, c.kff_a)):
        assert a == pytest.approx(b, rel=1e-12)


def test_drive_units_by_hand():
    c = CascadeGains(kvp=2.0, wi=300.0, kpp=150.0, kff_a=0.0026)
    d = to_drive_units(c)
    assert d["KP2"] == pytest.approx(2.0 * 2 * math.pi / 36000 / 2.28e-6)
    assert d["KI2"] == pytest.approx(300 / 1.77)
    assert d["KP3"] == pytest.approx(150 / 0.375)
    assert d["FF1"] == pytest.approx(10.0)


def test_margins_of_known_loops():
    w = np.logspace(-2, 4, 20000)
    m = margins(w, 10.0 / (1j * w))                       # integrator: crossover 10, PM 90
    assert m["crossover_rad_s"] == pytest.approx(10.0, rel=1e-3)
    assert m["phase_margin_deg"] == pytest.approx(90.0, abs=0.1)
    s = 1j * w
    L = 8.0 / ((s + 1) ** 3)                              # phase -180 at w = sqrt(3): |L| = 8/8 = 1 -> GM 0 dB
    L2 = 4.0 / ((s + 1) ** 3)                             # GM = 20 log10(2) = 6.02 dB at sqrt(3)
    m2 = margins(w, L2)
    assert m2["gain_margin_db"] == pytest.approx(20 * math.log10(2), abs=0.02)
    assert m2["gain_margin_w_rad_s"] == pytest.approx(math.sqrt(3), rel=2e-3)
    wc = math.sqrt(4 ** (2 / 3) - 1)                      # |L2| = 1
    assert m2["crossover_rad_s"] == pytest.approx(wc, rel=1e-3)
    assert m2["phase_margin_deg"] == pytest.approx(180 - 3 * math.degrees(math.atan(wc)), abs=0.05)
    assert margins(w, L)["gain_margin_db"] == pytest.approx(0.0, abs=0.02)


def test_closed_loop_poles_of_a_double_integrator_by_hand():
    # plant 1/s^2 per axis (no coupling), PD-like PID with tiny Ki: char. eq. s^2 (tau s + 1) s + ... checked
    A = np.zeros((4, 4)); A[:2, 2:] = np.eye(2)
    B = np.zeros((4, 2)); B[2:] = np.eye(2)
    C = np.zeros((2, 4)); C[:, :2] = np.eye(2)
    par = series_to_parallel(design_series(100.0, 1.0))
    p = closed_loop_poles(A, B, C, par)
    # char. polynomial per axis: s^2 * s (tau s + 1) + (K1 s^2 + K2 s + K3)  (eq. 55 numerator)
    from rig.control.pid_design import series_coefficients
    k1, k2, k3, tau = series_coefficients(design_series(100.0, 1.0))
    ref = np.roots([tau, 1.0, k1, k2, k3])
    assert p.size == 8
    for r in ref:   # every root of the hand polynomial is a (double) closed-loop pole
        assert np.sum(np.abs(p - r) < 1e-6 * abs(r)) == 2


def test_design_on_default_model_is_stable_with_positive_phase_margin():
    r = design_pid()
    m = r["margins"]["pid"]
    assert m["closed_loop_stable"] and m["phase_margin_deg"] > 20
    assert r["margins"]["report_drive_gains"]["closed_loop_stable"]
    assert r["drive"]["FF1"] == pytest.approx(10.0)       # m_eq of the model = the reference rig
