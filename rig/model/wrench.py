"""Reaction wrench at the FSM origin: the load the moving parts put on the force sensor (eq. 60 counterpart).

Convention: ``W = (Fx, Fy, Fz, Mx, My, Mz)`` [N, Nm] is the force and moment the rig exerts *on* the sensor,
in the FSM frame, moments about the FSM origin (the quantity the FSM calibration ``F_ext = B^-1 A S^-1 V``
reports). Newton-Euler for everything above the sensor -- all internal forces (motor and gearbox torques, the
wing spring, crank damping) cancel, so only gravity and the rate of change of momentum of the moving parts
remain::

    F = sum_b m_b (g - a_b)                       (+ F_aero)
    M = sum_b [r_b x m_b (g - a_b) - J_b alpha_b x] - sum_k (J_r / i) phi_k'' x     (+ r_wc x F_aero + M_aero)

over crank, coupler, rocker and wing half of both sides (COMs at x = +-pin_spacing/2). The motor rotors spin
``i`` times faster than the crank in the same sense (planetary gearhead), so their angular momentum is
``(J_r / i) phi'``. The static frame (and the static weight of the motors) is not included: the tare removes
it. The weight of the moving parts *is* included (at rest ``F = m_moving g``).
"""

from __future__ import annotations

import math

import numpy as np

from rig.model.kinematics import _as_n2, wing_kinematics, wing_centre_m


def reaction_wrench(model, phi, dphi, ddphi, aero_loads=None) -> np.ndarray:
    """Reaction wrench (n, 6) for crank motion (n, 2 each). ``aero_loads`` optional (n, 3): (F_thrust along x,
    F_lift along y, M about z) [N, N, Nm] applied at the wing centre."""
    phi, dphi, ddphi = _as_n2(phi, "phi"), _as_n2(dphi, "dphi"), _as_n2(ddphi, "ddphi")
    n = phi.shape[0]
    W = np.zeros((n, 6))
    gy, gz = model.g_vec[1], model.g_vec[2]
    masses = model._body_masses()
    for k in range(2):
        xk = model.geometry.side_x[k]
        bods = model.bodies(phi[:, k])
        fy_s = np.zeros(n)
        fz_s = np.zeros(n)
        mx = np.zeros(n)
        for name, (m, jc) in masses.items():
            bk = bods[name]
            ay = bk.jy * ddphi[:, k] + bk.hy * dphi[:, k] ** 2
            az = bk.jz * ddphi[:, k] + bk.hz * dphi[:, k] ** 2
            alpha = bk.w * ddphi[:, k] + bk.dw * dphi[:, k] ** 2
            fy = m * (gy - ay)
            fz = m * (gz - az)
            fy_s += fy
            fz_s += fz
            mx += bk.y * fz - bk.z * fy - jc * alpha
        mx -= model.mass.j_rotor / model.gear_ratio * ddphi[:, k]
        W[:, 1] += fy_s
        W[:, 2] += fz_s
        W[:, 3] += mx
        W[:, 4] += -xk * fz_s
        W[:, 5] += xk * fy_s
    if aero_loads is not None:
        W += aero_wrench_at_origin(model, phi, aero_loads)
    return W


def aero_wrench_at_origin(model, phi, aero_loads) -> np.ndarray:
    """Aerodynamic (thrust, lift, moment) at the wing centre -> wrench on the sensor at the FSM origin (n, 6)."""
    phi = _as_n2(phi, "phi")
    loads = np.asarray(aero_loads, dtype=float).reshape(-1, 3)
    flap = wing_kinematics(phi, model.geometry).flap_rad
    r = wing_centre_m(flap, model.params.wing.root_yz_m, model.params.wing.com_from_root_m)
    F = np.zeros((phi.shape[0], 3))
    F[:, 0] = loads[:, 0]
    F[:, 1] = loads[:, 1]
    out = np.zeros((phi.shape[0], 6))
    out[:, :3] = F
    out[:, 3:] = np.cross(r, F)
    out[:, 5] += loads[:, 2]
    return out


def transport_wrench(w, point_m) -> np.ndarray:
    """Move a wrench (n, 6) given at the FSM origin to ``point_m`` ((3,) or (n, 3)): eq. 62/63,
    ``f_b = B^-1 f_o`` with ``M_p = M_o - r_p x F``."""
    w = np.atleast_2d(np.asarray(w, dtype=float))
    r = np.broadcast_to(np.asarray(point_m, dtype=float), (w.shape[0], 3))
    out = w.copy()
    out[:, 3:] -= np.cross(r, w[:, :3])
    return out


