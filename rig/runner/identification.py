"""The open-loop current-mode identification run (report §4, App. 6): ``rig run identification_chirp.yaml``.

Sequence (both drives): MO=0, UM=1, MO=1, TC=0; an optional in-phase current pulse (the "small initial
deflection"); then every ``sample_time_s`` one line per drive ``TC=i;PX;IQ;TM;`` (the new current and a batched
read of the same instant, both drives written back to back: one round trip per tick); limits checked on every
sample (|IQ| and the crank deflection from the start); on every exit ``TC=0;ST;MO=0;`` on both drives (MO=0
alone once more when that line failed), MO read back, the unit mode the drive had restored, the recording closed.

Recording (the same conventions as a campaign run): ``/drive1/state``, ``/drive2/state`` (rig.DriveState:
t_host_ns = mid-transaction host time, tm_us, px_counts, vx_counts_s = 0 (VX is not read, to keep the line short),
iq_a, t_write_ns, t_done_ns), ``/identification/command`` (the TC values sent), ``/events`` (run_start, warning,
stop), metadata with the resolved rig config, the identification spec, git commit and package versions.

On the simulated rig the mounting of the spec is imposed by building the session with model parameters whose
``mounting`` is the spec's (``open_session`` has no mounting option): the resolved parameters are written next to
the recording (``<run>.model_params.yaml``) and named in the metadata. On hardware the operator mounts the rig.
"""

from __future__ import annotations

import math
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from drivers.elmo import ElmoDrive, ElmoException
from drivers.elmo.drive import transact_concurrently
from drivers.elmo.protocol import Command
from drivers.units import deg_to_counts
from rig.control.signals import Signal, signal_a
from rig.runner.stop import all_off, stop_both

PULSE_S = 0.2  # duration of the initial-deflection pulse


