"""The rig tracer where it used to fail, on recordings of the simulated rig (``trace_sim.CASES``) and on the clean
recording with measurement-chain faults the simulator lacks added by the test (a gain on one wrench channel,
cross-talk between two, mains hum, a crank-zero offset):

* effects that act on each other (a DAQ delay also delays the aerodynamic load): both found, nothing invented;
* no estimate accepted at a bound or with an interval that includes zero;
* a 10 deg mount tilt (the cranks sag before the motors hold them): no channel made worse, the sag is a crank
  zero offset, not backlash;
* other axes, drives, channels and signs, half and double the single-effect suite's values, pairs;
* the shipped rig file's realistic defaults (noise, latency jitter, its own Coulomb friction and crystals);
* an unexplained residual is reported against the channel's noise floor when the library lacks the effect.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.analysis.trace_sim import CASES, RECORDED

WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")

FREQS_HZ = (1.5, 2.5, 3.5)


@pytest.fixture(scope="module")
def traced(rig_suite):
    return rig_suite[1]


def _effects(rep, name, target=None):
    return [e for e in rep["effects"] if e["name"] == name and (target is None or e["target"] == target)]


def _one(rep, name, target=None):
    mine = _effects(rep, name, target)
    assert len(mine) == 1, (name, rep["effects"], rep["why"])
    return mine[0]["parameters"]


@pytest.mark.parametrize("name", list(RECORDED))
def test_no_estimate_at_a_bound_or_with_an_interval_including_zero(traced, name):
    for e in traced[name]["effects"]:
        for k, ci in e["ci95"].items():
            v = e["parameters"][k]
            assert abs(v) > ci, (name, e)
        for k, (lo, hi) in e["bounds"].items():
            v = e["parameters"][k]
            assert lo < v < hi and min(v - lo, hi - v) > 1e-6 * max(abs(lo), abs(hi), 1.0), (name, e)


@pytest.mark.parametrize("name", ["delay_aero", "delay_aero_seed1"])
def test_delay_and_aero_load_both_found_nothing_invented(traced, name):
    rep = traced[name]
    assert _one(rep, "aero_quadratic", "fsm")["drag_n_s2"] == pytest.approx(0.02, rel=0.05)
    assert _one(rep, "daq_delay")["delay_ms"] == pytest.approx(20.0, rel=0.05)
    fsm = {e["name"] for e in rep["effects"] if e["target"] == "fsm"}
    assert fsm == {"aero_quadratic", "daq_delay"}, rep["effects"]


def test_mount_tilt_makes_no_channel_worse_and_the_sag_is_a_zero_offset(traced):
    rep = traced["tilt10"]
    for nm, ch in rep["channels"].items():
        assert ch["after"]["rms"] <= 1.02 * ch["before"]["rms"], (nm, ch)
    assert not _effects(rep, "backlash"), rep["effects"]
    zo = _effects(rep, "crank_zero_offset", "fsm")
    assert zo, rep["why"]
    # the cranks fall under the tilted gravity before the drives hold them (a fraction of a degree each way)
    p = zo[0]["parameters"]
    offs = [v for k, v in p.items() if k.startswith("offset")]
    assert all(0.05 < abs(v) < 3.0 for v in offs), p
    assert any(set(e["candidates"]) == {"backlash", "crank_zero_offset"}
               for e in rep["diagnostics"]["fsm"]["equivalent"])


@pytest.mark.parametrize("name, effect, key, target, fixed", [
    ("coulomb_axis2", "coulomb_friction", "torque_nm", "crank", {"axis": 2}),
    ("viscous_axis1", "viscous_friction", "coefficient_nms_rad", "crank", {"axis": 1}),
    ("skew_drive1_neg", "clock_skew", "ppm", "drive", {"drive": 1}),
    ("gain_ch3_neg", "sensor_gain", "fraction", "fsm", {"channel": 3}),
    ("drift_neg", "sensor_drift", "volts_per_s", "fsm", {"channel": 0}),
    ("coulomb_half", "coulomb_friction", "torque_nm", "crank", {"axis": 0}),
    ("delay_half", "daq_delay", "delay_ms", "fsm", {}),
    ("aero_half", "aero_quadratic", "drag_n_s2", "fsm", {}),
    ("delay_double", "daq_delay", "delay_ms", "fsm", {}),
    ("drift_double", "sensor_drift", "volts_per_s", "fsm", {"channel": 0}),
])
def test_other_axes_drives_channels_signs_and_half_values(traced, name, effect, key, target, fixed):
    rep = traced[name]
    true = next(e["params"] for e in CASES[name][0] if e["name"] == effect)
    p = _one(rep, effect, target)
    assert p[key] == pytest.approx(true[key], rel=0.10), (name, p)
    for k, v in fixed.items():
        assert p[k] == v
    assert {e["name"] for e in rep["effects"]} <= {effect}, rep["effects"]


def test_coulomb_and_viscous_at_half_values_are_look_alikes(traced):
    """Half the suite's Coulomb and viscous friction together: after Coulomb friction the viscous part's held-out
    gain is small and its estimate correlates with Coulomb's by more than 0.9, so it is refused as a look-alike
    (the rule that keeps a backlash from being invented beside a DAQ delay) and Coulomb friction carries its
    least-squares equivalent, c mean|w| over the campaign (equal time per step). Which of the two is fitted first
    depends on the realisation (over simulator seeds 0-2: Coulomb, Coulomb, viscous); the other way round the viscous
    estimate carries the Coulomb part's equivalent, Fc sum|w| / sum w^2, and Coulomb is the refused look-alike."""
    rep = traced["coulomb_viscous"]
    w = 2 * math.pi * np.array(FREQS_HZ)
    names = [e["name"] for e in rep["effects"]]
    if "coulomb_friction" in names:
        expected = 0.125 + 0.006 * w.mean()
        assert _one(rep, "coulomb_friction", "crank")["torque_nm"] == pytest.approx(expected, rel=0.05)
        assert "viscous_friction" not in names, rep["effects"]
        assert any("look-alike of coulomb_friction" in line for line in rep["why"]), rep["why"]
    else:
        expected = 0.006 + 0.125 * w.sum() / (w ** 2).sum()
        assert _one(rep, "viscous_friction", "crank")["coefficient_nms_rad"] == pytest.approx(expected, rel=0.05)
        assert any("look-alike of viscous_friction" in line for line in rep["why"]), rep["why"]


