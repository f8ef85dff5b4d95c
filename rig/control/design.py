"""``rig design pid``: the whole design as one dict (JSON) plus the loop Bode plot."""

from __future__ import annotations

import math

import numpy as np

from rig.control import drive_units as du
from rig.control.cascade import (
    cascade_from_series,
    closed_loop_poles,
    effective_loop,
    from_drive_units,
    margins,
    sampled_phase_loss_deg,
    to_drive_units,
)
from rig.control.pid_design import (
    DEFAULT_ALPHA,
    DEFAULT_BETA,
    DEFAULT_SERVO_ERROR_RAD,
    DesignError,
    DesignPlant,
    design_series,
    series_coefficients,
    series_to_parallel,
    wc_from_servo_error,
)

DRIVE_SAMPLE_S = 1.0 / 4000.0  # the simulated Whistle's loop rate (docs/simulated_whistle.md)
W_GRID = np.logspace(-1, 5, 6000)


def _plant_model(params, mounting: str):
    from rig.model.dynamics import RigModel
    from rig.model.linear import linearise

    return linearise(RigModel(params.with_changes({"mounting": mounting})))


def _loop_block(lin, K: np.ndarray, w: np.ndarray, poles: np.ndarray) -> dict:
    G = lin.transfer(w)
    L = effective_loop(G, K)
    out = margins(w, L)
    out["margins_g11_only"] = {k: v for k, v in margins(w, K * G[:, 0, 0]).items()
                               if k in ("crossover_rad_s", "phase_margin_deg", "gain_margin_db")}
    out["closed_loop_stable"] = bool(np.all(poles.real < 0))
    out["closed_loop_max_real_pole"] = float(poles.real.max())
    for f_hz in (4.0, 7.0):
        k = np.abs(w - 2 * math.pi * f_hz).argmin()
        out[f"sensitivity_at_{int(f_hz)}hz"] = float(abs(1.0 / (1.0 + L[k])))
    return out


def design_pid(params=None, wc_rad_s: float | None = None, alpha: float = DEFAULT_ALPHA,
               beta: float = DEFAULT_BETA, e_rad: float = DEFAULT_SERVO_ERROR_RAD,
               mounting: str = "wing_up") -> dict:
    """The one-parameter design (eqs. 47–56) on the model parameters, with cascade gains and margins."""
    from rig.model.params import default_params

    if mounting not in ("wing_up", "upside_down"):
        raise DesignError(f"mounting = {mounting!r}; allowed wing_up, upside_down")
    p = params if params is not None else default_params()
    plant = DesignPlant.from_params(p)
    wc_info = wc_from_servo_error(plant, e_rad=e_rad, alpha=alpha, beta=beta)
    wc = wc_info["wc_rad_s"] if wc_rad_s is None else float(wc_rad_s)
    series = design_series(wc, plant.m_eq_a_s2_rad, alpha, beta)
    par = series_to_parallel(series)
    k1, k2, k3, tau = series_coefficients(series)
    casc = cascade_from_series(series, plant.m_eq_a_s2_rad)
    drive = to_drive_units(casc)

    lin = _plant_model(p, mounting)
    A, B, C, _ = lin.state_space()
    w = W_GRID
    pid_margins = _loop_block(lin, par.response(w), w, closed_loop_poles(A, B, C, par))
    pid_margins["sampled_phase_loss_at_crossover_deg"] = (
        sampled_phase_loss_deg(pid_margins["crossover_rad_s"], DRIVE_SAMPLE_S) if pid_margins["crossover_rad_s"] else None)
    # the cascade has no derivative filter; realise it with a filter at 10x the PID's to get the poles
    casc_par = casc.as_parallel()
    from rig.control.pid_design import ParallelPid

    casc_poles = closed_loop_poles(A, B, C, ParallelPid(casc_par.kp, casc_par.ki, casc_par.kd, par.tau / 10.0))
    casc_margins = _loop_block(lin, casc.response(w), w, casc_poles)
    rep = from_drive_units(du.REPORT_GAINS)
    rep_par = rep.as_parallel()
    rep_poles = closed_loop_poles(A, B, C, ParallelPid(rep_par.kp, rep_par.ki, rep_par.kd, DRIVE_SAMPLE_S))
    rep_margins = _loop_block(lin, rep.response(w), w, rep_poles)

    return {
        "wc_rad_s": wc,
        "wc_source": "eq52" if wc_rad_s is None else "given",
        "wc_eq52_rad_s": wc_info["wc_rad_s"],
        "alpha": alpha,
        "beta": beta,
        "plant": {"m_kg": plant.m_kg, "k_n_m": plant.k_n_m, "m_eq_a_s2_rad": plant.m_eq_a_s2_rad,
                  "d_backemf_nms_rad": plant.d_backemf, "torque_per_amp_nm_a": plant.torque_per_amp_nm_a,
                  "resistance_ohm": plant.resistance_ohm, "w_n_rad_s": plant.w_n_rad_s},
        "pid": {"kp": par.kp, "ki": par.ki, "kd": par.kd, "tau": par.tau},
        "series": {"kp": series.kp, "tau_z": series.tau_z, "tau_i": series.tau_i, "tau_p": series.tau_p,
                   "K1": k1, "K2": k2, "K3": k3},
        "cascade_si": {"kvp_a_per_rad_s": casc.kvp, "wi_rad_s": casc.wi, "kpp_1_s": casc.kpp,
                       "kff_a_s2_rad": casc.kff_a, "speed_loop_crossover_rad_s": casc.kvp / plant.m_eq_a_s2_rad},
        "drive": drive,
        "margins": {"mounting": mounting, "pid": pid_margins, "cascade": casc_margins,
                    "report_drive_gains": {"gains": du.REPORT_GAINS, **rep_margins}},
    }


def bode_plot(result: dict, params, path: str) -> None:
    """Plant G11, PID, loop L (other axis closed) and sensitivity S, to a PNG (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rig.control.pid_design import ParallelPid

    par = ParallelPid(**result["pid"])
    lin = _plant_model(params, result["margins"]["mounting"])
    w = np.logspace(0, 4.5, 1500)
    G = lin.transfer(w)
    K = par.response(w)
    L = effective_loop(G, K)
    S = 1 / (1 + L)
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 6.5))
    for h, name in ((G[:, 0, 0], "G11 plant [rad/A]"), (K, "PID K [A/rad]"), (L, "loop L1"), (S, "sensitivity S")):
        a1.loglog(w, np.abs(h), label=name)
        a2.semilogx(w, np.degrees(np.unwrap(np.angle(h))), label=name)
    a1.axhline(1.0, color="0.6", lw=0.8)
    a1.axvline(result["wc_rad_s"], color="0.6", ls="--", lw=0.8)
    m = result["margins"]["pid"]
    a1.set_title(f"wc = {result['wc_rad_s']:.0f} rad/s, PM = {m['phase_margin_deg']:.1f} deg, "
                 f"Ms = {m['sensitivity_peak']:.2f} ({result['margins']['mounting']})")
    a1.set_ylabel("magnitude")
    a2.set_ylabel("phase [deg]")
    a2.set_xlabel("omega [rad/s]")
    a1.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
