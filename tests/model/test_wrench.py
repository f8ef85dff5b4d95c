"""Reaction wrench: statics by hand, momentum balance by finite differences, scalar vs vectorised, eq. 62."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.model import fourbar_state, transport_wrench, wing_centre_m, wing_kinematics


def _coms_by_hand(model, phi_pair):
    """(mass, (x, y, z)) of every moving body, from the joint positions and eq. 63 -- no model sums."""
    g = model.geometry
    p = model.params
    mm = p.mechanism
    half = mm.mass_kg / 2
    out = []
    # fb frame -> FSM (y, z): rotate by the ground angle about the rocker pivot (= wing root)
    cg, sg = math.cos(g.gamma), math.sin(g.gamma)

    def to_fsm(pp, qq):
        u = pp - g.d
        return p.wing.root_yz_m[0] + cg * u - sg * qq, p.wing.root_yz_m[1] + sg * u + cg * qq

    wk = wing_kinematics(np.array([phi_pair]), g)
    for k, x in enumerate((p.wing.pin_spacing_m / 2, -p.wing.pin_spacing_m / 2)):
        s = fourbar_state(np.array([phi_pair[k] + g.crank_zero]), g)
        A = (s.ax[0], s.ay[0])
        B = (s.bx[0], s.by[0])
        O2, O4 = (0.0, 0.0), (g.d, 0.0)
        for frac, (P, Q) in ((mm.mass_fraction_crank, (O2, A)), (mm.mass_fraction_coupler, (A, B)),
                             (mm.mass_fraction_rocker, (O4, B))):
            y, z = to_fsm((P[0] + Q[0]) / 2, (P[1] + Q[1]) / 2)
            out.append((half * frac, np.array([x, y, z])))
        c = wing_centre_m(wk.pin_flap_rad[0, k], p.wing.root_yz_m, p.wing.com_from_root_m)[0]
        out.append((p.wing.mass_kg / 2, np.array([x, c[1], c[2]])))
    return out


@settings(max_examples=25, deadline=None)
@given(st.floats(-7, 7), st.floats(-7, 7), st.sampled_from(["up", "down"]))
def test_static_wrench_is_the_weight_of_the_moving_parts(model_up, model_down, p1, p2, which):
    m = model_up if which == "up" else model_down
    gz = -9.81 if which == "up" else 9.81
    W = m.reaction_wrench([[p1, p2]], np.zeros((1, 2)), np.zeros((1, 2)))[0]
    bodies = _coms_by_hand(m, (p1, p2))
    m_tot = sum(mb for mb, _ in bodies)
    assert m_tot == pytest.approx(0.07 + 0.0183)
    F = np.array([0.0, 0.0, m_tot * gz])
    M = sum(np.cross(r, mb * np.array([0.0, 0.0, gz])) for mb, r in bodies)
    np.testing.assert_allclose(W[:3], F, atol=1e-12)
    np.testing.assert_allclose(W[3:], M, atol=1e-12)


def test_dynamic_wrench_is_weight_minus_momentum_rate(model_up):
    """F = m g - dp/dt and M = sum r x m g - dH_O/dt, momenta by finite differences of the COM positions."""
    m = model_up
    t = np.linspace(0.0, 0.25, 2501)
    w = 2 * math.pi * 4.0
    phi = np.stack([w * t + 0.1 * np.sin(30 * t), w * t - math.radians(7)], axis=1)
    dphi = np.stack([w + 3.0 * np.cos(30 * t), np.full_like(t, w)], axis=1)
    ddphi = np.stack([-90.0 * np.sin(30 * t), np.zeros_like(t)], axis=1)
    W = m.reaction_wrench(phi, dphi, ddphi)
    dt = t[1] - t[0]
    p_lin = np.zeros((len(t), 3))
    H = np.zeros((len(t), 3))
    weight_F = np.zeros(3)
    weight_M = np.zeros((len(t), 3))
    gvec = np.array(m.g_vec)
    for k in range(2):
        x = m.geometry.side_x[k]
        bods = m.bodies(phi[:, k])
        for name, (mb, jc) in m._body_masses().items():
            b = bods[name]
            r = np.stack([np.full_like(t, x), b.y, b.z], axis=1)
            v = np.gradient(r, dt, axis=0)  # finite differences, not the model's Jacobians
            p_lin += mb * v
            H += mb * np.cross(r, v)
            # spin angular momentum about the COM (body angle rate from the transfer functions)
            H[:, 0] += jc * b.w * dphi[:, k]
            weight_F += mb * gvec
            weight_M += np.cross(r, mb * gvec)
        H[:, 0] += m.mass.j_rotor / m.gear_ratio * dphi[:, k]
    F_expect = weight_F - np.gradient(p_lin, dt, axis=0)
    M_expect = weight_M - np.gradient(H, dt, axis=0)
    sl = slice(5, -5)
    scale_F = np.max(np.abs(W[:, :3]))
    scale_M = np.max(np.abs(W[:, 3:]))
    assert np.max(np.abs(W[sl, :3] - F_expect[sl])) < 1e-3 * scale_F
    assert np.max(np.abs(W[sl, 3:] - M_expect[sl])) < 1e-3 * scale_M
    # and the flapping really loads the sensor well above the static weight
    assert scale_F > 3 * 0.0883 * 9.81


@settings(max_examples=40, deadline=None)
@given(st.floats(-7, 7), st.floats(-7, 7), st.floats(-40, 40), st.floats(-40, 40),
       st.floats(-2000, 2000), st.floats(-2000, 2000))
def test_scalar_and_vectorised_wrench_agree(model_down, p1, p2, w1, w2, a1, a2):
    v = model_down.reaction_wrench([[p1, p2]], [[w1, w2]], [[a1, a2]])[0]
    s = model_down.reaction_wrench_scalar(p1, p2, w1, w2, a1, a2)
    np.testing.assert_allclose(s, v, rtol=1e-9, atol=1e-9)


def test_transport_matches_eq62_B_matrix():
    rng = np.random.default_rng(1)
    f_o = rng.normal(size=(4, 6))
    x, y, z = 0.0, 0.0, 0.13
    B = np.eye(6)
    B[3, 1], B[3, 2] = -z, y
    B[4, 0], B[4, 2] = z, -x
    B[5, 0], B[5, 1] = -y, x
    expect = np.linalg.solve(B, f_o.T).T
    np.testing.assert_allclose(transport_wrench(f_o, (x, y, z)), expect, atol=1e-12)
    # a wrench transported to a point and back is unchanged
    pt = (0.01, 0.2, 0.3)
    back = transport_wrench(transport_wrench(f_o, pt), tuple(-np.array(pt)))
    np.testing.assert_allclose(back, f_o, atol=1e-12)
