"""`rig analyze` CLI: JSON keys, files written, one-line errors with exit 2 (on a Typer app of our own)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from rig.cli import analyze_cmds
from rig.recorder import RunRecorder
from tests.analysis.analyze_synth import write_run

app = typer.Typer()
analyze_cmds.register(app)


@app.command("noop")
def _noop() -> None:  # a second command keeps `analyze` a sub-command
    pass


runner = CliRunner()
AXES = {"fx", "fy", "fz", "mx", "my", "mz"}


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("cli") / "run.mcap"
    write_run(p, [(2.0, 0.0, 4.0), (2.0, 5.0, 4.0), (3.0, 5.0, 4.0)], noise=0.01,
              aero=lambda th, t: np.array([0.1, 0.2, 0, 0, 0, 0.01])[:, None] * np.ones_like(th))
    return p


def test_json_has_the_documented_keys(run_file, tmp_path):
    res = runner.invoke(app, ["analyze", str(run_file), "--json", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert len(doc["steps"]) == 3
    for s in doc["steps"]:
        for k in ("f_hz", "phs_deg", "u_inf_m_s", "pitch_deg", "wrench_mean", "aero_mean", "aero_ci95",
                  "phase_error_deg", "aero_body_mean", "aero_wing_mean", "currents_a", "n_cycles"):
            assert k in s
        for k in ("wrench_mean", "aero_mean", "aero_ci95", "aero_wing_mean"):
            assert set(s[k]) == AXES
        assert set(s["phase_error_deg"]) == {"max", "rms"}
        assert s["phase_error_deg"]["max"] >= s["phase_error_deg"]["rms"] > 0
        assert abs(s["aero_mean"]["fx"] - 0.1) <= 3 * s["aero_ci95"]["fx"] + 1e-3
    assert [(s["f_hz"], s["phs_deg"]) for s in doc["steps"]] == [(2.0, 0.0), (2.0, 5.0), (3.0, 5.0)]
    assert doc["tare_applied"] is True
    out = tmp_path / "o"
    assert json.loads((out / "analysis.json").read_text())["steps"][0]["aero_mean"] == doc["steps"][0]["aero_mean"]
    names = {p.name for p in out.glob("*.png")}
    assert {"phase_servo.png", "wrench_f2Hz.png", "wrench_f3Hz.png", "aero_vs_f_phs.png"} <= names
    assert len(doc["plots"]) == len(names)


def test_table_output(run_file):
    res = runner.invoke(app, ["analyze", str(run_file)])
    assert res.exit_code == 0, res.output
    assert "aero" in res.output


def _one_line_error(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 or lines[0].startswith("error:"), res.output
    assert "error:" in res.output
    assert "Traceback" not in res.output
    return res.output


def test_not_a_recording(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("hello, not an MCAP file\n")
    out = _one_line_error(runner.invoke(app, ["analyze", str(p)]))
    assert "notes.mcap" in out


def test_missing_file(tmp_path):
    out = _one_line_error(runner.invoke(app, ["analyze", str(tmp_path / "nope.mcap")]))
    assert "no such file" in out


def test_run_without_steps(tmp_path):
    p = tmp_path / "nosteps.mcap"
    write_run(p, [(2.0, 0.0, 3.0)], write_steps=False)
    out = _one_line_error(runner.invoke(app, ["analyze", str(p)]))
    assert "no steps" in out


def test_missing_fsm_topic(tmp_path):
    p = tmp_path / "nofsm.mcap"
    write_run(p, [(2.0, 0.0, 3.0)], write_fsm=False)
    out = _one_line_error(runner.invoke(app, ["analyze", str(p)]))
    assert "/fsm/wrench" in out


def test_recording_without_rig_metadata(tmp_path):
    p = tmp_path / "bare.mcap"
    with RunRecorder(p, metadata={"operator": "x"}, background_flush=False) as rec:
        rec.write_json("/events", 1, {"kind": "note", "message": "hi"})
    out = _one_line_error(runner.invoke(app, ["analyze", str(p)]))
    assert "rig" in out


@pytest.mark.parametrize("args, word", [(["--bins", "3"], "n_bins"), (["--tare", "maybe"], "tare"),
                                        (["--skip-s", "-1"], "skip_s"), (["--params", "/no/such.yaml"], "--params")])
def test_bad_options(run_file, args, word):
    out = _one_line_error(runner.invoke(app, ["analyze", str(run_file), *args]))
    assert word in out
