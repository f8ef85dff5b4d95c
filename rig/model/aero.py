"""Quasi-periodic aerodynamic load estimate (App. 3.3, eqs. 85-92).

``C(t) = C_mean + A_C sin(omega t)`` for thrust, lift and moment; ``F = 1/2 C rho U^2 S``, ``M = 1/2 C_m rho
U^2 S c_bar``, ``S = c_bar b``, ``c_bar = (c_r + c_m + c_t) / 3``. The phase ``omega t`` is an argument so the
simulator can lock it to the crank (mean crank angle) or to time.

Directions (FSM frame, applied at the wing centre): thrust along +x, lift along +y, moment about +z -- the
report's §7 matches Fx, Fy, Mz to thrust, lift, moment.
"""

from __future__ import annotations

import numpy as np

from rig.model.params import AeroParams


def dynamic_pressure_pa(p: AeroParams) -> float:
    """q = 1/2 rho U^2 [Pa]."""
    return 0.5 * p.air_density_kg_m3 * p.u_inf_m_s ** 2


def aero_coefficients(p: AeroParams, phase_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ct, Cl, Cm) at ``phase_rad = omega t`` (eqs. 90-92)."""
    s = np.sin(np.asarray(phase_rad, dtype=float))
    return p.ct_mean + p.ct_amplitude * s, p.cl_mean + p.cl_amplitude * s, p.cm_mean + p.cm_amplitude * s


def aero_loads(p: AeroParams, phase_rad) -> np.ndarray:
    """(F_thrust [N], F_lift [N], M [Nm]) at the wing centre, shape (..., 3). Zero when ``p.enabled`` is false."""
    phase = np.asarray(phase_rad, dtype=float)
    out = np.zeros(phase.shape + (3,))
    if not p.enabled:
        return out
    ct, cl, cm = aero_coefficients(p, phase)
    qs = dynamic_pressure_pa(p) * p.area_m2
    out[..., 0] = ct * qs
    out[..., 1] = cl * qs
    out[..., 2] = cm * qs * p.mean_chord_m
    return out


def aero_crank_torques(model, phi, lift_n) -> np.ndarray:
    """Generalized crank torques (n, 2) [Nm] from the lift (along +y) at the wing centre, half on each wing half.

    The thrust (along x, parallel to the flap axis) does no work on the cranks; the pitching moment loads the
    pins' difference and is left out of the crank dynamics (it appears in the wrench only).
    """
    from rig.model.kinematics import _as_n2

    phi = _as_n2(phi, "phi")
    lift = np.broadcast_to(np.asarray(lift_n, dtype=float), (phi.shape[0],))
    out = np.empty_like(phi)
    for k in range(2):
        jy = model.bodies(phi[:, k])["wing"].jy
        out[:, k] = 0.5 * lift * jy
    return out
