"""Aero estimate F = 1/2 C rho U^2 S with the report's numbers (App. 3.3), by hand."""

import math

import numpy as np
import pytest

from rig.model import RigModel, aero_crank_torques, aero_loads
from rig.model.wrench import aero_wrench_at_origin


def test_loads_by_hand(params):
    ap = params.aero.model_copy(update={"enabled": True})
    c_bar = (0.215 + 0.18 + 0.14) / 3  # 0.178333 m
    S = c_bar * 0.55  # 0.098083 m^2
    q = 0.5 * 1.25 * 10.0 ** 2  # 62.5 Pa
    L = aero_loads(ap, np.array([0.0, math.pi / 2, 3 * math.pi / 2]))
    assert L.shape == (3, 3)
    # phase 0: the means
    assert L[0, 0] == pytest.approx(0.03 * q * S)
    assert L[0, 1] == pytest.approx(0.725 * q * S)  # ~4.44 N of lift
    assert L[0, 2] == pytest.approx(0.0625 * q * S * c_bar)
    # phase pi/2: mean + amplitude
    assert L[1, 1] == pytest.approx((0.725 + 0.425) * 62.5 * 0.098083333, rel=1e-6)
    assert L[2, 0] == pytest.approx((0.03 - 0.29) * q * S)
    assert L[1, 2] == pytest.approx((0.0625 + 0.2875) * q * S * c_bar)


def test_disabled_gives_zero(params):
    assert not params.aero.enabled
    np.testing.assert_array_equal(aero_loads(params.aero, [0.3, 1.0]), 0.0)


def test_aero_wrench_and_crank_torques_by_virtual_work(params):
    m = RigModel(params.with_changes({"aero": {"enabled": True}}))
    phi = np.array([[1.0, 0.9], [4.0, 3.9]])
    loads = np.array([[0.5, 4.0, 0.1], [-0.3, 2.0, -0.05]])
    W = aero_wrench_at_origin(m, phi, loads)
    np.testing.assert_allclose(W[:, :3], np.c_[loads[:, :2], np.zeros(2)])
    # moment about x of the lift at the wing centre height: -z * F_y
    from rig.model import wing_centre_m, wing_kinematics

    c = wing_centre_m(wing_kinematics(phi, m.geometry).flap_rad)
    np.testing.assert_allclose(W[:, 3], -c[:, 2] * loads[:, 1])
    np.testing.assert_allclose(W[:, 5], c[:, 0] * loads[:, 1] - c[:, 1] * loads[:, 0] + loads[:, 2])
    # crank torque = lift/2 * d(y of wing half)/dphi, checked by a finite difference of eq. 63 per pin
    Q = aero_crank_torques(m, phi, loads[:, 1])
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        yk = lambda p: wing_centre_m(wing_kinematics(p, m.geometry).pin_flap_rad[:, k])[:, 1]  # noqa: E731
        dy = (yk(phi + e) - yk(phi - e)) / (2 * h)
        np.testing.assert_allclose(Q[:, k], 0.5 * loads[:, 1] * dy, rtol=1e-6)


def test_reaction_wrench_includes_aero(model_up):
    phi = np.array([[2.0, 1.9]])
    z = np.zeros((1, 2))
    loads = np.array([[0.2, 3.0, 0.05]])
    diff = model_up.reaction_wrench(phi, z, z, aero_loads=loads) - model_up.reaction_wrench(phi, z, z)
    np.testing.assert_allclose(diff, aero_wrench_at_origin(model_up, phi, loads))