@pytest.mark.parametrize("name", ["gain_drift"])
def test_pairs(traced, name):
    rep = traced[name]
    for e in CASES[name][0]:
        key = next(k for k in e["params"] if k not in ("axis", "channel", "drive"))
        assert _one(rep, e["name"])[key] == pytest.approx(e["params"][key], rel=0.10), (name, rep["effects"])


def test_realistic_rig_file_finds_only_what_it_has(traced):
    """The shipped rig file's simulated rig has a 0.02 N m Coulomb friction and crystals at -10/+10 ppm; on a
    recording without added effects the tracer may name those (the friction as Coulomb or as its viscous
    look-alike, named as such), nothing else."""
    rep = traced["realistic_clean"]
    for e in rep["effects"]:
        if e["name"] == "coulomb_friction":
            assert e["parameters"]["torque_nm"] == pytest.approx(0.02, rel=0.5)
            # on three speeds the small Coulomb friction and a viscous one fit these data alike: said so
            la = e["look_alike"]
            assert la["name"] == "viscous_friction[axis=0]" and la["correlation"] >= 0.9, la
            assert any("a look-alike of viscous_friction[axis=0]" in w for w in rep["why"]), rep["why"]
        elif e["name"] == "viscous_friction":
            # or the other way round (which of the two wins depends on the realisation): then the viscous
            # estimate is the Coulomb friction's least-squares equivalent, Fc sum|w| / sum w^2 over the steps
            la = e["look_alike"]
            assert la["name"] == "coulomb_friction[axis=0]" and la["correlation"] >= 0.9, la
            w = 2 * math.pi * np.array(FREQS_HZ)
            assert e["parameters"]["coefficient_nms_rad"] == pytest.approx(0.02 * w.sum() / (w ** 2).sum(), rel=0.5)
            assert any("a look-alike of coulomb_friction[axis=0]" in w for w in rep["why"]), rep["why"]
        elif e["name"] == "clock_skew":
            assert e["parameters"]["ppm"] == pytest.approx(-10.0 if e["parameters"]["drive"] == 1 else 10.0, rel=0.5)
        else:
            pytest.fail(f"invented {e}")
    assert rep["unexplained"] == [], rep["unexplained"]


def test_realistic_rig_viscous_friction_absorbs_its_small_coulomb_look_alike(traced):
    """Added viscous friction on the realistic rig: its own 0.02 N m Coulomb friction cannot be told from viscous
    friction on this campaign (held-out gain well under the threshold), so the viscous estimate carries its
    least-squares equivalent, Fc sum|w| / sum w^2 over the campaign's crank speeds (equal time per step)."""
    rep = traced["realistic_viscous"]
    w = 2 * math.pi * np.array(FREQS_HZ)
    expected = 0.012 + 0.02 * w.sum() / (w ** 2).sum()
    assert _one(rep, "viscous_friction", "crank")["coefficient_nms_rad"] == pytest.approx(expected, rel=0.05)


# --------------------------------------------------------------------- measurement-chain faults the test adds
@pytest.fixture(scope="module")
def clean_run(rig_suite):
    return rig_suite[0]["clean"]


def _trace_with(path, wrench=None, angle=None, step_hz=None, **kw):
    from rig.analysis.run_data import load_run
    from rig.analysis.trace.recordings import model_for_recording, runs_from_recording
    from rig.analysis.trace.runs import trace_runs

    run = load_run(path)
    model = model_for_recording(run)[0]
    if wrench is not None:
        tw, w = run.wrench
        run.wrench = (tw, wrench(tw * 1e-9, w.copy()))
    runs = runs_from_recording(run, model)
    if step_hz is not None:
        runs = [r for r in runs if f"({step_hz:g} Hz," in r.name]
        assert len(runs) == 1, [r.name for r in runs]
    if angle is not None:
        for r in runs:
            r.phi_rad = r.phi_rad - np.radians(angle)[None, :]
    return trace_runs(runs, model, wrench_offsets=True, **kw)


