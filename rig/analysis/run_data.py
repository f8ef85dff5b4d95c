"""Loading a run recording (MCAP) into per-step arrays on one time base — shared by ``rig analyze`` and
``rig trace``.

Public API::

    from rig.analysis.run_data import load_run, RunData, StepInfo, StepData, CrankMotion, RunDataError

    run = load_run("RUN.mcap")                 # RunDataError (one line) for a non-recording / no steps / ...
    run.steps                                  # [StepInfo(index, f_hz, phs_deg, u_inf_m_s, pitch_deg,
                                               #           t_start_ns, t_settled_ns, t_end_ns, t0_ns, t1_ns, ...)]
    run.tare_applied, run.cpr, run.dirs, run.rig, run.metadata, run.warnings
    run.drive(1) -> {"t_ns": t_host_ns, "px_counts", "vx_counts_s", "iq_a"}   (sorted, duplicates dropped)
    run.phase    -> {"t_ns", "target_deg", "measured_deg", "error_deg", ...} or None
    run.wrench   -> (t_ns (n,), wrench (6, n)) or None        (/fsm/wrench as recorded: tared if the rig had one)
    motion = run.crank_motion(rest_phi, t0_ns, t1_ns, cutoff_hz)  # CrankMotion on a uniform grid
    motion.at(t_ns) -> (phi (n,2), dphi (n,2), ddphi (n,2))      # interpolated onto any times in the span
    sd = run.step_data(step, rest_phi, t_ns=None)               # StepData: the analysis span of one step

Crank angles (docs/model.md): ``phi_k = rest_phi + direction_k · px_k · 2π / counts_per_rev_k`` (the runner
sets PX = 0 at rest before the run). The drive telemetry's time is ``t_host_ns`` (the TM-mapped host time of the
drive's ``TM;`` query), not the message time (the loop tick); PX was sampled earlier (``t_px_ns``: the drive's
latest loop sample before its ``PX;`` query, 3 bytes before ``TM;``) and IQ later (``t_iq_ns``, 6 bytes after):
``run.drive(k)`` carries both (equal to ``t_ns`` in files that lack them), crank angles use ``t_px_ns`` and
currents ``t_iq_ns`` — at 57600 baud the two are ~1.6 ms apart, 2.3° of crank angle at 4 Hz.

Velocities and accelerations (zero-phase): per drive, the angle is resampled onto a uniform grid at the
telemetry rate (linear interpolation of the irregular samples), its straight-line trend (constant speed) is
removed, the remainder is low-passed forwards and backwards (Butterworth order 4, ``sosfiltfilt``, default
cut-off 8·f, capped at 0.4 of the telemetry rate), and the trend is added back. dφ/dt and d²φ/dt² are central
differences (``np.gradient``) of the smoothed angle; the trend's slope is exact. Values between grid points
are cubic-spline interpolated. A margin of up to 1 s on both sides of the span is
filtered with it so the edge transients fall outside.

Step spans: ``/step`` start/settled/end. The analysis span of a step starts at ``settled`` (after a
frequency ramp) or ``start``, and, when the phase reference moved in the step, not before ``skip_s``
(default 0.5 s) after it stopped moving (the online phase move from ``/phase`` target_deg); it ends at ``end`` (or at the last data of an
aborted run, with a warning).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline

from drivers.units import DEFAULT_COUNTS_PER_REV, TWO_PI

DRIVE_TOPICS = ("/drive1/state", "/drive2/state")
STEP_TOPIC = "/step"
PHASE_TOPIC = "/phase"
WRENCH_TOPIC = "/fsm/wrench"
EVENTS_TOPIC = "/events"
WRENCH_FIELDS = ("fx", "fy", "fz", "mx", "my", "mz")
#: a phase reference closer than this to the step's phase counts as "arrived"
PHASE_ARRIVED_DEG = 0.005


class RunDataError(ValueError):
    """The file is not a usable run recording; the message says what is missing and what to do."""


class DamagedRunError(RunDataError):
    """The recording is truncated or damaged; the message names the file and says to run ``rig salvage``."""


@dataclass(frozen=True)
class StepInfo:
    """One campaign step as recorded on ``/step``; times are host ns. ``t0_ns``..``t1_ns`` = analysis span."""

    index: int
    f_hz: float
    phs_deg: float
    u_inf_m_s: float | None
    pitch_deg: float | None
    t_start_ns: int
    t_settled_ns: int | None
    t_end_ns: int | None
    t0_ns: int
    t1_ns: int
    complete: bool
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return (self.t1_ns - self.t0_ns) * 1e-9


@dataclass(frozen=True)
class CrankMotion:
    """Smoothed crank motion on a uniform grid ``t_ns`` (m,): ``phi``/``dphi``/``ddphi`` (m, 2) rad, rad/s,
    rad/s²; ``cutoff_hz`` of the smoothing."""

    t_ns: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    cutoff_hz: float

    def at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angles, rates and accelerations (cubic splines through the grid) at ``t_ns`` (inside the grid span)."""
        ref = self.t_ns[0]
        xg = (self.t_ns - ref).astype(np.float64) * 1e-9
        x = (np.asarray(t_ns, dtype=np.int64) - ref).astype(np.float64) * 1e-9
        return (CubicSpline(xg, self.phi, axis=0)(x), CubicSpline(xg, self.dphi, axis=0)(x),
                CubicSpline(xg, self.ddphi, axis=0)(x))


