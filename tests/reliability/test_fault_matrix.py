"""The fault-injection matrix of issue 8 §1 on the in-process simulated rig (virtual clock): every fault at
every moment of a short campaign. For each cell:

- every drive that can still be reached ends stopped and off: its simulator log shows ``ST`` after the last
  motion command and then ``MO=0``, nothing moves after that, and the simulated motor is off; a drive whose
  line is lost is reported (``motors_off is None`` and a shutdown problem naming it);
- nothing moves at all when start-up checks refuse;
- fault -> detection -> motors off is measured on the virtual clock; detection -> last ``MO=0`` <= 50 ms;
- the recording is a valid MCAP, or ``rig.recorder.salvage`` recovers it with the drive telemetry in it;
- the manifest says ``aborted`` with the run's reason (``finished`` only when the run did finish);
- the reason names the fault.

Moments are offsets from the first ``MO=1`` (motion start), checked against the runner's own step records in
``test_moments_fall_where_they_are_meant_to``.
"""

from __future__ import annotations

import errno
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

from drivers.elmo import codes
from rig.recorder import RunManifest, manifest_path_for, read_topics, salvage
from rig.recorder.mcap_io import FastMcapWriter
from tests.runner.test_runner_sim import make

# ramp 8 Hz/s, settle 0.2 s:      0 ─ ramp ─ 0.25 ─ settle ─ 0.45 ─ dwell ─ 1.05   (step 0: 2 Hz, 0°)
#   1.05 ─ phase move + dwell ─ 1.65                                               (step 1: 2 Hz, 7°)
#   1.65 ─ ramp ─ 1.775 ─ settle ─ 1.975 ─ dwell ─ 2.575 ─ final ramp-down ─ ~2.95  (step 2: 3 Hz, 7°)
CAMPAIGN = {
    "name": "t",
    "steps": [
        {"f_hz": 2, "phs_deg": 0, "dwell_s": 0.6},
        {"f_hz": 2, "phs_deg": 7, "dwell_s": 0.6},
        {"f_hz": 3, "phs_deg": 7, "dwell_s": 0.6},
    ],
    "ramp_hz_per_s": 8,
    "settle_s": 0.2,
}
# moment -> seconds after motion start (None: the fault is present before run(), i.e. at the start-up checks)
MOMENTS: dict[str, float | None] = {
    "startup": None,
    "ramp-up": 0.12,
    "dwell": 0.80,
    "phase step": 1.12,
    "frequency change": 1.71,
    "ramp-down": 2.75,
}
# which step-record window each moment must fall into: (step index, state after which, state before which)
MOMENT_WINDOWS = {
    "ramp-up": ((0, "start"), (0, "settled")),
    "dwell": ((0, "settled"), (0, "end")),
    "phase step": ((1, "start"), (1, "end")),
    "frequency change": ((2, "start"), (2, "settled")),
    "ramp-down": ((2, "end"), None),
}
STALL_S = 1.0  # longer than timeout_s (0.2 s) x (1 + 2 retries) of an idempotent telemetry line
DETECT_TO_OFF_MAX_NS = 50_000_000


@dataclass
class Fault:
    name: str
    reason: str  # regex the exit reason must match
    unreachable: int | None = None  # index of the drive the fault cuts off
    stalled: int | None = None  # index of the drive whose replies stall
    fsm: bool = True


FAULTS = [
    Fault("disconnect drive1", r"drive1.*(serial|disconnect|cable)|serial.*drive1", unreachable=0),
    Fault("disconnect drive2", r"drive2.*(serial|disconnect|cable)|serial.*drive2", unreachable=1),
    Fault("1% corrupted bytes", r"serial|garbl|protocol|EC \d+|refusing to start"),
    Fault("stalled reply drive1", r"drive1.*no (complete )?reply", stalled=0),
    Fault("stalled reply drive2", r"drive2.*no (complete )?reply", stalled=1),
    Fault("peak current drive1", r"drive1.*peak_current"),
    Fault("position error drive2", r"drive2.*position_error"),
    Fault("FSM over-range", r"FSM over range"),
    Fault("Ctrl-C", r"^Ctrl-C$"),
    Fault("SIGTERM", r"^SIGTERM$"),
    Fault("exception in FSM polling", r"internal error: RuntimeError: injected fault in FSM polling"),
    Fault("disk full (ENOSPC)", r"disk full|No space left"),
]

# Cells known to fail, with the reason (strict: a cell that starts to pass must be taken off this list).
# The 17 cells the first run of this matrix found (shutdown waiting for each drive in turn, the ramp-down
# without the loop's checks, an empty file left by a recorder that could not start, the start-up checks not
# reading the force sensor) pass since the runner was fixed.
XFAIL: dict[tuple[str, str], str] = {}