def _gain_fz(t, w):
    w[2] *= 1.03
    return w


def _crosstalk_fz_fy(t, w):
    w[1] += 0.05 * w[2]
    return w


HUM = (0.0, 0.08, 0.03, 0.03, 0.001, 0.003)          # N, N m per channel: about 2x each channel's noise floor


def _hum(t, w):
    for j, a in enumerate(HUM):
        w[j] += a * np.sin(2 * math.pi * 50.0 * t + 0.3 * j)
    return w


def test_gain_on_one_wrench_channel(clean_run):
    p = _one(_trace_with(clean_run, _gain_fz), "channel_gain")
    assert p["channel"] == 3 and p["fraction"] == pytest.approx(0.03, rel=0.10)


def test_crosstalk_between_two_wrench_channels(clean_run):
    p = _one(_trace_with(clean_run, _crosstalk_fz_fy), "crosstalk")
    assert (p["from"], p["to"]) == (3, 2) and p["fraction"] == pytest.approx(0.05, rel=0.10)


def test_mains_hum(clean_run):
    p = _one(_trace_with(clean_run, _hum), "mains_hum")
    assert p["frequency_hz"] == 50.0
    for j, nm in enumerate(WRENCH[1:], start=1):
        assert p[f"amplitude_{nm}"] == pytest.approx(HUM[j], rel=0.10), nm


def test_crank_zero_offset_is_not_called_backlash(clean_run):
    rep = _trace_with(clean_run, angle=np.array([1.5, 0.0]))
    p = _one(rep, "crank_zero_offset", "fsm")
    assert p["axis"] == 1 and p["offset_deg"] == pytest.approx(1.5, rel=0.10)
    assert not _effects(rep, "backlash")


@pytest.mark.parametrize("step_hz, offset_deg", [(f, 1.5) for f in FREQS_HZ] + [(3.5, 3.0)])
def test_crank_zero_offset_on_one_step_alone(clean_run, step_hz, offset_deg):
    """Each step traced alone finds the offset on its crank and none on the other: on one speed the two cranks'
    offset columns are close, and the columns carry the offset's second-order change, so no linearisation
    remainder is left for the two-crank variant to take up (3 deg on the 3.5 Hz step is the hardest case)."""
    rep = _trace_with(clean_run, angle=np.array([offset_deg, 0.0]), step_hz=step_hz)
    p = _one(rep, "crank_zero_offset", "fsm")
    assert p["axis"] == 1 and p["offset_deg"] == pytest.approx(offset_deg, abs=0.03), p
    assert not _effects(rep, "backlash")


@pytest.mark.parametrize("fault, channel", [(_gain_fz, "fz"), (_crosstalk_fz_fy, "fy")])
def test_unexplained_residual_is_reported_when_the_library_lacks_the_effect(clean_run, fault, channel):
    rep = _trace_with(clean_run, fault, exclude=("channel_gain", "sensor_gain", "crosstalk"))
    assert not [e for e in rep["effects"] if e["target"] == "fsm"], rep["effects"]
    flags = {u["channel"]: u for u in rep["unexplained"]}
    assert channel in flags, rep["unexplained"]
    u = flags[channel]
    assert u["ratio"] >= 2.0
    assert u["message"] == f"unexplained residual on {channel}: {u['ratio']:.1f}x the noise floor, not in the library"
    # with the full library the same recording has nothing left unexplained
    assert _trace_with(clean_run, fault)["unexplained"] == []


def test_cli_test_recording_is_evaluated_without_refitting_and_shown(rig_suite, tmp_path):
    """Traced on one recording of viscous friction, evaluated on a second one (the realistic rig with the same
    added friction): the JSON has test.<channel>.before|after, the console shows them beside the identification
    figures."""
    import json

    from typer.testing import CliRunner

    from rig.cli import app

    paths = rig_suite[0]
    args = ["trace", paths["viscous_friction"], "--test", paths["realistic_viscous"], "--out", str(tmp_path)]
    res = CliRunner().invoke(app, args + ["--json"])
    assert res.exit_code == 0, res.output[-3000:]
    rep = json.loads(res.stdout)
    for ch in ("current_1", "current_2", "fy", "servo_error_1"):
        t = rep["test"][ch]
        assert {"relative_error_pct", "nrmse_fit_pct", "rms"} <= set(t["before"]) | set(t["after"])
    for ch in ("current_1", "current_2"):
        t = rep["test"][ch]
        assert t["after"]["relative_error_pct"] < t["before"]["relative_error_pct"], t
    assert rep["test_source"] == [paths["realistic_viscous"]]
    res = CliRunner().invoke(app, args, env={"COLUMNS": "160"})
    assert res.exit_code == 0, res.output[-3000:]
    for needle in ("viscous_friction[crank].coefficient_nms_rad", "identification", "test", "current_1",
                   "currents: added viscous_friction"):
        assert needle in res.output, (needle, res.output)