@dataclass(frozen=True)
class StepData:
    """The analysis span of one step on the FSM time base (or the telemetry's when there is no FSM).

    ``t_ns`` (n,), ``t_s`` (n,) from the span start; ``wrench`` (6, n) as recorded or None; ``phi``/``dphi``/
    ``ddphi`` (n, 2) crank motion at those times; ``current_a`` (n, 2) drive currents (linear interpolation);
    ``fs_hz`` sample rate of ``t_ns``; ``telemetry`` per drive: raw samples in the span.
    """

    step: StepInfo
    t_ns: np.ndarray
    t_s: np.ndarray
    fs_hz: float
    wrench: np.ndarray | None
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    current_a: np.ndarray
    telemetry: list[dict[str, np.ndarray]]
    phase: dict[str, np.ndarray] | None


def _first(v) -> Any:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else v


def _opt_float(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(x) else x


def _sorted_unique(t: np.ndarray, cols: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate(([True], np.diff(t) > 0)) if t.size else np.zeros(0, bool)
    return t[keep], {k: np.asarray(v)[order][keep] for k, v in cols.items()}


def recorded_model_params(rig: dict[str, Any], warnings: list[str]) -> str | None:
    """The recorded rig config's (``rig``) ``model_params`` file when it is on this machine, else None (the
    built-in model), with a warning added to ``warnings`` when the rig named one that is not here."""
    mp = rig.get("model_params")
    if not mp:
        return None
    if Path(mp).is_file():
        return str(mp)
    warnings.append(f"the recorded rig's model_params {mp} is not on this machine: using the default model "
                    f"(give --params)")
    return None


class RunData:
    """A loaded run recording (see the module docstring)."""

    def __init__(self, path: Path, metadata: dict[str, Any], topics: dict[str, dict[str, np.ndarray]],
                 skip_s: float = 0.5):
        self.path = path
        self.metadata = metadata
        self.topics = topics
        self.warnings: list[str] = []
        rig = metadata.get("rig") if isinstance(metadata.get("rig"), dict) else {}
        self.rig: dict[str, Any] = rig
        drives = rig.get("drives") or [{}, {}]
        self.cpr = [float(d.get("counts_per_rev", DEFAULT_COUNTS_PER_REV)) for d in drives[:2]]
        self.dirs = [int(d.get("direction", 1)) for d in drives[:2]]
        self._drive_cache: dict[int, dict[str, np.ndarray]] = {}
        self.phase = self._load_phase()
        self.wrench = self._load_wrench()
        self.tare_applied = self._tare_applied()
        self.skip_s = skip_s
        self.steps = self._load_steps(skip_s)

    # ---------------------------------------------------------------- topics
    def drive(self, k: int) -> dict[str, np.ndarray]:
        """Telemetry of drive ``k`` (1 or 2) by ``t_host_ns`` (key ``t_ns``), sorted, duplicate times dropped."""
        if k not in self._drive_cache:
            raw = self.topics[DRIVE_TOPICS[k - 1]]
            t = np.asarray(raw.get("t_host_ns", raw["t_ns"]), dtype=np.int64)
            cols = {n: np.asarray(raw[n], dtype=np.float64) for n in ("px_counts", "vx_counts_s", "iq_a") if n in raw}
            for n in ("t_px_ns", "t_iq_ns"):  # when the drive sampled PX / read IQ (not in every recording)
                if n in raw:
                    cols[n] = np.asarray(raw[n], dtype=np.int64)
            t, cols = _sorted_unique(t, cols)
            for n in ("t_px_ns", "t_iq_ns"):
                if n not in cols or t.size == 0 or not np.all(cols[n] > 0):
                    cols[n] = t  # not recorded (older files, the identification run): the TM-mapped time
            self._drive_cache[k] = {"t_ns": t, **cols}
        return self._drive_cache[k]

    def _load_phase(self) -> dict[str, np.ndarray] | None:
        p = self.topics.get(PHASE_TOPIC)
        if p is None or p["t_ns"].size == 0:
            return None
        t, cols = _sorted_unique(np.asarray(p["t_ns"], np.int64), {k: v for k, v in p.items() if k != "t_ns"})
        return {"t_ns": t, **cols}

    def _load_wrench(self) -> tuple[np.ndarray, np.ndarray] | None:
        w = self.topics.get(WRENCH_TOPIC)
        if w is None or w["t_ns"].size == 0:
            return None
        t, cols = _sorted_unique(np.asarray(w["t_ns"], np.int64), {k: w[k] for k in WRENCH_FIELDS})
        return t, np.stack([np.asarray(cols[k], dtype=np.float64) for k in WRENCH_FIELDS])

    def _tare_applied(self) -> bool:
        fsm = self.rig.get("fsm") or {}
        if fsm.get("tare") in (None, ""):
            return False
        ev = self.topics.get(EVENTS_TOPIC)
        if ev is not None and "message" in ev:
            if any("no tare" in str(m) for m in ev["message"]):
                return False
        return True

    @property
    def fsm_rate_hz(self) -> float | None:
        if self.wrench is None or self.wrench[0].size < 2:
            return None
        return float(1e9 / np.median(np.diff(self.wrench[0])))

    @property
    def telemetry_rate_hz(self) -> float:
        """The drives' telemetry rate over the steps' analysis spans, the data the analyses resample: the loop's
        period depends on what its lines carry (a ramp's ticks set and read back a new JV on both drives), so the
        ramps between the steps and to rest do not move it. The whole record before the steps are known."""
        t = self.drive(1)["t_ns"]
        if t.size < 2:
            return float("nan")
        dt = np.diff(t)
        inside = np.zeros(dt.size, bool)
        for s in getattr(self, "steps", None) or ():
            inside |= (t[:-1] >= s.t0_ns) & (t[1:] <= s.t1_ns)
        return float(1e9 / np.median(dt[inside] if inside.sum() >= 2 else dt))

    # ---------------------------------------------------------------- steps
    def _load_steps(self, skip_s: float) -> list[StepInfo]:
        st = self.topics[STEP_TOPIC]
        n = st["t_ns"].size
        by_index: dict[int, dict[str, Any]] = {}
        order: list[int] = []
        for i in range(n):
            idx = int(st["index"][i])
            state = str(st["state"][i])
            rec = by_index.get(idx)
            if state == "start" or rec is None:
                if idx not in by_index:
                    order.append(idx)
                params = st["parameters"][i] if "parameters" in st else None
                rec = {"start": int(st["t_ns"][i]), "settled": None, "end": None,
                       "f": float(st["frequency_hz"][i]), "phs": float(st["phase_deg"][i]),
                       "u": _opt_float(st["wind_m_s"][i]) if "wind_m_s" in st else None,
                       "pitch": _opt_float(st["pitch_deg"][i]) if "pitch_deg" in st else None,
                       "params": params if isinstance(params, dict) else {}}
                by_index[idx] = rec
            if state in ("settled", "end"):
                rec[state] = int(st["t_ns"][i])
        if not by_index:
            raise RunDataError(f"{self.path}: the recording has no steps (/step is empty); it is not a campaign run "
                               f"or it stopped before the first step")
        t_last = max(int(self.drive(1)["t_ns"][-1]) if self.drive(1)["t_ns"].size else 0,
                     int(self.wrench[0][-1]) if self.wrench is not None else 0)
        steps = []
        prev_phs: float | None = None
        for idx in order:
            r = by_index[idx]
            base = r["settled"] if r["settled"] is not None else r["start"]
            t_end = r["end"]
            complete = t_end is not None
            t1 = t_end if complete else t_last
            if not complete:
                self.warnings.append(f"step {idx} has no end (aborted run?): analysed up to the last sample")
            t_arrive = self._phase_arrival_ns(r["start"], t1, r["phs"])
            if t_arrive is None and prev_phs is not None and r["phs"] != prev_phs:
                t_arrive = r["start"]   # the reference jumped at the step start
            prev_phs = r["phs"]
            t0 = base if t_arrive is None else max(base, t_arrive + int(skip_s * 1e9))
            u = r["u"] if r["u"] is not None else _opt_float(r["params"].get("u_inf_m_s"))
            pitch = r["pitch"] if r["pitch"] is not None else _opt_float(r["params"].get("pitch_deg"))
            steps.append(StepInfo(index=idx, f_hz=r["f"], phs_deg=r["phs"], u_inf_m_s=u, pitch_deg=pitch,
                                  t_start_ns=r["start"], t_settled_ns=r["settled"], t_end_ns=t_end,
                                  t0_ns=int(t0), t1_ns=int(t1), complete=complete, parameters=r["params"]))
        return steps

    def _phase_arrival_ns(self, t_start: int, t_end: int, phs_deg: float) -> int | None:
        """Last time in the step at which the phase reference was still moving towards ``phs_deg`` (None: it
        did not move; without /phase every step counts as a phase change at its start)."""
        if self.phase is None or "target_deg" not in self.phase:
            return t_start
        t = self.phase["t_ns"]
        sel = (t >= t_start) & (t <= t_end)
        if not sel.any():
            return None
        moving = np.abs(self.phase["target_deg"][sel] - phs_deg) > PHASE_ARRIVED_DEG
        arrived = np.nonzero(~moving)[0]
        if arrived.size == 0:
            self.warnings.append(f"the phase reference never reached {phs_deg:g}° in the step starting at "
                                 f"{t_start * 1e-9:.3f} s")
            return t_end
        before = np.nonzero(moving[: arrived[-1]])[0]   # moving samples before the last arrived one
        return None if before.size == 0 else int(t[sel][before[-1]])

    # ---------------------------------------------------------------- motion
    def crank_angles(self, rest_phi: float, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns, phi_k rad) of drive ``k`` (1 or 2): ``rest_phi + direction·px·2π/cpr``, at the host time of
        the drive's loop sample that PX reports (``t_px_ns``)."""
        d = self.drive(k)
        return d["t_px_ns"], rest_phi + self.dirs[k - 1] * d["px_counts"] * (TWO_PI / self.cpr[k - 1])

    def crank_motion(self, rest_phi: float, t0_ns: int, t1_ns: int, cutoff_hz: float,
                     margin_s: float = 1.0) -> CrankMotion:
        """Zero-phase smoothed crank angles, rates, accelerations over [t0, t1] (+ margin), uniform grid."""
        fs = self.telemetry_rate_hz
        if not math.isfinite(fs) or fs <= 0:
            raise RunDataError(f"{self.path}: drive telemetry has fewer than 2 samples")
        margin = int(margin_s * 1e9)
        ta, tb = [], []
        for k in (1, 2):
            t = self.drive(k)["t_ns"]
            ta.append(t[0])
            tb.append(t[-1])
        lo = max(max(ta), t0_ns - margin)
        hi = min(min(tb), t1_ns + margin)
        if hi - lo < 4e9 / fs:
            raise RunDataError(f"{self.path}: no drive telemetry covers {t0_ns * 1e-9:.3f}..{t1_ns * 1e-9:.3f} s")
        dt_ns = 1e9 / fs
        m = int((hi - lo) // dt_ns) + 1
        grid = lo + np.round(np.arange(m) * dt_ns).astype(np.int64)
        x = (grid - lo).astype(np.float64) * 1e-9
        fc = min(cutoff_hz, 0.4 * fs)
        sos = signal.butter(4, fc, btype="lowpass", fs=fs, output="sos")
        phi = np.empty((m, 2))
        dphi = np.empty((m, 2))
        ddphi = np.empty((m, 2))
        for k in (1, 2):
            t, a = self.crank_angles(rest_phi, k)
            xa = (t - lo).astype(np.float64) * 1e-9
            ag = np.interp(x, xa, a)
            slope, icpt = np.polyfit(x, ag, 1)
            trend = icpt + slope * x
            r = ag - trend
            if m > 3 * (2 * sos.shape[0] + 1) + 1:
                r = signal.sosfiltfilt(sos, r, padtype="odd", padlen=min(m - 1, int(3 * fs / fc) + 1))
            dt = 1.0 / fs
            dr = np.gradient(r, dt)
            phi[:, k - 1] = trend + r
            dphi[:, k - 1] = slope + dr
            ddphi[:, k - 1] = np.gradient(dr, dt)
        return CrankMotion(grid, phi, dphi, ddphi, fc)

    def step_data(self, step: StepInfo, rest_phi: float, cutoff_hz: float | None = None) -> StepData:
        """The analysis span of ``step`` on the FSM time base (telemetry's when the run has no FSM)."""
        fc = cutoff_hz if cutoff_hz is not None else 8.0 * max(step.f_hz, 0.25)
        if self.wrench is not None:
            tw, w = self.wrench
            sel = (tw >= step.t0_ns) & (tw <= step.t1_ns)
            t = tw[sel]
            wr = w[:, sel]
            fs = self.fsm_rate_hz
        else:
            t1 = self.drive(1)["t_ns"]
            t = t1[(t1 >= step.t0_ns) & (t1 <= step.t1_ns)]
            wr = None
            fs = self.telemetry_rate_hz
        if t.size < 16:
            raise RunDataError(f"{self.path}: step {step.index} has only {t.size} samples in its analysis span "
                               f"({step.duration_s:.2f} s after the phase move)")
        motion = self.crank_motion(rest_phi, int(t[0]), int(t[-1]), fc)
        inside = (t >= motion.t_ns[0]) & (t <= motion.t_ns[-1])
        t, wr = t[inside], (wr[:, inside] if wr is not None else None)
        phi, dphi, ddphi = motion.at(t)
        cur = np.empty((t.size, 2))
        tel = []
        for k in (1, 2):
            d = self.drive(k)
            ref = d["t_ns"][0]
            cur[:, k - 1] = np.interp((t - ref).astype(np.float64), (d["t_iq_ns"] - ref).astype(np.float64), d["iq_a"])
            s = (d["t_ns"] >= step.t0_ns) & (d["t_ns"] <= step.t1_ns)
            tel.append({key: v[s] for key, v in d.items()})
        ph = None
        if self.phase is not None:
            s = (self.phase["t_ns"] >= step.t0_ns) & (self.phase["t_ns"] <= step.t1_ns)
            ph = {key: v[s] for key, v in self.phase.items()}
        return StepData(step=step, t_ns=t, t_s=(t - t[0]).astype(np.float64) * 1e-9, fs_hz=fs, wrench=wr,
                        phi=phi, dphi=dphi, ddphi=ddphi, current_a=cur, telemetry=tel, phase=ph)


def _topics_in(path: Path) -> set[str] | None:
    """Topics of an indexed MCAP from its summary (None when it cannot be read that way)."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        return None if summary is None else {ch.topic for ch in summary.channels.values()}
    except Exception:  # noqa: BLE001 - read_topics gives the precise error
        return None


def recording_parts(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """The recordings to analyse together, in order: a run directory (the parts its ``run.json`` lists, else its
    ``part-*.mcap``), or the files as given (one run, or the parts of a resumed run). In a run directory, a part
    that did not finish (no footer) is read from its salvaged copy (``rig salvage``) when there is one."""
    from rig.recorder import RecorderError, check_recording, default_output

    items = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not items:
        raise RunDataError("give a run recording (RUN.mcap), the parts of a run, or a run directory")
    out: list[Path] = []
    for item in items:
        if not item.is_dir():
            out.append(item)
            continue
        try:
            names = json.loads((item / "run.json").read_text()).get("parts") or []
        except (OSError, ValueError, AttributeError):
            names = []
        files = [item / n for n in names] or sorted(item.glob("part-*.mcap"))
        files = [f for f in files if not f.name.endswith(".salvaged.mcap")]
        if not files:
            raise RunDataError(f"{item}: a directory without run recordings (part-*.mcap); give RUN.mcap files "
                               f"or a run directory of `rig run`")
        for f in files:
            salvaged = default_output(f)
            try:
                check_recording(f)
            except RecorderError:
                if salvaged.is_file():
                    f = salvaged
            out.append(f)
    return out


def load_run(path: str | Path, skip_s: float = 0.5, require_fsm: bool = False) -> RunData:
    """Open a run recording. Raises :class:`RunDataError` with one line naming what is wrong
    (:class:`DamagedRunError` for a truncated or damaged file, naming `rig salvage FILE`)."""
    from rig.recorder import (
        METADATA_NAME,
        RecorderError,
        RecordingDamagedError,
        check_recording,
        read_front_metadata,
        read_metadata,
        read_topics,
    )

    p = Path(path)
    if not p.exists():
        raise RunDataError(f"{p}: no such file")
    if not p.is_file():
        raise RunDataError(f"{p}: not a file; give a run recording RUN.mcap")
    if not 0 <= skip_s <= 60:
        raise RunDataError(f"skip_s must be within 0..60 s, got {skip_s}")
    try:
        check_recording(p)
        # the rig record is right after the header: read from the front (read_metadata walks the whole file)
        front = read_front_metadata(p, METADATA_NAME)
        meta = {METADATA_NAME: front} if front is not None else read_metadata(p)
        present = _topics_in(p)
        if present is None:
            topics = read_topics(p)
        else:
            wanted = [t for t in (STEP_TOPIC, *DRIVE_TOPICS, PHASE_TOPIC, WRENCH_TOPIC, EVENTS_TOPIC) if t in present]
            topics = read_topics(p, wanted)
    except RecordingDamagedError as exc:
        raise DamagedRunError(str(exc)) from None
    except RecorderError as exc:
        raise RunDataError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - anything the mcap reader throws on a foreign file
        raise RunDataError(f"{p}: not a run recording (MCAP) ({type(exc).__name__}: {exc})") from None
    run_meta = meta.get("rig")
    if not isinstance(run_meta, dict) or not isinstance(run_meta.get("rig"), dict):
        raise RunDataError(f"{p}: not a run recording: no 'rig' metadata with the rig configuration "
                           f"(record runs with `rig run` / `rig demo`)")
    missing = [t for t in (STEP_TOPIC, *DRIVE_TOPICS) if t not in topics or topics[t]["t_ns"].size == 0]
    if STEP_TOPIC in missing:
        raise RunDataError(f"{p}: the recording has no steps (/step is empty); it is not a campaign run or it "
                           f"stopped before the first step")
    if require_fsm and (WRENCH_TOPIC not in topics or topics[WRENCH_TOPIC]["t_ns"].size == 0):
        missing.append(WRENCH_TOPIC)
    if missing:
        raise RunDataError(f"{p}: missing topic(s) {', '.join(missing)}; the file has {', '.join(sorted(topics))}")
    for t in DRIVE_TOPICS:
        need = {"px_counts", "iq_a"} - set(topics[t])
        if need:
            raise RunDataError(f"{p}: topic {t} lacks field(s) {sorted(need)}")
    return RunData(p, run_meta, topics, skip_s=skip_s)