class Injector:
    """Arms one fault on a session/runner and remembers when it fired (virtual ns)."""

    def __init__(self, fault: Fault, runner, session, monkeypatch) -> None:
        self.fault, self.runner, self.session = fault, runner, session
        self.t_fault_ns: int | None = None
        self.flag = False
        name = fault.name
        if name == "exception in FSM polling":
            orig = runner._poll_fsm

            def poll(rec):
                if self.flag:
                    raise RuntimeError("injected fault in FSM polling")
                return orig(rec)

            monkeypatch.setattr(runner, "_poll_fsm", poll)
        elif name.startswith("disk full"):
            # every byte the recorder sends to its file goes through FastMcapWriter._write
            orig_write = FastMcapWriter._write
            inj = self

            def write(w, data):
                if inj.flag:
                    raise OSError(errno.ENOSPC, "No space left on device")
                return orig_write(w, data)

            monkeypatch.setattr(FastMcapWriter, "_write", write)

    def fire(self) -> None:
        s, name = self.session, self.fault.name
        self.t_fault_ns = s.clock.now_ns()
        if name.startswith("disconnect"):
            s.sim.links[self.fault.unreachable].disconnect()
        elif name == "1% corrupted bytes":
            for link in s.sim.links:
                link.set_faults(corrupt_prob=0.01)
        elif name.startswith("stalled reply"):
            s.sim.links[self.fault.stalled].stall(STALL_S)
        elif name.startswith("peak current"):
            s.sim.runtime.drives[0].trip(codes.MF_PEAK_CURRENT)
        elif name.startswith("position error"):
            s.sim.runtime.drives[1].trip(codes.MF_POSITION_ERROR)
        elif name == "FSM over-range":
            s.sim.plant.load_torque_nm[0] = -4.0
        elif name == "Ctrl-C":
            raise KeyboardInterrupt
        elif name == "SIGTERM":
            self.runner.request_stop("SIGTERM")
        else:
            self.flag = True

    def arm(self, moment: str) -> None:
        offset = MOMENTS[moment]
        rt = self.session.sim.runtime
        if offset is None:
            if self.fault.name == "Ctrl-C":  # a KeyboardInterrupt can only come while something runs
                t_fire = rt.t_ns + 1_000_000
                rt.add_step_hook(lambda r: self.fire() if self.t_fault_ns is None and r.t_ns >= t_fire else None)
            else:
                self.fire()
            return
        on = {}

        def hook(r):
            if self.t_fault_ns is not None:
                return
            if "t" not in on:
                if not any(d.motor_on for d in r.drives):
                    return
                on["t"] = r.t_ns
            if r.t_ns >= on["t"] + int(offset * 1e9):
                self.fire()

        rt.add_step_hook(hook)


def _cmds(d) -> list[tuple[int, str]]:
    return [(t, c.upper().strip().rstrip(";")) for t, c, _ in d.log]


def _is_motion(c: str) -> bool:
    return c == "BG" or c == "MO=1" or c.startswith("JV=")


def check_cell(fault: Fault, moment: str, inj: Injector, runner, session, result, t_detect_ns) -> dict:
    """Every criterion of the cell; returns the figures and the list of failures (empty = pass)."""
    fails: list[str] = []
    reason = result.exit_reason
    if not re.search(fault.reason, reason):
        fails.append(f"reason {reason!r} does not name the fault (/{fault.reason}/)")
    if reason == "finished":
        fails.append("the run reports 'finished' although the fault was injected")
    refused = reason.startswith("refusing to start")
    moved = any("MO=1" in [c for _, c in _cmds(d)] for d in session.sim.runtime.drives)
    t_off = []
    for i, d in enumerate(session.sim.runtime.drives):
        name = d.config.name
        cmds = _cmds(d)
        texts = [c for _, c in cmds]
        if i == fault.unreachable and inj.t_fault_ns is not None:
            if result.motors_off is not None:
                fails.append(f"{name} was cut off but motors_off = {result.motors_off} (should be None)")
            if not any(name in p for p in result.shutdown_problems):
                fails.append(f"no shutdown problem names the unreachable {name}: {result.shutdown_problems}")
            continue
        if d.motor_on:
            fails.append(f"{name} still on at the end")
        if refused:
            if "MO=1" in texts:
                fails.append(f"{name}: MO=1 although start-up was refused")
            continue
        if "MO=0" not in texts:
            fails.append(f"{name}: no MO=0 in the log")
            continue
        last_mo0 = len(texts) - 1 - texts[::-1].index("MO=0")
        before = texts[:last_mo0]
        last_motion = max((k for k, c in enumerate(before) if _is_motion(c)), default=-1)
        if "ST" not in before[last_motion + 1:]:
            fails.append(f"{name}: no ST between the last motion command and the last MO=0")
            continue
        if any(_is_motion(c) for c in texts[last_mo0 + 1:]):
            fails.append(f"{name}: a motion command after the last MO=0")
        # motors off = the first MO=0 the drive received after that ST (later ones are retries of the query)
        k_st = last_motion + 1 + before[last_motion + 1:].index("ST")
        k_off = k_st + texts[k_st:].index("MO=0")
        t_off.append(cmds[k_off][0])
    fig = {"fault": fault.name, "moment": moment, "reason": reason, "motors_off": result.motors_off,
           "problems": result.shutdown_problems}
    t_f = inj.t_fault_ns
    if t_f is None:
        fails.append("the fault never fired (the run ended before the moment)")
    if t_off and t_detect_ns is not None and not refused:
        fig["detect_to_off_ms"] = (max(t_off) - t_detect_ns) * 1e-6
        if max(t_off) - t_detect_ns > DETECT_TO_OFF_MAX_NS:
            fails.append(f"motors off {fig['detect_to_off_ms']:.1f} ms after detection (> 50 ms)")
        if t_f is not None:
            fig["fault_to_detect_ms"] = (t_detect_ns - t_f) * 1e-6
            fig["fault_to_off_ms"] = (max(t_off) - t_f) * 1e-6
    # recording
    run_file = result.run_file
    if refused or (not moved and not Path(run_file).exists()):
        # stopped before anything moved (start-up refused, or Ctrl-C during the checks): no run was started
        fig["recording"] = "none (nothing moved)"
        if moved:
            fails.append("a motor was turned on although the run never started")
        if Path(run_file).exists() or manifest_path_for(run_file).exists():
            fails.append("the run never started but a recording or manifest exists")
    else:
        try:
            topics = read_topics(run_file)
            fig["recording"] = "valid"
        except Exception as exc:  # noqa: BLE001 - a crashed file: salvage must recover it
            try:
                rep = salvage(run_file)
                topics = read_topics(rep.dst)
                fig["recording"] = f"salvaged ({rep.messages} messages)"
            except Exception as exc2:  # noqa: BLE001
                topics = {}
                fig["recording"] = "LOST"
                fails.append(f"recording invalid ({exc}) and not salvageable ({exc2})")
        if not fault.name.startswith("disk full") and "/events" not in topics:
            fails.append(f"no /events in the recording: {sorted(topics)}")
        fig["topics"] = len(topics)
        fig["telemetry_samples"] = len(topics.get("/drive1/state", {}).get("t_ns", []))
        man_p = manifest_path_for(run_file)
        try:
            man = RunManifest.load(man_p)
            if man.status != "aborted" or man.reason != reason:
                fails.append(f"manifest says {man.status}/{man.reason!r}, the run {reason!r}")
            fig["manifest"] = man.status
        except Exception as exc:  # noqa: BLE001
            fails.append(f"manifest unreadable: {exc}")
    fig["failures"] = fails
    fig["ok"] = not fails
    return fig


