"""``rig analyze`` output: the JSON document and the console table (pure functions of a RunLoads).

JSON (SI; wrenches as ``{"fx", "fy", "fz", "mx", "my", "mz"}``)::

    {"file", "tare_applied", "fsm_rate_hz", "telemetry_rate_hz", "confidence",
     "steps": [{"index", "f_hz", "f_measured_hz", "phs_deg", "u_inf_m_s", "pitch_deg", "t0_s", "t1_s",
                "n_cycles", "n_sections",
                "wrench_mean", "sim_mean", "aero_mean", "aero_ci95",          # at the FSM origin
                "aero_body_mean", "aero_body_ci95", "aero_wing_mean", "aero_wing_ci95",
                "aero_amplitude",                                           # half peak-to-peak of the cycle avg
                "sections_peak_to_peak": {"meas", "sim", "aero"},           # the report's band-passed sections
                "phase_error_deg": {"max", "rms"},
                "speed_error_deg": [{"max", "rms"}, {...}],                 # per drive, vs constant speed
                "currents_a": [{"mean", "rms", "model_mean", "model_rms"}, {...}],
                "warnings": [...]}],
     "skipped": [{"index", "reason"}], "warnings": [...], "plots": [...]}
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rig.analysis.loads import RunLoads, StepLoads, wrench_dict


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _clean(d: dict[str, float]) -> dict[str, float | None]:
    return {k: _num(v) for k, v in d.items()}


def step_json(s: StepLoads, t_ref_ns: int) -> dict[str, Any]:
    st = s.step
    amp = 0.5 * (np.nanmax(s.aero.cycle, axis=-1) - np.nanmin(s.aero.cycle, axis=-1))
    sec = {k: wrench_dict(np.ptp(v, axis=-1)) for k, v in s.sections.items()}
    return {
        "index": st.index, "f_hz": st.f_hz, "f_measured_hz": _num(s.f_measured_hz), "phs_deg": st.phs_deg,
        "u_inf_m_s": st.u_inf_m_s, "pitch_deg": st.pitch_deg,
        "t0_s": (st.t0_ns - t_ref_ns) * 1e-9, "t1_s": (st.t1_ns - t_ref_ns) * 1e-9,
        "n_cycles": s.n_cycles, "n_sections": s.n_sections,
        "wrench_mean": wrench_dict(s.meas.mean), "sim_mean": wrench_dict(s.sim.mean),
        "aero_mean": wrench_dict(s.aero.mean), "aero_ci95": wrench_dict(s.aero.ci95),
        "aero_body_mean": wrench_dict(s.aero_body.mean), "aero_body_ci95": wrench_dict(s.aero_body.ci95),
        "aero_wing_mean": wrench_dict(s.aero_wing.mean), "aero_wing_ci95": wrench_dict(s.aero_wing.ci95),
        "aero_amplitude": wrench_dict(amp),
        "sections_peak_to_peak": sec,
        "phase_error_deg": _clean(s.phase_error_deg),
        "speed_error_deg": [_clean(d) for d in s.speed_error_deg],
        "currents_a": [_clean(d) for d in s.currents_a],
        "warnings": list(s.warnings),
    }


def run_json(r: RunLoads, confidence: float = 0.95, plots: list[str] | None = None) -> dict[str, Any]:
    t_ref = r.run.steps[0].t_start_ns if r.run.steps else 0
    return {
        "file": str(r.path), "tare_applied": r.tare_applied, "fsm_rate_hz": _num(r.fsm_rate_hz),
        "telemetry_rate_hz": _num(r.telemetry_rate_hz), "confidence": confidence,
        "steps": [step_json(s, t_ref) for s in r.steps],
        "skipped": r.skipped, "warnings": r.warnings, "plots": plots or [],
    }


def table_rows(r: RunLoads) -> list[list[str]]:
    """Rows for the console: step, f, phs, U, pitch, aero Fx/Fy/Mz ± CI, phase error max/rms, currents rms."""
    rows = []
    for s in r.steps:
        st = s.step

        def pm(i: int, fmt: str = "{:+.3f}") -> str:
            m, c = s.aero.mean[i], s.aero.ci95[i]
            return fmt.format(m) + ("" if not math.isfinite(c) else f" ± {c:.3f}")

        rows.append([str(st.index), f"{st.f_hz:g}", f"{st.phs_deg:g}",
                     "-" if st.u_inf_m_s is None else f"{st.u_inf_m_s:g}",
                     "-" if st.pitch_deg is None else f"{st.pitch_deg:g}",
                     str(s.n_cycles), pm(0), pm(1), pm(5),
                     f"{s.phase_error_deg['max']:.3f} / {s.phase_error_deg['rms']:.3f}",
                     " / ".join(f"{c['rms']:.2f}" for c in s.currents_a)])
    return rows


TABLE_HEADER = ["step", "f Hz", "phs °", "U∞ m/s", "pitch °", "cycles", "aero Fx N", "aero Fy N", "aero Mz N·m",
                "phase err max/rms °", "I rms A (1/2)"]