class IdentificationSpecError(ValueError):
    """The identification file is invalid; ``problems`` name the fields and the allowed ranges."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: invalid: " + "; ".join(problems))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class IdentLimits(_Model):
    max_current_a: float = Field(0.5, gt=0.0, le=5.0)
    max_deflection_deg: float = Field(30.0, gt=0.0, le=90.0)


class SignalPair(_Model):
    drive1: Signal
    drive2: Signal


class DampingJog(_Model):
    speeds_rad_s: list[float] = Field(default_factory=list)
    seconds_each: float = Field(5.0, gt=0.0, le=60.0)


class IdentificationSpec(_Model):
    description: str = ""
    mounting: Literal["wing_up", "upside_down"] = "upside_down"
    unit_mode: Literal[1] = 1
    sample_time_s: float = Field(0.01, ge=0.002, le=0.1)
    duration_s: float = Field(60.0, gt=0.0, le=600.0)
    initial_deflection_deg: float = Field(0.0, ge=0.0, le=10.0)
    limits: IdentLimits = Field(default_factory=IdentLimits)
    signals: SignalPair
    alternative_signals: Optional[SignalPair] = None
    signal_set: Literal["signals", "alternative_signals"] = "signals"
    """Which pair ``rig run`` sends (``alternative_signals``: the report's multisine 6-10 Hz, upper modes only)."""
    damping_jog: Optional[DampingJog] = None
    record: list[str] = Field(default_factory=lambda: ["/drive1/state", "/drive2/state"])
    analysis: dict = Field(default_factory=dict)
    output_dir: str = "runs"
    name: str = "identification"


def parse_identification(data: dict, source: str = "identification") -> IdentificationSpec:
    try:
        spec = IdentificationSpec.model_validate(data)
    except ValidationError as exc:
        probs = []
        for e in exc.errors():
            loc = ".".join(str(x) for x in e["loc"] if not str(x).startswith(("chirp", "multisine")))
            probs.append(f"identification.{loc}: {e['msg']}" + (f" (got {e['input']!r})" if "input" in e and
                                                                  not isinstance(e["input"], dict) else ""))
        raise IdentificationSpecError(source, probs) from None
    if spec.signal_set == "alternative_signals" and spec.alternative_signals is None:
        raise IdentificationSpecError(source, ["identification.signal_set: 'alternative_signals' but no "
                                               "alternative_signals are given"])
    return spec


def load_identification(path: str | Path) -> IdentificationSpec | None:
    """The spec under the file's ``identification:`` key, or None when the file has no such key."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise IdentificationSpecError(str(path), [f"cannot read: {exc}"]) from None
    if not isinstance(data, dict) or "identification" not in data:
        return None
    if not isinstance(data["identification"], dict):
        raise IdentificationSpecError(str(path), ["identification: must be a mapping"])
    return parse_identification(data["identification"], str(path))


def command_currents_a(spec: IdentificationSpec, alternative: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (n,), currents (n, 2) [A]) the run sends, one row per sample period."""
    alternative = alternative or spec.signal_set == "alternative_signals"
    pair = spec.alternative_signals if alternative and spec.alternative_signals else spec.signals
    t = np.arange(int(round(spec.duration_s / spec.sample_time_s))) * spec.sample_time_s
    u = np.column_stack([signal_a(t, pair.drive1, spec.duration_s), signal_a(t, pair.drive2, spec.duration_s)])
    return t, u


def deflection_pulse_a(spec: IdentificationSpec, params) -> float:
    """In-phase current held for PULSE_S to move both cranks by about ``initial_deflection_deg``.

    Between its two real poles the in-phase motion is damping-dominated (speed ~ km i eta I / d), so
    i = d * deflection / (km i eta * PULSE_S). Friction the model lacks makes the real deflection smaller."""
    if spec.initial_deflection_deg <= 0:
        return 0.0
    i = params.damping_nms_rad * math.radians(spec.initial_deflection_deg) / (params.motor.torque_per_amp_nm_a
                                                                             * PULSE_S)
    return float(min(i, spec.limits.max_current_a * 0.9))


@dataclass
class IdentRunResult:
    run_file: Path
    exit_reason: str
    ok: bool
    motors_off: bool | None
    n_samples: int
    duration_s: float
    shutdown_problems: list[str] = field(default_factory=list)
    max_abs_current_a: float = 0.0
    max_deflection_deg: float = 0.0

    def as_dict(self) -> dict:
        return {"run_file": str(self.run_file), "exit_reason": self.exit_reason, "ok": self.ok,
                "motors_off": self.motors_off, "n_samples": self.n_samples, "duration_s": self.duration_s,
                "max_abs_current_a": self.max_abs_current_a, "max_deflection_deg": self.max_deflection_deg,
                "shutdown_problems": self.shutdown_problems}


class _Abort(Exception):
    pass


def sim_config_for(cfg, spec: IdentificationSpec, params_file: Path):
    """The rig config with model parameters of the spec's mounting (simulated rig only), and those params."""
    from rig.model import load_params

    params = load_params(cfg.model_params).with_changes({"mounting": spec.mounting})
    params_file.write_text(yaml.safe_dump(params.model_dump(mode="json"), sort_keys=False))
    return cfg.model_copy(update={"model_params": params_file}), params


def run_identification(session, spec: IdentificationSpec, run_file: str | Path, *, params=None,
                       alternative: bool = False, metadata: dict | None = None) -> IdentRunResult:
    """Run the experiment on an open session (``rig.runner.session.open_session``); never raises for a rig
    problem: the reason is in the result and the motors end off."""
    from rig.model import load_params
    from rig.recorder import ProtoLayout, RunRecorder
    from rig.runner.runner import provenance

    clock = session.clock
    drives: list[ElmoDrive] = session.drives
    params = params or load_params(session.config.model_params)
    run_file = Path(run_file)
    _, u_cmd = command_currents_a(spec, alternative)
    pulse_a = deflection_pulse_a(spec, params)
    n_pulse = int(round(PULSE_S / spec.sample_time_s)) if pulse_a > 0 else 0
    n_settle = n_pulse  # as long again with TC = 0: the released cranks swing back (the free response)
    u_all = np.vstack([np.full((n_pulse, 2), pulse_a), np.zeros((n_settle, 2)), u_cmd])
    max_dev_counts = [deg_to_counts(spec.limits.max_deflection_deg, dc.counts_per_rev) for dc in session.config.drives]
    meta = {
        "rig": session.config.model_dump(mode="json"),
        "campaign": {"name": spec.name, "kind": "identification"},
        "identification": spec.model_dump(mode="json"),
        "signals_used": ("alternative_signals" if (alternative or spec.signal_set == "alternative_signals")
                         and spec.alternative_signals else "signals"),
        "model_params_mounting": params.mounting,
        **provenance(clock),
        **(metadata or {}),
    }
    rec = None
    reason, fault = "finished", False
    n_done = 0
    i_max = 0.0
    dev_max_deg = 0.0
    um_before: list[int | None] = [None] * len(drives)
    t0 = clock.now_ns()
    stopping = [False]

    def _on_sigterm(*_):  # SIGTERM ends the run like a limit; ignored once the shutdown has begun
        if not stopping[0]:
            raise _Abort("SIGTERM")

    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        rec = RunRecorder(run_file, metadata=meta, clock=clock)
        rec.add_proto_topic("/identification/command", ProtoLayout("rig.IdentCommand",
                                                                   [("tc1_a", "double"), ("tc2_a", "double")]))
        rec.write_json("/events", clock.now_ns(), {"kind": "run_start", "level": "info",
                                                   "message": f"identification: {spec.duration_s} s, UM=1"})
        for i, d in enumerate(drives):
            d.motor_off()
            um_before[i] = d.unit_mode()
            d.set_unit_mode(spec.unit_mode)
        for d in drives:
            d.motor_on()
        for d in drives:
            d.set("TC", 0.0)
        px0 = [d.query_int("PX") for d in drives]
        ts_ns = int(round(spec.sample_time_s * 1e9))
        t_next = clock.now_ns()
        for k in range(u_all.shape[0]):
            clock.sleep_until_ns(t_next)
            t_next += ts_ns
            cur = [float(u_all[k, 0]), float(u_all[k, 1])]
            t_now = clock.now_ns()
            res = transact_concurrently([(d, [Command("TC", None, round(c, 4)), Command("PX"), Command("IQ"),
                                              Command("TM")]) for d, c in zip(drives, cur)])
            for i, r in enumerate(res):
                if isinstance(r, ElmoException):
                    raise _Abort(f"{drives[i].name}: {r}")
            rec.write_sample("/identification/command", t_now, tc1_a=cur[0], tc2_a=cur[1])
            for i, r in enumerate(res):
                px, iq = int(r["PX"]), float(r["IQ"])
                t_host = (r.t_write_ns + r.t_done_ns) // 2
                rec.write_sample(f"/drive{i + 1}/state", t_host, t_host_ns=t_host, tm_us=int(r["TM"]),
                                 px_counts=px, vx_counts_s=0.0, iq_a=iq, t_write_ns=r.t_write_ns,
                                 t_done_ns=r.t_done_ns, t_px_ns=0, t_iq_ns=0)
                i_max = max(i_max, abs(iq))
                dev = abs(px - px0[i])
                dev_max_deg = max(dev_max_deg, dev / max_dev_counts[i] * spec.limits.max_deflection_deg)
                if abs(iq) > spec.limits.max_current_a:
                    raise _Abort(f"limit: {drives[i].name} |IQ| = {abs(iq):.3f} A > limits.max_current_a = "
                                 f"{spec.limits.max_current_a} A")
                if dev > max_dev_counts[i]:
                    raise _Abort(f"limit: {drives[i].name} deflection {dev / max_dev_counts[i] * spec.limits.max_deflection_deg:.1f} deg > "
                                 f"limits.max_deflection_deg = {spec.limits.max_deflection_deg} deg")
            n_done += 1
    except _Abort as exc:
        reason, fault = str(exc), True
    except ElmoException as exc:
        reason, fault = f"drive error: {exc}", True
    except KeyboardInterrupt:
        reason, fault = "Ctrl-C", False
    except Exception as exc:  # noqa: BLE001 - any bug still ends with the motors off
        reason, fault = f"internal error: {type(exc).__name__}: {exc}", True
    stopping[0] = True
    try:
        problems, motors_off = shutdown(drives, um_before)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    if rec is not None:
        try:
            rec.write_json("/events", clock.now_ns(), {"kind": "stop", "level": "error" if fault else "info",
                                                       "message": reason,
                                                       "data": {"motors_off": motors_off, "problems": problems}})
            rec.close()
        except Exception as exc:  # noqa: BLE001
            problems.append(f"closing the recording failed: {exc}")
    return IdentRunResult(run_file, reason, reason == "finished" and not problems, motors_off, n_done,
                          (clock.now_ns() - t0) * 1e-9, problems, i_max, dev_max_deg)


def shutdown(drives: list[ElmoDrive], um_before: list[int | None]) -> tuple[list[str], bool | None]:
    """``TC=0;ST;MO=0;`` on both drives back to back (rig/runner/stop.py); UM restored where MO reads 0."""
    problems, off = stop_both(drives, first=[Command("TC", None, 0.0)], end_partial=False)
    for d, um, is_off in zip(drives, um_before, off):
        if is_off is None:
            problems.append(f"{d.name}: cannot confirm MO=0")
        elif is_off and um is not None and um != 1:
            try:
                d.set_unit_mode(um)
            except ElmoException as exc:
                problems.append(f"{d.name}: cannot restore UM={um}: {exc}")
    return problems, all_off(off)


def execute(spec: IdentificationSpec, cfg, out_dir: str | Path, *, sim_effects: list[str] | None = None,
            sim_truth: str | None = None, alternative: bool = False) -> IdentRunResult:
    """Open the rig of ``cfg`` (simulated: with the spec's mounting), run, close. ``out_dir`` gets
    ``identification.mcap`` (``identification-N.mcap`` when that exists)."""
    from rig.model import load_params
    from rig.runner.session import open_session

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_file = out / "identification.mcap"
    n = 1
    while run_file.exists():
        n += 1
        run_file = out / f"identification-{n}.mcap"
    extra: dict = {}
    from rig.model import ModelParamsError
    from rig.runner.session import SessionError

    try:
        if cfg.backend == "sim":
            pfile = run_file.with_suffix(".model_params.yaml")
            cfg, params = sim_config_for(cfg, spec, pfile)
            extra["sim_model_params_file"] = str(pfile)
        else:
            params = load_params(cfg.model_params)
    except (ModelParamsError, OSError) as exc:
        raise SessionError(f"model_params: {exc}") from None
    session = open_session(cfg, sim_effects=sim_effects, sim_truth=sim_truth)
    try:
        result = run_identification(session, spec, run_file, params=params, alternative=alternative,
                                    metadata=extra)
    finally:
        result_problems = session.close()
    result.shutdown_problems += result_problems
    result.ok = result.ok and not result_problems
    return result