def run_cell(tmp_path: Path, fault: Fault, moment: str, monkeypatch) -> tuple[dict, object]:
    runner, session = make(tmp_path, CAMPAIGN, fsm=fault.fsm)
    inj = Injector(fault, runner, session, monkeypatch)
    detect = {}
    orig_shutdown = runner._shutdown

    def shutdown(rec, fault_flag, reason):
        detect["t"] = session.clock.now_ns()
        return orig_shutdown(rec, fault_flag, reason)

    runner._shutdown = shutdown
    inj.arm(moment)
    result = runner.run()
    inj.flag = False  # disk full / FSM bug over: salvage and the checks below may write and read again
    session.close()
    return check_cell(fault, moment, inj, runner, session, result, detect.get("t")), result


CELLS = [(f, m) for f in FAULTS for m in MOMENTS]


@pytest.mark.parametrize(
    "fault,moment",
    [pytest.param(f, m, id=f"{f.name}@{m}",
                  marks=[pytest.mark.xfail(strict=True, reason=XFAIL[(f.name, m)])] if (f.name, m) in XFAIL else [])
     for f, m in CELLS])
def test_fault_cell(tmp_path, monkeypatch, cell_log, fault, moment):
    fig, _ = run_cell(tmp_path, fault, moment, monkeypatch)
    fig["xfail"] = XFAIL.get((fault.name, moment))
    cell_log.append(fig)
    assert not fig["failures"], "; ".join(fig["failures"])


def test_moments_fall_where_they_are_meant_to(tmp_path):
    """The moment offsets land in the intended part of the campaign (the runner's own /step records)."""
    runner, session = make(tmp_path, CAMPAIGN)
    t_on = {}
    session.sim.runtime.add_step_hook(
        lambda r: t_on.setdefault("t", r.t_ns) if any(d.motor_on for d in r.drives) else None)
    result = runner.run()
    session.close()
    assert result.ok, result.exit_reason
    steps = read_topics(result.run_file)["/step"]
    marks = {}
    for t, idx, state in zip(steps["t_ns"], steps["index"], steps["state"]):
        marks[(int(idx), str(state))] = int(t)
    assert set(marks) >= {(0, "start"), (0, "settled"), (0, "end"), (1, "start"), (1, "end"), (2, "settled")}
    for moment, (lo, hi) in MOMENT_WINDOWS.items():
        t = t_on["t"] + int(MOMENTS[moment] * 1e9)
        assert marks[lo] < t, (moment, lo)
        if hi is not None:
            assert t < marks[hi], (moment, hi)
    # the ramp-down moment is before the motors stop (the last MO=0 of the clean run)
    t_last_mo0 = max(t for d in session.sim.runtime.drives for t, c in _cmds(d) if c == "MO=0")
    assert t_on["t"] + int(MOMENTS["ramp-down"] * 1e9) < t_last_mo0
