"""Friction from jogs, the grey-box model's simulation and starts, the friction in the model parameters: each
against a generator or a reference that shares no code with it (scipy's ZOH discretisation, scipy's ODE solver,
hand-written torque series)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from rig.control.friction import FrictionError, JogSegment, fit_crank_friction, friction_from_jogs, segment_mean
from rig.control.greybox import GreyBox, start_from_model, zfit
from rig.control.greybox_sim import simulate
from rig.model import ModelParamsError, RigModel, default_params, linearise, load_params

KT = 0.27675  # km i eta of the defaults


# ---- friction from constant-speed jogs -----------------------------------------------------------------
def _jog(axis, w, seconds, c, b, rng, rate=1000.0):
    """A crank at mean speed w with a speed ripple, its current: friction + gravity and inertia along the turn
    (they give the energy back over a whole turn) + white noise, all in torque then divided by KT."""
    t = np.arange(0, seconds, 1 / rate)
    ang = w * t + 0.02 * np.sin(w * t)  # the loop lets the speed ripple with the angle
    wt = w * (1 + 0.02 * np.cos(w * t))
    torque = (math.copysign(c, w) + b * wt + 0.05 * np.sin(ang + 0.3) + 0.01 * w * w * np.sin(2 * ang)
              + 0.2 * rng.standard_normal(t.size))
    return JogSegment(axis, w, ang, torque / KT, 1 / rate)


def test_coulomb_and_viscous_per_direction_from_jogs():
    rng = np.random.default_rng(5)
    segs = [_jog(0, w, 4.0, c, 0.04, rng) for w, c in ((3.0, 0.02), (10.0, 0.02), (-3.0, 0.03), (-10.0, 0.03))]
    (fr,) = friction_from_jogs(segs, KT)
    assert fr["viscous_per_direction"]
    for dr, c in (("positive", 0.02), ("negative", 0.03)):
        s = fr["coulomb_sigma_nm"][dr]
        assert 0 < s < 0.01
        assert fr["coulomb_nm"][dr] == pytest.approx(c, abs=3.5 * s)
        assert fr["viscous_nms_rad"][dr] == pytest.approx(0.04, abs=3.5 * fr["viscous_sigma_nms_rad"][dr])
    # whole turns only: the gravity and inertia terms do not bias the mean
    m = segment_mean(_jog(0, 5.0, 3.0, 0.0, 0.0, np.random.default_rng(0)), KT)
    assert m.turns == 2 and abs(m.torque_nm) < 3 * m.sigma_torque_nm + 1e-4


def test_friction_needs_both_directions_and_whole_turns():
    rng = np.random.default_rng(1)
    with pytest.raises(FrictionError, match="both ways"):
        fit_crank_friction([segment_mean(_jog(0, w, 3.0, 0.02, 0.04, rng), KT) for w in (3.0, 6.0)])
    with pytest.raises(FrictionError, match="whole turn"):
        segment_mean(_jog(0, 1.0, 3.0, 0.02, 0.04, rng), KT)


# ---- the grey-box simulation -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nominal():
    return start_from_model(default_params(), "upside_down")


def _inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    return np.column_stack([0.2 * np.sin(2 * np.pi * (0.2 + 0.3 * t) * t), 0.15 * np.sign(rng.standard_normal(n))])


def test_frictionless_simulation_is_the_zoh_discretised_linearisation(nominal):
    lin = linearise(RigModel(default_params().with_changes({"mounting": "upside_down"})))
    A, B, C, D = lin.state_space()
    Ad, Bd, *_ = cont2discrete((A, B, C, D), 0.01, "zoh")
    u = _inputs(500)
    x = np.zeros(4)
    ref = np.empty((500, 2))
    for k in range(500):
        ref[k] = C @ x
        x = Ad @ x + Bd @ u[k]
    # the grey-box works in current units (parameters divided by km i eta, inputs in A): the same response
    got = simulate(nominal.with_(offset=(0.3, 0.3)).q(), u, np.array([0.3, 0.3]), 0.01) - 0.3
    assert np.allclose(got, ref, atol=1e-9 * np.abs(ref).max() + 1e-12)


def test_simulation_with_friction_and_delay_agrees_with_an_ode_solver(nominal):
    m = nominal.with_(c_pos=(0.07, 0.05), c_neg=(0.06, 0.08), ws=0.05, delay_s=0.0006)
    n, ts = 80, 0.01
    u = _inputs(n, 2) * 1.5
    M, D, K = m.M, m.D, m.K
    cp, cn = np.array(m.c_pos), np.array(m.c_neg)

    def rhs(t, x, uk):
        phi, w = x[:2], x[2:]
        fr = np.where(w >= 0, cp, cn) * np.tanh(w / m.ws)
        return np.r_[w, np.linalg.solve(M, uk - D @ w - K @ phi - fr)]

    def solve(x, a, b, uk):
        return solve_ivp(rhs, (a, b), x, args=(uk,), method="Radau", rtol=1e-8, atol=1e-11).y[:, -1]

    # sample k is taken `delay` after u[k] switched on; u[k] holds until `delay` before sample k+1
    x = np.zeros(4)
    ref = np.empty((n, 2))
    for k in range(n):
        ref[k] = x[:2]
        if k + 1 < n:
            x = solve(x, k * ts, (k + 1) * ts - m.delay_s, u[k])
            x = solve(x, (k + 1) * ts - m.delay_s, (k + 1) * ts, u[k + 1])
    got = simulate(m.q(), u, np.zeros(2), ts)
    err = np.abs(got - ref).max() / np.abs(ref).max()
    assert err < 5e-3, err


def test_zfit_recovers_the_physical_parameters_of_an_exact_response(nominal):
    w = np.logspace(0, 2.2, 50)
    truth = nominal.with_(m=(0.0025, 0.0027), d=(0.14, 0.16), kg=(0.10, 0.12))
    got = zfit(w, truth.transfer(w))
    for a, b in ((got.m, truth.m), (got.d, truth.d), (got.kg, truth.kg), ((got.kc,), (truth.kc,))):
        assert np.allclose(a, b, rtol=1e-6)
    # the modes of the physical model are the model's linearisation's
    f = linearise(RigModel(default_params().with_changes({"mounting": "upside_down"}))).frequencies()
    md = nominal.modes()
    assert md["w_r_low"] == pytest.approx(f.w_r_low_rad_s, rel=1e-6)
    assert md["w_ar"] == pytest.approx(f.w_ar_rad_s, rel=1e-6)
    assert md["w_r"] == pytest.approx(f.w_r_rad_s, rel=1e-6)


# ---- friction in the model parameters --------------------------------------------------------------------
def test_default_friction_is_zero_and_changes_nothing():
    p = default_params()
    assert not p.friction.any
    rng = np.random.default_rng(0)
    phi, dphi, ddphi = (rng.standard_normal((20, 2)) for _ in range(3))
    a = RigModel(p).generalized_forces(phi, dphi, ddphi)
    b = RigModel(p.with_changes({"friction": {"smoothing_rad_s": 0.2}})).generalized_forces(phi, dphi, ddphi)
    assert np.array_equal(a, b)


def test_friction_adds_its_torque_to_the_inverse_dynamics():
    p = default_params()
    fr = {"crank1": {"coulomb_nm": {"positive": 0.02, "negative": 0.03}, "viscous_nms_rad": {"positive": 0.01}},
          "crank2": {"coulomb_nm": {"positive": 0.05, "negative": 0.0}}, "smoothing_rad_s": 0.05}
    q = p.with_changes({"friction": fr})
    phi = np.full((4, 2), RigModel(p).rest_phi)
    dphi = np.array([[2.0, -1.0], [-2.0, 1.0], [0.01, 0.0], [0.0, 0.3]])
    dd = np.zeros((4, 2))
    extra = RigModel(q).generalized_forces(phi, dphi, dd) - RigModel(p).generalized_forces(phi, dphi, dd)
    th = np.tanh(dphi / 0.05)
    want1 = np.where(dphi[:, 0] >= 0, 0.02, 0.03) * th[:, 0] + np.where(dphi[:, 0] >= 0, 0.01, 0.0) * dphi[:, 0]
    want2 = np.where(dphi[:, 1] >= 0, 0.05, 0.0) * th[:, 1]
    assert np.allclose(extra, np.column_stack([want1, want2]), atol=1e-15)
    cur, _ = RigModel(q).inverse_dynamics(phi, dphi, dd)
    cur0, _ = RigModel(p).inverse_dynamics(phi, dphi, dd)
    assert np.allclose((cur - cur0) * KT, extra, rtol=1e-12)


def test_friction_parameters_are_validated_with_the_field_named():
    with pytest.raises(ModelParamsError, match=r"friction\.crank1\.coulomb_nm|coulomb_nm\.positive"):
        default_params().with_changes({"friction": {"crank1": {"coulomb_nm": {"positive": -0.1}}}})
    with pytest.raises(ModelParamsError, match=r"viscous_nms_rad\.negative .* total viscous friction"):
        default_params().with_changes({"friction": {"crank2": {"viscous_nms_rad": {"negative": -0.05}}}})


def test_written_parameters_are_what_analyze_and_trace_start_from(tmp_path):
    from rig.analysis.loads import resolve_model
    from rig.analysis.trace.recordings import model_for_recording
    from rig.control.ident_recording import params_with_friction, write_params_file

    res = {"friction": [
        {"crank": k, "coulomb_nm": {"positive": 0.02 + k / 100, "negative": 0.025}, "coulomb_sigma_nm":
         {"positive": 0.001, "negative": 0.001}, "viscous_beyond_damping_nms_rad": {"positive": 0.002, "negative":
         -0.001}, "viscous_sigma_nms_rad": {"positive": 0.0005, "negative": 0.0005}, "smoothing_rad_s": 0.06}
        for k in (1, 2)]}
    f = tmp_path / "params.yaml"
    write_params_file(f, params_with_friction(default_params(), res, "test"))
    p = load_params(f)
    assert p.mounting == "wing_up"  # the identification's mounting does not leak into the file
    assert p.friction.crank2.coulomb_nm.positive == pytest.approx(0.04)
    assert p.friction.crank1.viscous_nms_rad.negative == pytest.approx(-0.001)
    assert p.friction.smoothing_rad_s == pytest.approx(0.06) and p.friction.source == "test"
    run = SimpleNamespace(rig={"model_params": str(f)}, warnings=[])
    m_trace, src = model_for_recording(run)
    m_analyze, _ = resolve_model(run, None, [])
    for m in (m_trace, m_analyze):
        assert m.params.friction == p.friction
    assert src == str(f)
