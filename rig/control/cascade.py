"""Cascaded P–PI (PIP) equivalent of the series PID, drive units, and loop analysis on the linearised plant.

With speed feed-forward FF[2] = 1 the drive's loop (docs/drive_gain_units.md) acts on the position error
``e = p_ref - p`` only (``e_v = Kpp e + e'``), so from e to current::

    i = Kvp (1 + wi/s)(s + Kpp) e = Kvp (s + wi)(s + Kpp)/s * e        (+ FF[1] a_ref)

which is the series PID of eq. 47 with ``tau_p -> 0``: ``kp (s tau_z + 1)(s tau_i + 1)/(s tau_i) =
kp tau_z (s + 1/tau_z)(s + 1/tau_i)/s``. Hence ``Kvp = kp tau_z`` [A/(rad/s)] and {wi, Kpp} = {1/tau_z,
1/tau_i}; we put the lower corner in the position loop (Kpp = 1/tau_i) and the higher in the speed PI
(wi = 1/tau_z) — the other assignment gives the same K(s) from the error. The ideal acceleration
feed-forward is m_eq a. The drive has no derivative filter (its one-sample speed difference at 4 kHz is the
only one), so the cascade equals the PID up to the 1/(s tau_p + 1) roll-off at 1/tau_p = sqrt(1/alpha) wc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.units import DEFAULT_COUNTS_PER_REV, counts_to_rad
from rig.control import drive_units as du
from rig.control.pid_design import ParallelPid, SeriesPid


@dataclass(frozen=True)
class CascadeGains:
    """SI cascade: ``kvp`` [A/(rad/s)], ``wi`` [rad/s] (series PI corner), ``kpp`` [1/s], ``kff_a`` [A s^2/rad]."""

    kvp: float
    wi: float
    kpp: float
    kff_a: float
    ff_v: float = 1.0

    def response(self, w_rad_s) -> np.ndarray:
        """Current per position error, feedback part [A/rad]."""
        s = 1j * np.asarray(w_rad_s, dtype=float)
        return self.kvp * (1 + self.wi / s) * (s + self.kpp)

    def as_parallel(self) -> ParallelPid:
        """The same law as Kp + Ki/s + Kd s (tau = 0)."""
        return ParallelPid(kp=self.kvp * (self.kpp + self.wi), ki=self.kvp * self.wi * self.kpp, kd=self.kvp, tau=0.0)


def cascade_from_series(pid: SeriesPid, m_eq_a_s2_rad: float) -> CascadeGains:
    """See the module docstring."""
    return CascadeGains(kvp=pid.kp * pid.tau_z, wi=1.0 / pid.tau_z, kpp=1.0 / pid.tau_i, kff_a=m_eq_a_s2_rad)


def to_drive_units(c: CascadeGains, counts_per_rev: float = DEFAULT_COUNTS_PER_REV) -> dict[str, float]:
    """SI cascade -> the drive's KP[3], KP[2], KI[2], FF[1], FF[2] (units of drive_units)."""
    rad_per_count = counts_to_rad(1.0, counts_per_rev)
    return {
        "KP3": c.kpp / du.KP3_PER_S,
        "KP2": c.kvp * rad_per_count / du.KP2_A_PER_COUNT_S,
        "KI2": c.wi / du.KI2_RAD_S,
        "FF1": c.kff_a * rad_per_count / du.FF1_A_PER_COUNT_S2,
        "FF2": c.ff_v,
    }


def from_drive_units(g: dict[str, float], counts_per_rev: float = DEFAULT_COUNTS_PER_REV) -> CascadeGains:
    """Drive KP[3], KP[2], KI[2], FF[1], FF[2] -> SI cascade (inverse of :func:`to_drive_units`)."""
    rad_per_count = counts_to_rad(1.0, counts_per_rev)
    return CascadeGains(
        kvp=g["KP2"] * du.KP2_A_PER_COUNT_S / rad_per_count,
        wi=g["KI2"] * du.KI2_RAD_S,
        kpp=g["KP3"] * du.KP3_PER_S,
        kff_a=g.get("FF1", 0.0) * du.FF1_A_PER_COUNT_S2 / rad_per_count,
        ff_v=g.get("FF2", 1.0),
    )


