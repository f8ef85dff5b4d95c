"""The report's one-parameter PID design (§2.3, §3.1; eqs. 41–56). Pure functions, SI units.

Plant (eq. 44, one crank, current in, crank angle out)::

    G(s) = (1/m_eq) / (s^2 + (d/m) s + k/m)        m_eq [A s^2/rad], so G is in rad/A

Series PID (eq. 47) and the rules (eq. 48), all in the crossover frequency ``wc`` [rad/s]::

    K = kp (s tau_z + 1)(s tau_i + 1) / (s tau_i (s tau_p + 1))
    tau_z = sqrt(1/alpha)/wc,  tau_i = beta tau_z,  tau_p = 1/(wc sqrt(1/alpha)),  kp = m_eq wc^2 / sqrt(1/alpha)

``kp`` is in A/rad (current per crank-angle error). Parallel form (eqs. 55–56)::

    K = Kp + Ki/s + Kd s/(tau s + 1),  Kp = K2 - K3 tau,  Ki = K3,  Kd = K1 - K2 tau + K3 tau^2
    K1 = kp tau_z,  K2 = kp (tau_z + tau_i)/tau_i,  K3 = kp/tau_i,  tau = tau_p

Crossover from the servo error (eqs. 51–53): the low-frequency sensitivity ``S ≈ beta (s^3 + (d/m) s^2 +
(k/m) s) / (alpha wc^3)`` gives ``e = beta (k r' + d r'' + m r''') / (alpha m wc^3)`` (eq. 53 prints r' for
the d term: a typo, eq. 52 has r''), hence eq. 52 with ``d = (km i eta)^2/R`` (eq. 41; the "b" printed in
eq. 52 is beta)::

    wc = ((R beta k r' + beta (km i eta)^2 r'' + R beta m r''') / (R alpha e m))^(1/3)

evaluated with the reference of eq. 54 over ``t_m/4 < t <= t_m/2``; the design takes the largest value there.
docs/control_design.md compares the result with the report's printed numbers.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_ALPHA = 0.2
DEFAULT_BETA = 2.0
DEFAULT_SERVO_ERROR_RAD = 8.7e-4  # e = e_max/2 = 0.05 deg as printed (eq. 49 ff.)
DEFAULT_T_M_S = 0.1
DEFAULT_OMEGA0_RAD_S = 44.0


class DesignError(ValueError):
    """A design input is out of range; the message names the field and the allowed range."""


def _check(name: str, value: float, lo: float, hi: float, *, lo_open: bool = True, hi_open: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise DesignError(f"{name} = {value!r} is out of range; allowed {lb}{lo:g}, {hi:g}{rb}")
    return v


@dataclass(frozen=True)
class DesignPlant:
    """The simplified 1-DOF plant of §2.3 (Table 1 symbols).

    ``m_kg`` mass per motor in the decoupled view (m_m/2 + m_w/2, App. 1.2); ``k_n_m`` longitudinal stiffness
    ``m w_R,low^2`` [N/m]; ``m_eq`` [A s^2/rad]; ``torque_per_amp_nm_a`` = km i eta; ``resistance_ohm`` R.
    """

    m_kg: float
    k_n_m: float
    m_eq_a_s2_rad: float
    torque_per_amp_nm_a: float
    resistance_ohm: float

    @property
    def d_backemf(self) -> float:
        """Back-EMF damping of eq. 41, (km i eta)^2 / R [Nms/rad]."""
        return self.torque_per_amp_nm_a ** 2 / self.resistance_ohm

    @property
    def w_n_rad_s(self) -> float:
        """sqrt(k/m) [rad/s] (= w_R,low by construction)."""
        return math.sqrt(self.k_n_m / self.m_kg)

    def transfer(self, w_rad_s, include_damping: bool = False) -> np.ndarray:
        """Eq. 44 at s = j w [rad/A]; current control => d = 0 unless ``include_damping``."""
        s = 1j * np.asarray(w_rad_s, dtype=float)
        dm = self.d_backemf / self.m_kg if include_damping else 0.0
        return (1.0 / self.m_eq_a_s2_rad) / (s * s + dm * s + self.k_n_m / self.m_kg)

    @classmethod
    def table1(cls) -> "DesignPlant":
        """Table 1 as printed: m = 0.0441 kg, k = 1.6 N/m, m_eq = 0.0026, km = 0.0205, R = 1.39, i = 18, eta = 0.75."""
        return cls(0.0441, 1.6, 0.0026, 0.0205 * 18 * 0.75, 1.39)

    @classmethod
    def from_params(cls, params=None, w_r_low_rad_s: float | None = None) -> "DesignPlant":
        """From ``rig.model`` parameters: m = mechanism/2 + wing/2, m_eq, km i eta, R; k = m w_R,low^2 with
        w_R,low of the linearised model mounted upside down (where the pendulum is stable) unless given."""
        from rig.model.params import default_params

        p = params if params is not None else default_params()
        m = 0.5 * p.mechanism.mass_kg + 0.5 * p.wing.mass_kg
        if w_r_low_rad_s is None:
            from rig.model.dynamics import RigModel
            from rig.model.linear import linearise

            f = linearise(RigModel(p.with_changes({"mounting": "upside_down"}))).frequencies()
            if f.w_r_low_rad_s is None:
                raise DesignError("the linearised model has no stable pendulum mode upside down; give w_r_low_rad_s")
            w_r_low_rad_s = f.w_r_low_rad_s
        w = _check("w_r_low_rad_s", w_r_low_rad_s, 0.0, 1e4)
        return cls(m, m * w * w, p.inertia.m_eq_a_s2_rad, p.motor.torque_per_amp_nm_a, p.motor.resistance_ohm)


@dataclass(frozen=True)
class SeriesPid:
    """Eq. 47. ``kp`` [A/rad], time constants [s]."""

    kp: float
    tau_z: float
    tau_i: float
    tau_p: float

    def response(self, w_rad_s) -> np.ndarray:
        s = 1j * np.asarray(w_rad_s, dtype=float)
        return self.kp * (s * self.tau_z + 1) * (s * self.tau_i + 1) / (s * self.tau_i * (s * self.tau_p + 1))

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ParallelPid:
    """Eq. 56: ``kp`` [A/rad], ``ki`` [A/(rad s)], ``kd`` [A s/rad], derivative filter ``tau`` [s]."""

    kp: float
    ki: float
    kd: float
    tau: float

    def response(self, w_rad_s) -> np.ndarray:
        s = 1j * np.asarray(w_rad_s, dtype=float)
        return self.kp + self.ki / s + self.kd * s / (self.tau * s + 1)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) with states (integral of e, derivative-filter state), input e [rad], output u [A]."""
        if self.tau <= 0:
            raise DesignError(f"tau = {self.tau!r}: a state-space realisation needs a derivative filter tau > 0")
        A = np.array([[0.0, 0.0], [0.0, -1.0 / self.tau]])
        B = np.array([[1.0], [1.0]])
        C = np.array([[self.ki, -self.kd / self.tau ** 2]])
        D = np.array([[self.kp + self.kd / self.tau]])
        return A, B, C, D

    def as_dict(self) -> dict:
        return asdict(self)


