"""Hidden-effect suite on recordings (issue 6 §4): the test records short campaigns (1.5, 2.5, 3.5 Hz) on the
simulated rig (runner + simulated drives + simulated DAQ) with one undeclared simulator effect each, then runs
`rig trace` on the MCAP. The effect's size comes from the simulator's vocabulary; the test checks that it
changes its channel's RMS by >= 20 % against a clean recording (measured here), that the tracer ranks it first,
estimates it within 10 % and lowers that channel's error, and that a clean recording gets no effect."""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from tests.analysis.trace_sim import record

# effect -> (simulator params, the parameter to estimate, the channel(s) it shows in, tracer target)
HIDDEN = {
    "coulomb_friction": ({"torque_nm": 0.25}, "torque_nm", ("current_1", "current_2"), "crank"),
    "viscous_friction": ({"coefficient_nms_rad": 0.01}, "coefficient_nms_rad", ("current_1", "current_2"), "crank"),
    "aero_quadratic": ({"drag_n_s2": 0.02}, "drag_n_s2", ("fy", "mx"), "fsm"),
    "sensor_gain": ({"fraction": 0.25, "channel": 0}, "fraction", ("fy", "fz", "mx"), "fsm"),
}
CHANNEL_INDEX = {"current_1": ("current", 0), "current_2": ("current", 1), "fx": ("wrench", 0),
                 "fy": ("wrench", 1), "fz": ("wrench", 2), "mx": ("wrench", 3), "my": ("wrench", 4),
                 "mz": ("wrench", 5)}


def _record_one(args):
    out, name, params = args
    effects = [] if name == "clean" else [{"name": name, "params": params}]
    return name, str(record(Path(out), effects, name=name))


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    out = tmp_path_factory.mktemp("hidden")
    jobs = [(str(out), "clean", {})] + [(str(out), n, p[0]) for n, p in HIDDEN.items()]
    with ProcessPoolExecutor(max_workers=2) as ex:
        return dict(ex.map(_record_one, jobs))


@pytest.fixture(scope="module")
def traced(recordings):
    from rig.analysis.trace.recordings import trace_recordings

    return {name: trace_recordings([p])[0] for name, p in recordings.items()}


def _channel_rms(path: str, channel: str) -> float:
    """RMS of the measured channel over the steps' spans (wrench: about its mean, the set-up weight is static)."""
    from rig.analysis.run_data import load_run
    from rig.analysis.trace.recordings import model_for_recording, runs_from_recording

    run = load_run(path)
    runs = runs_from_recording(run, model_for_recording(run)[0])
    kind, i = CHANNEL_INDEX[channel]
    x = np.concatenate([(r.current_a if kind == "current" else r.wrench)[:, i] for r in runs])
    if kind == "wrench":
        x = x - x.mean()
    return float(np.sqrt(np.mean(x ** 2)))


@pytest.mark.parametrize("name", list(HIDDEN))
def test_hidden_effect_changes_its_channel_by_20_percent(recordings, name):
    ch = HIDDEN[name][2][0]
    clean, hidden = _channel_rms(recordings["clean"], ch), _channel_rms(recordings[name], ch)
    assert abs(hidden / clean - 1.0) >= 0.20, (name, ch, clean, hidden)


@pytest.mark.parametrize("name", list(HIDDEN))
def test_hidden_effect_is_ranked_first_estimated_within_10_percent_and_lowers_the_error(traced, name):
    params, key, channels, target = HIDDEN[name]
    rep = traced[name]
    group = "currents" if target == "crank" else "fsm"
    assert rep["ranking"][group][0]["name"].split("[")[0] == name, rep["ranking"][group][:3]
    mine = [e for e in rep["effects"] if e["name"] == name and e["target"] == target]
    assert mine, rep["effects"]
    est = mine[0]["parameters"][key]
    assert est == pytest.approx(params[key], rel=0.10), (name, est, params[key])
    # the 95 % interval is a real interval and is not absurdly wide
    assert 0 < mine[0]["ci95"][key] < 0.5 * abs(est)
    for k, v in params.items():            # fixed parts of the hypothesis (axis, channel) match the truth
        if k != key and k in mine[0]["parameters"]:
            assert mine[0]["parameters"][k] == v
    for ch in channels:
        b, a = rep["channels"][ch]["before"], rep["channels"][ch]["after"]
        assert a["rms"] < b["rms"], (ch, b, a)
        assert a["nrmse_fit_pct"] > b["nrmse_fit_pct"]


def test_clean_recording_adds_nothing_and_finds_the_setup_weight(traced):
    from sim_backends.daq_sim import DaqSimConfig

    rep = traced["clean"]
    assert rep["effects"] == []
    for ch in rep["channels"].values():
        assert ch["after"] == ch["before"]
    # the untared sensor carries the simulated set-up's weight: fz = -m g (wing-up mounting, g = 9.81)
    m = DaqSimConfig().setup_mass_kg
    assert rep["nominal"]["setup_wrench"]["fz"] == pytest.approx(-m * 9.81, rel=0.01)


def test_cli_json_model_file_and_plot(recordings, tmp_path):
    from rig.cli import app
    from rig.model import load_params

    res = CliRunner().invoke(app, ["trace", recordings["viscous_friction"], "--json", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output[-2000:]
    rep = json.loads(res.stdout)
    assert set(rep) >= {"nominal", "effects", "channels", "model_file"}
    for e in rep["effects"]:
        assert set(e) >= {"name", "target", "parameters", "ci95"}
    assert set(rep["channels"]) == set(CHANNEL_INDEX)
    for ch in rep["channels"].values():
        assert set(ch["before"]) >= {"nrmse_fit_pct", "rms", "relative_error_pct"}
    doc = yaml.safe_load(Path(rep["model_file"]).read_text())
    c = HIDDEN["viscous_friction"][0]["coefficient_nms_rad"]
    from rig.model import RigModel

    # the extra viscous friction goes into the model's damping; the file loads as model parameters
    d0 = RigModel().d
    assert doc["model"]["damping_nms_rad"] == pytest.approx(d0 + c, abs=0.1 * c)
    load_params(rep["model_file"])
    assert all(Path(p).stat().st_size > 0 for p in rep["plots"])


def test_two_recordings_trace_together(recordings):
    from rig.analysis.trace.recordings import trace_recordings

    rep, _ = trace_recordings([recordings["coulomb_friction"], recordings["coulomb_friction"]])
    assert len(rep["runs"]) == 6
    assert rep["effects"][0]["name"] == "coulomb_friction"


@pytest.mark.parametrize("make, needle", [
    (lambda d: d / "missing.mcap", "no such file"),
    (lambda d: (d / "x.mcap").write_text("not mcap") and d / "x.mcap", "x.mcap"),
    (lambda d: (d / "x.csv").write_text("t,position,input\n") and d / "x.csv", "not a run recording"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, make, needle):
    from rig.cli import app

    p = make(tmp_path)
    res = CliRunner().invoke(app, ["trace", str(p)])
    assert res.exit_code == 2
    assert needle in res.output
    assert "Traceback" not in res.output