# ---- loop analysis on the linearised two-crank plant ---------------------------------------------------
def effective_loop(G: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Loop gain of axis 1 with axis 2 closed by the same diagonal controller:
    ``L1 = K (G11 - G12 K G21 / (1 + K G22))``. ``G`` (n, 2, 2), ``K`` (n,)."""
    g11, g12, g21, g22 = G[:, 0, 0], G[:, 0, 1], G[:, 1, 0], G[:, 1, 1]
    return K * (g11 - g12 * K * g21 / (1 + K * g22))


def margins(w: np.ndarray, L: np.ndarray) -> dict:
    """Crossover, phase margin, gain margins and the sensitivity peak from a densely sampled loop ``L(jw)``.

    ``gain_margin_db``: how much the gain may rise (smallest, at phase crossovers with |L| < 1);
    ``gain_reduction_margin_db``: how much it may fall (at phase crossovers with |L| > 1; for a plant with an
    unstable pole), negative dB. ``None`` where no such crossing exists in the grid.
    """
    mag = np.abs(L)
    ph = np.unwrap(np.angle(L))
    out: dict = {}
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    if cross.size:
        k = cross[-1]
        f = (1.0 - mag[k]) / (mag[k + 1] - mag[k])
        wc = w[k] * (w[k + 1] / w[k]) ** f
        phc = ph[k] + f * (ph[k + 1] - ph[k])
        out["crossover_rad_s"] = float(wc)
        out["phase_margin_deg"] = float((math.degrees(phc) + 180.0 + 180.0) % 360.0 - 180.0)
    else:
        out["crossover_rad_s"] = None
        out["phase_margin_deg"] = None
    # phase crossovers: phase = -180 (mod 360)
    shifted = (ph + math.pi) / (2 * math.pi)
    pc = np.nonzero(np.floor(shifted[1:]) != np.floor(shifted[:-1]))[0]
    gm_up, gm_down = [], []
    for k in pc:
        gdb = -20.0 * math.log10(0.5 * (mag[k] + mag[k + 1]))
        (gm_up if gdb > 0 else gm_down).append((gdb, float(w[k])))
    out["gain_margin_db"] = min(gm_up)[0] if gm_up else None
    out["gain_margin_w_rad_s"] = min(gm_up)[1] if gm_up else None
    out["gain_reduction_margin_db"] = max(gm_down)[0] if gm_down else None
    S = 1.0 / (1.0 + L)
    ks = int(np.argmax(np.abs(S)))
    out["sensitivity_peak"] = float(np.abs(S[ks]))
    out["sensitivity_peak_w_rad_s"] = float(w[ks])
    out["modulus_margin"] = float(1.0 / np.abs(S[ks]))
    return out


def closed_loop_poles(A, B, C, pid: ParallelPid) -> np.ndarray:
    """Poles of the two-crank plant (A, B, C; inputs currents, outputs crank angles) with the parallel PID on
    each axis (u = K (r - y))."""
    Ak, Bk, Ck, Dk = pid.state_space()
    n, nk = A.shape[0], Ak.shape[0]
    Acl = np.zeros((n + 2 * nk, n + 2 * nk))
    # u = Ck xk + Dk (-y), y = C x;  xk' = Ak xk + Bk (-y)
    Bd = np.kron(np.eye(2), Bk)
    Cd = np.kron(np.eye(2), Ck)
    Dd = np.kron(np.eye(2), Dk)
    Ad = np.kron(np.eye(2), Ak)
    Acl[:n, :n] = A - B @ Dd @ C
    Acl[:n, n:] = B @ Cd
    Acl[n:, :n] = -Bd @ C
    Acl[n:, n:] = Ad
    return np.linalg.eigvals(Acl)


def sampled_phase_loss_deg(w_rad_s: float, ts_s: float) -> float:
    """Phase a zero-order hold plus one sample of computation delay cost at ``w`` (1.5 Ts of delay) [deg]."""
    return math.degrees(1.5 * w_rad_s * ts_s)