def design_series(wc_rad_s: float, m_eq_a_s2_rad: float, alpha: float = DEFAULT_ALPHA,
                  beta: float = DEFAULT_BETA) -> SeriesPid:
    """Eq. 48: the series PID whose maximum phase lead sits at ``wc``."""
    wc = _check("wc_rad_s", wc_rad_s, 0.0, 1e6)
    m_eq = _check("m_eq_a_s2_rad", m_eq_a_s2_rad, 0.0, 1e3)
    a = _check("alpha", alpha, 0.0, 1.0, hi_open=True)
    b = _check("beta", beta, 1.0, 1e3)
    r = math.sqrt(1.0 / a)
    tau_z = r / wc
    return SeriesPid(kp=m_eq * wc * wc / r, tau_z=tau_z, tau_i=b * tau_z, tau_p=1.0 / (wc * r))


def series_coefficients(pid: SeriesPid) -> tuple[float, float, float, float]:
    """Eq. 55: (K1, K2, K3, tau) of K = (K1 s^2 + K2 s + K3) / (s (tau s + 1))."""
    k1 = pid.kp * pid.tau_z
    k2 = pid.kp * (pid.tau_z + pid.tau_i) / pid.tau_i
    k3 = pid.kp / pid.tau_i
    return k1, k2, k3, pid.tau_p


def series_to_parallel(pid: SeriesPid) -> ParallelPid:
    """Eqs. 55–56."""
    k1, k2, k3, tau = series_coefficients(pid)
    return ParallelPid(kp=k2 - k3 * tau, ki=k3, kd=k1 - k2 * tau + k3 * tau * tau, tau=tau)


def parallel_to_series(pid: ParallelPid) -> SeriesPid:
    """Inverse of :func:`series_to_parallel` (real zeros required).

    Numerator of the parallel form over s (tau s + 1): (Kd + Kp tau) s^2 + (Kp + Ki tau) s + Ki, i.e.
    K1 = Kd + Kp tau, K2 = Kp + Ki tau, K3 = Ki; then kp tau_z tau_i s^2 + kp (tau_z + tau_i) s + kp with
    kp = K3 tau_i: tau_z, tau_i are the roots' reciprocals, tau_i the larger one.
    """
    k1 = pid.kd + pid.kp * pid.tau
    k2 = pid.kp + pid.ki * pid.tau
    k3 = pid.ki
    if k3 <= 0:
        raise DesignError(f"ki = {pid.ki!r}: the series form needs integral action, ki > 0")
    # tau_z tau_i = k1/k2 * (tau_z + tau_i)... solve from  sum = k2/k3, product = k1/k3
    ssum, prod = k2 / k3, k1 / k3
    disc = ssum * ssum - 4.0 * prod
    if disc < 0:
        raise DesignError("the parallel PID has complex zeros; it has no real series form (eq. 47)")
    root = math.sqrt(disc)
    tau_i = 0.5 * (ssum + root)
    tau_z = 0.5 * (ssum - root)
    return SeriesPid(kp=k3 * tau_i, tau_z=tau_z, tau_i=tau_i, tau_p=pid.tau)


