"""Linearisation about rest: M, K, D, the state space (inputs motor currents, outputs crank angles), the
resonance / anti-resonance frequencies and the Bode data.

Rest = static equilibrium with both cranks at the same angle near the flap zero on ``mechanism.rest_stroke``
(spring relaxed, zero speed). With ``x = [dphi1, dphi2, dphi1', dphi2']``::

    A = [[0, I], [-M^-1 K, -M^-1 D]],  B = [[0], [M^-1 km i eta]],  C = [I, 0],  D = 0

``w_r_low`` and ``w_r`` are the square roots of the eigenvalues of ``M^-1 K`` (in-phase pendulum mode and
anti-phase wing-twist mode); ``w_ar`` is the anti-resonance of G11 = phi1/I1, i.e. its (undamped) zeros:
``K22 - w^2 M22 = 0``. A negative eigenvalue (wing_up: inverted pendulum) is reported as unstable with its
growth rate ``sqrt(-lambda)`` [1/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.model.dynamics import RigModel
from rig.model.kinematics import fourbar_state


@dataclass(frozen=True)
class LinearModel:
    phi0_rad: float
    M: np.ndarray
    K: np.ndarray
    D: np.ndarray
    torque_per_amp_nm_a: float

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) with inputs (I1, I2) [A] and outputs (phi1, phi2) [rad]."""
        Minv = np.linalg.inv(self.M)
        A = np.zeros((4, 4))
        A[:2, 2:] = np.eye(2)
        A[2:, :2] = -Minv @ self.K
        A[2:, 2:] = -Minv @ self.D
        B = np.zeros((4, 2))
        B[2:, :] = Minv * self.torque_per_amp_nm_a
        C = np.zeros((2, 4))
        C[:, :2] = np.eye(2)
        return A, B, C, np.zeros((2, 2))

    def transfer(self, w_rad_s) -> np.ndarray:
        """G(j w) = (K + j w D - w^2 M)^-1 km i eta, shape (n, 2, 2) [rad/A]."""
        w = np.atleast_1d(np.asarray(w_rad_s, dtype=float))
        Z = self.K[None] + 1j * w[:, None, None] * self.D[None] - (w ** 2)[:, None, None] * self.M[None]
        return np.linalg.inv(Z) * self.torque_per_amp_nm_a

    def frequencies(self) -> "Frequencies":
        lam, vec = np.linalg.eig(np.linalg.solve(self.M, self.K))
        lam = np.real(lam)
        vec = np.real(vec)
        # classify: the in-phase mode has both crank components of the same sign
        inphase = [abs(vec[0, k] + vec[1, k]) >= abs(vec[0, k] - vec[1, k]) for k in range(2)]
        k_low = 0 if inphase[0] and not inphase[1] else (1 if inphase[1] and not inphase[0] else int(np.argmin(lam)))
        k_hi = 1 - k_low
        lam_low, lam_hi = float(lam[k_low]), float(lam[k_hi])
        k22, m22 = float(self.K[1, 1]), float(self.M[1, 1])
        return Frequencies(
            w_r_low_rad_s=math.sqrt(lam_low) if lam_low > 0 else None,
            low_mode_growth_rate_1_s=math.sqrt(-lam_low) if lam_low < 0 else None,
            w_ar_rad_s=math.sqrt(k22 / m22) if k22 > 0 else None,
            w_r_rad_s=math.sqrt(lam_hi) if lam_hi > 0 else None,
            eigenvalues=(lam_low, lam_hi),
            phi0_rad=self.phi0_rad,
        )


@dataclass(frozen=True)
class Frequencies:
    """Undamped natural frequencies at rest [rad/s]; ``None`` where a mode is unstable."""

    w_r_low_rad_s: float | None
    low_mode_growth_rate_1_s: float | None
    w_ar_rad_s: float | None
    w_r_rad_s: float | None
    eigenvalues: tuple[float, float]
    phi0_rad: float

    @property
    def stable(self) -> bool:
        return self.low_mode_growth_rate_1_s is None and self.w_r_rad_s is not None

    def as_dict(self) -> dict:
        return {
            "w_r_low_rad_s": self.w_r_low_rad_s,
            "w_ar_rad_s": self.w_ar_rad_s,
            "w_r_rad_s": self.w_r_rad_s,
            "low_mode_stable": self.low_mode_growth_rate_1_s is None,
            "low_mode_growth_rate_1_s": self.low_mode_growth_rate_1_s,
            "eigenvalues_of_Minv_K": list(self.eigenvalues),
            "rest_crank_angle_rad": self.phi0_rad,
        }


def linearise(model: RigModel, phi0_rad: float | None = None) -> LinearModel:
    """M, K (= Hessian of V), D at ``phi1 = phi2 = phi0`` (default: the model's rest angle), zero speed."""
    phi0 = model.rest_phi if phi0_rad is None else float(phi0_rad)
    g = model.geometry
    M0, _dM, _Qg, dQg = model.side_terms(np.array([phi0]))
    st = fourbar_state(np.array([phi0 + g.crank_zero]), g)
    n1 = float(st.dpsi[0])
    n2 = n1
    delta = 0.0 - g.pin_offset  # psi1 - psi2 - offset at phi1 = phi2
    kt, dt = model.kt, model.dt
    ddpsi = float(st.ddpsi[0])
    K = np.array([
        [-float(dQg[0]) + kt * (n1 * n1 + delta * ddpsi), -kt * n1 * n2],
        [-kt * n1 * n2, -float(dQg[0]) + kt * (n2 * n2 - delta * ddpsi)],
    ])
    D = np.array([[model.d + dt * n1 * n1, -dt * n1 * n2], [-dt * n1 * n2, model.d + dt * n2 * n2]])
    M = np.diag([float(M0[0]), float(M0[0])])
    return LinearModel(phi0, M, K, D, model.torque_per_amp)


def frequencies(model: RigModel) -> Frequencies:
    return linearise(model).frequencies()


def bode_plot(lin: LinearModel, path: str, w_min: float = 1.0, w_max: float = 300.0, title: str = "") -> None:
    """Bode plot of G11 = phi1/I1 and G12 = phi1/I2 to ``path`` (PNG), matplotlib Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = np.logspace(math.log10(w_min), math.log10(w_max), 2000)
    G = lin.transfer(w)
    G0 = LinearModel(lin.phi0_rad, lin.M, lin.K, np.zeros_like(lin.D), lin.torque_per_amp_nm_a).transfer(w)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for (i, j), name, col in (((0, 0), "G11 = phi1/I1", "C0"), ((0, 1), "G12 = phi1/I2", "C1")):
        h = G[:, i, j]
        ax1.loglog(w, np.abs(h), color=col, label=name)
        ax2.semilogx(w, np.degrees(np.unwrap(np.angle(h))), color=col, label=name)
        h0 = G0[:, i, j]
        ax1.loglog(w, np.abs(h0), color=col, lw=0.8, ls=":", label=f"{name[:3]} undamped")
        ax2.semilogx(w, np.degrees(np.unwrap(np.angle(h0))), color=col, lw=0.8, ls=":")
    f = lin.frequencies()
    for val in (f.w_r_low_rad_s, f.w_ar_rad_s, f.w_r_rad_s):
        if val:
            ax1.axvline(val, color="0.7", lw=0.8, ls="--")
    ax1.set_ylabel("|G| [rad/A]")
    ax2.set_ylabel("phase [deg]")
    ax2.set_xlabel("omega [rad/s]")
    ax1.legend()
    ax1.grid(True, which="both", alpha=0.3)
    ax2.grid(True, which="both", alpha=0.3)
    if title:
        ax1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