def make_reaction_wrench_scalar(model):
    """Fast scalar reaction wrench: ``f(phi1, phi2, dphi1, dphi2, ddphi1, ddphi2) -> (Fx, Fy, Fz, Mx, My, Mz)``."""
    g = model.geometry
    mp = model.mass
    a, b, c, d = g.a, g.b, g.c, g.d
    br = float(g.branch)
    z0 = g.crank_zero
    L = g.wing_l
    cd, sd = math.cos(g.wing_delta), math.sin(g.wing_delta)
    gp, gq = model._g_fb
    cg, sg = g.cos_g, g.sin_g
    ry, rz = g.root_y, g.root_z
    x1, x2 = g.side_x
    m_cr, m_cp, m_rk, m_w = mp.m_crank, mp.m_coupler, mp.m_rocker, mp.m_wing_half
    j_cr, j_cp, j_rk, j_w = mp.jc_crank, mp.jc_coupler, mp.jc_rocker, mp.jc_wing_half
    jri = mp.j_rotor / model.gear_ratio
    hb, hc, ha = 0.5 * b, 0.5 * c, 0.5 * a
    c2, b2mc2 = 2.0 * c, b * b - c * c
    cos, sin, sqrt, atan2, acos, pi = math.cos, math.sin, math.sqrt, math.atan2, math.acos, math.pi

    def side(phi, w, al):
        """(F_p, F_q) in the fb frame and the moment about the rocker pivot O4 (about +x) of one side."""
        ph = phi + z0
        cph = cos(ph)
        sph = sin(ph)
        ax = a * cph
        ay = a * sph
        ex = ax - d
        r2 = ex * ex + ay * ay
        psi = pi + atan2(-ay, -ex) + br * acos((r2 - b2mc2) / (c2 * sqrt(r2)))
        cps = cos(psi)
        sps = sin(psi)
        ux = (d + c * cps - ax) / b
        uy = (c * sps - ay) / b
        s_sb = sps * ux - cps * uy
        c_sb = cps * ux + sps * uy
        dpsi = a * (sph * ux - cph * uy) / (c * s_sb)
        dbeta = a * (sph * cps - cph * sps) / (b * s_sb)
        ddpsi = (a * (cph * ux + sph * uy) + b * dbeta * dbeta - c * dpsi * dpsi * c_sb) / (c * s_sb)
        ddbeta = (a * (cph * cps + sph * sps) + b * dbeta * dbeta * c_sb - c * dpsi * dpsi) / (b * s_sb)
        w2 = w * w
        # angular accelerations of coupler and rocker/wing
        alb = dbeta * al + ddbeta * w2
        als = dpsi * al + ddpsi * w2
        # COM accelerations (fb) = J al + H w^2; positions relative to O4 = (d, 0)
        # crank rod
        a_cp = ha * (-sph * al - cph * w2)
        a_cq = ha * (cph * al - sph * w2)
        fcp, fcq = m_cr * (gp - a_cp), m_cr * (gq - a_cq)
        mo = (ha * cph - d) * fcq - ha * sph * fcp - j_cr * al
        # coupler
        jp = -ay - hb * dbeta * uy
        jq = ax + hb * dbeta * ux
        hp = -ax - hb * (ddbeta * uy + dbeta * dbeta * ux)
        hq = -ay + hb * (ddbeta * ux - dbeta * dbeta * uy)
        fbp, fbq = m_cp * (gp - jp * al - hp * w2), m_cp * (gq - jq * al - hq * w2)
        mo += (ax + hb * ux - d) * fbq - (ay + hb * uy) * fbp - j_cp * alb
        # rocker rod
        rp, rq = hc * cps, hc * sps
        frp = m_rk * (gp + rp * w2 * dpsi * dpsi + rq * als)
        frq = m_rk * (gq + rq * w2 * dpsi * dpsi - rp * als)
        mo += rp * frq - rq * frp - j_rk * als
        # wing half
        wp, wq = L * (cps * cd - sps * sd), L * (sps * cd + cps * sd)
        fwp = m_w * (gp + wp * w2 * dpsi * dpsi + wq * als)
        fwq = m_w * (gq + wq * w2 * dpsi * dpsi - wp * als)
        mo += wp * fwq - wq * fwp - j_w * als
        mo -= jri * al
        return fcp + fbp + frp + fwp, fcq + fbq + frq + fwq, mo

    def reaction_wrench_scalar(phi1, phi2, dphi1, dphi2, ddphi1, ddphi2):
        fp1, fq1, m1 = side(phi1, dphi1, ddphi1)
        fp2, fq2, m2 = side(phi2, dphi2, ddphi2)
        fy1, fz1 = cg * fp1 - sg * fq1, sg * fp1 + cg * fq1
        fy2, fz2 = cg * fp2 - sg * fq2, sg * fp2 + cg * fq2
        fy, fz = fy1 + fy2, fz1 + fz2
        return (0.0, fy, fz, ry * fz - rz * fy + m1 + m2, -x1 * fz1 - x2 * fz2, x1 * fy1 + x2 * fy2)

    return reaction_wrench_scalar
