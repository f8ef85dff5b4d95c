"""Forward and inverse dynamics: energy conservation, round trip, scalar vs vectorised, inertia at rest."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.model import RigModel, linearise


def _conservative(params, mounting):
    return RigModel(params.with_changes({"mounting": mounting, "damping_nms_rad": 0.0}))


@pytest.mark.parametrize("mounting", ["wing_up", "upside_down"])
def test_energy_is_conserved_without_damping_and_current(params, mounting):
    m = _conservative(params, mounting)
    t = np.linspace(0.0, 1.0, 401)
    # both cranks turning at ~2 Hz, out of phase, so the spring, gravity and all inertia terms work
    x0 = (m.rest_phi, m.rest_phi - 0.12, 12.0, 13.0)
    tr = m.simulate(t, x0)
    E = m.energy(tr.phi, tr.dphi)
    T = 0.5 * (m.mass_matrix_diag(tr.phi) * tr.dphi ** 2).sum(axis=1)
    assert np.ptp(tr.phi[:, 0]) > 2 * math.pi  # really went round
    assert np.max(np.abs(E - E[0])) < 1e-6 * np.max(T)


def test_energy_balance_with_damping_and_current(params):
    """dE/dt = tau . dphi - d |dphi|^2 (power in minus dissipated), by finite differences on a trajectory."""
    m = RigModel(params.with_changes({"mounting": "upside_down"}))
    t = np.linspace(0.0, 0.5, 5001)
    cur = lambda tt: (0.4 * math.sin(20 * tt), 0.3 * math.cos(31 * tt))  # noqa: E731
    tr = m.simulate(t, (m.rest_phi, m.rest_phi, 0.0, 0.0), cur)
    E = m.energy(tr.phi, tr.dphi)
    dE = np.gradient(E, t)
    power = (m.torque_per_amp * tr.current_a * tr.dphi).sum(axis=1) - m.d * (tr.dphi ** 2).sum(axis=1)
    assert np.max(np.abs(dE - power)[3:-3]) < 1e-4 * np.max(np.abs(power))


def test_inverse_dynamics_returns_the_input_currents(model_up):
    t = np.linspace(0.0, 0.6, 3001)
    cur = lambda tt: (1.5 + 0.8 * math.sin(9 * tt), 1.4 + 0.8 * math.sin(9 * tt - 0.3))  # noqa: E731
    tr = model_up.simulate(t, (0.3, 0.2, 10.0, 10.0), cur)
    # accelerations by finite differences of the simulated rates (independent of the forward function)
    dd_fd = np.gradient(tr.dphi, t, axis=0)
    i_back, wrench = model_up.inverse_dynamics(tr.phi, tr.dphi, dd_fd)
    assert wrench.shape == (len(t), 6)
    err = np.abs(i_back - tr.current_a)[5:-5]
    assert np.max(err) < 2e-3
    # and exactly with the model's own accelerations
    i_exact, _ = model_up.inverse_dynamics(tr.phi, tr.dphi, tr.ddphi)
    np.testing.assert_allclose(i_exact, tr.current_a, atol=1e-9)


finite = st.floats(min_value=-8.0, max_value=8.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(finite, finite, st.floats(-60, 60), st.floats(-60, 60), st.floats(-5, 5), st.floats(-5, 5))
def test_scalar_and_vectorised_forward_dynamics_agree(model_up, p1, p2, w1, w2, i1, i2):
    s = model_up.accelerations(p1, p2, w1, w2, i1, i2)
    v = model_up.accelerations_vec([[p1, p2]], [[w1, w2]], [[i1, i2]])[0]
    assert s[0] == pytest.approx(v[0], rel=1e-9, abs=1e-6)
    assert s[1] == pytest.approx(v[1], rel=1e-9, abs=1e-6)
    assert isinstance(s[0], float) and isinstance(s[1], float)


def test_coriolis_term_is_half_dM_dphi(model_up):
    """h = 1/2 M'(phi) phi'^2: compare dM from side_terms with a finite difference of M."""
    phi = np.linspace(0, 2 * math.pi, 13)
    h = 1e-6
    _, dM, _, _ = model_up.side_terms(phi)
    fd = (model_up.side_terms(phi + h)[0] - model_up.side_terms(phi - h)[0]) / (2 * h)
    np.testing.assert_allclose(dM, fd, rtol=1e-6, atol=1e-10)


def test_gravity_force_is_minus_gradient_of_potential(model_up):
    phi = np.array([[0.4, 1.9], [3.0, 2.5], [5.5, 5.4]])
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        dV = (model_up.potential_energy(phi + e) - model_up.potential_energy(phi - e)) / (2 * h)
        tau0 = model_up.generalized_forces(phi, np.zeros_like(phi), np.zeros_like(phi))
        # static crank torque needed = dV/dphi (gravity + spring), no damping at zero speed
        np.testing.assert_allclose(tau0[:, k], dV, rtol=1e-6, atol=1e-9)


def test_inertia_at_rest_equals_m_eq_km_i_eta(params, model_down):
    j_axis = 0.0026 * 0.0205 * 18 * 0.75  # = 7.1955e-4 kg m^2, App. 1.2 / DESIGN
    M = model_down.mass_matrix_diag([[model_down.rest_phi, model_down.rest_phi]])[0]
    np.testing.assert_allclose(M, [j_axis, j_axis], rtol=1e-9)
    # the high-frequency gain of the linearised plant gives m_eq back (eq. 73: m_eq = 1 / (|G_HF| w^2))
    w = 1e4
    G = linearise(model_down).transfer([w])[0, 0, 0]
    assert 1.0 / (abs(G) * w ** 2) == pytest.approx(0.0026, rel=1e-3)
    # the rotor part is what is left after the reflected wing half and links (not counting the wing twice)
    assert 0.0 < model_down.mass.j_rotor < j_axis


def test_rest_is_a_static_equilibrium(model_down, model_up):
    for m in (model_down, model_up):
        phi = np.array([[m.rest_phi, m.rest_phi]])
        acc = m.accelerations_vec(phi, np.zeros((1, 2)), np.zeros((1, 2)))
        np.testing.assert_allclose(acc, 0.0, atol=1e-8)


def test_upside_down_rest_is_stable_and_wing_up_unstable(params):
    t = np.linspace(0.0, 1.5, 301)
    down = _conservative(params, "upside_down")
    tr = down.simulate(t, (down.rest_phi + 0.01, down.rest_phi + 0.01, 0.0, 0.0))
    assert np.max(np.abs(tr.phi - down.rest_phi)) < 0.011
    up = _conservative(params, "wing_up")
    tr = up.simulate(t, (up.rest_phi + 0.01, up.rest_phi + 0.01, 0.0, 0.0))
    assert np.max(np.abs(tr.phi - up.rest_phi)) > 0.1


def test_small_oscillation_matches_pendulum_frequency(params):
    """Free in-phase oscillation of the nonlinear model about rest ~ w_R,low of the linear model."""
    m = _conservative(params, "upside_down")
    w_low = linearise(m).frequencies().w_r_low_rad_s
    t = np.linspace(0.0, 3.0, 3001)
    tr = m.simulate(t, (m.rest_phi + 1e-3, m.rest_phi + 1e-3, 0.0, 0.0))
    x = tr.phi[:, 0] - m.rest_phi
    crossings = t[1:][np.diff(np.sign(x)) != 0]
    period = 2 * np.mean(np.diff(crossings))
    assert 2 * math.pi / period == pytest.approx(w_low, rel=0.01)