# ---- reference of eq. 54 and the servo-error crossover (eqs. 51–53) ----------------------------------------
def reference_eq54(t_s, t_m_s: float = DEFAULT_T_M_S, omega0_rad_s: float = DEFAULT_OMEGA0_RAD_S):
    """Eq. 54 with h_m = omega0 t_m / 2: (r, r', r'', r''') [rad, rad/s, rad/s^2, rad/s^3] at ``t_s``.

    Piece 1 (0..t_m/4) cubic, piece 2 (t_m/4..t_m/2) cubic, then the ramp at speed omega0. Before 0: at rest.
    """
    tm = _check("t_m_s", t_m_s, 0.0, 100.0)
    w0 = _check("omega0_rad_s", omega0_rad_s, 0.0, 1e4)
    hm = w0 * tm / 2.0
    t = np.asarray(t_s, dtype=float)
    r, r1, r2, r3 = (np.zeros_like(t) for _ in range(4))
    c = hm / tm ** 3
    p1 = (t >= 0) & (t <= tm / 4)
    p2 = (t > tm / 4) & (t <= tm / 2)
    p3 = t > tm / 2
    tt = t[p1]
    r[p1], r1[p1], r2[p1], r3[p1] = 16 * c * tt ** 3 / 3, 16 * c * tt ** 2, 32 * c * tt, 32 * c
    tt = t[p2]
    r[p2] = -32 * c * (tt ** 3 / 6 - tt ** 2 * tm / 4 + tt * tm ** 2 / 16 - tm ** 3 / 192)
    r1[p2] = -32 * c * (tt ** 2 / 2 - tt * tm / 2 + tm ** 2 / 16)
    r2[p2] = -32 * c * (tt - tm / 2)
    r3[p2] = -32 * c
    tt = t[p3]
    r[p3], r1[p3] = 2 * hm / tm * tt - hm / 2, 2 * hm / tm
    return r, r1, r2, r3


def wc_from_servo_error(
    plant: DesignPlant,
    e_rad: float = DEFAULT_SERVO_ERROR_RAD,
    alpha: float = DEFAULT_ALPHA,
    beta: float = DEFAULT_BETA,
    t_m_s: float = DEFAULT_T_M_S,
    omega0_rad_s: float = DEFAULT_OMEGA0_RAD_S,
    mass_kg: float | None = None,
    n: int = 2001,
) -> dict:
    """Eq. 52 over t_m/4 < t <= t_m/2 of eq. 54: ``{"wc_rad_s": max, "wc_min_rad_s", "t_at_max_s"}``.

    ``mass_kg`` replaces m in eq. 52 (to reproduce the report's 793 rad/s, which follows from m = m_eq).
    """
    e = _check("e_rad", e_rad, 0.0, 1.0)
    a = _check("alpha", alpha, 0.0, 1.0, hi_open=True)
    b = _check("beta", beta, 1.0, 1e3)
    m = plant.m_kg if mass_kg is None else _check("mass_kg", mass_kg, 0.0, 1e3)
    tm = _check("t_m_s", t_m_s, 0.0, 100.0)
    t = np.linspace(tm / 4, tm / 2, int(n))[1:]
    _, r1, r2, r3 = reference_eq54(t, tm, omega0_rad_s)
    R, kin = plant.resistance_ohm, plant.torque_per_amp_nm_a
    num = R * b * plant.k_n_m * r1 + b * kin ** 2 * r2 + R * b * m * r3
    wc = np.cbrt(np.abs(num) / (R * a * e * m))
    k = int(np.argmax(wc))
    return {"wc_rad_s": float(wc[k]), "wc_min_rad_s": float(wc.min()), "t_at_max_s": float(t[k])}


def servo_error_rad(plant: DesignPlant, wc_rad_s: float, t_s, alpha: float = DEFAULT_ALPHA,
                    beta: float = DEFAULT_BETA, t_m_s: float = DEFAULT_T_M_S,
                    omega0_rad_s: float = DEFAULT_OMEGA0_RAD_S) -> np.ndarray:
    """Eq. 53 (corrected: d multiplies r''): the low-frequency servo error along the reference [rad]."""
    _, r1, r2, r3 = reference_eq54(t_s, t_m_s, omega0_rad_s)
    m = plant.m_kg
    return beta * (plant.k_n_m * r1 / m + plant.d_backemf * r2 / m + r3) / (alpha * float(wc_rad_s) ** 3)
