"""``rig design pid`` through CliRunner on our own small Typer app."""

import json

import pytest
import typer
from typer.testing import CliRunner

from rig.cli.control_cmds import register

app = typer.Typer()
register(app)
runner = CliRunner()


def test_design_pid_json_keys_and_plot(tmp_path):
    png = tmp_path / "loop.png"
    r = runner.invoke(app, ["design", "pid", "--json", "--plot", str(png)])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert set(d["pid"]) == {"kp", "ki", "kd", "tau"}
    assert set(d["drive"]) == {"KP3", "KP2", "KI2", "FF1", "FF2"}
    assert {"crossover_rad_s", "phase_margin_deg", "gain_margin_db", "sensitivity_peak"} <= set(d["margins"]["pid"])
    assert "tau_z" in d["series"] and d["wc_rad_s"] > 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_design_pid_given_wc_reproduces_hand_kp():
    r = runner.invoke(app, ["design", "pid", "--wc", "793", "--json"])
    d = json.loads(r.stdout)
    kp_series = 0.0026 * 793 ** 2 / 5 ** 0.5
    assert d["pid"]["kp"] == pytest.approx(1.5 * kp_series - kp_series / (2 * 5 ** 0.5 / 793) / (793 * 5 ** 0.5))
    assert d["wc_source"] == "given"


@pytest.mark.parametrize("args,needle", [
    (["--wc", "-5"], "--wc"), (["--alpha", "2"], "--alpha"), (["--beta", "0.5"], "--beta"),
    (["--plot", "x.jpg"], "--plot"), (["--mounting", "sideways"], "--mounting"),
    (["--params", "/nonexistent/p.yaml"], "cannot read"),
])
def test_design_pid_bad_input_one_line_exit_2(args, needle):
    r = runner.invoke(app, ["design", "pid", *args])
    assert r.exit_code == 2
    err = r.stderr.strip()
    assert needle in err and len(err.splitlines()) == 1
