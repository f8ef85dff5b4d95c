"""``rig model`` CLI via typer's CliRunner."""

import json

from typer.testing import CliRunner

from rig.cli import app

runner = CliRunner()


def test_frequencies_json_and_plot(tmp_path):
    png = tmp_path / "bode.png"
    r = runner.invoke(app, ["model", "frequencies", "--mounting", "upside_down", "--json", "--plot", str(png)])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    for k in ("w_r_low_rad_s", "w_ar_rad_s", "w_r_rad_s"):
        assert isinstance(d[k], float)
    assert abs(d["w_r_rad_s"] - 60.2) < 6.02
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_frequencies_wing_up_reports_unstable():
    r = runner.invoke(app, ["model", "frequencies", "--mounting", "wing_up", "--json"])
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    assert d["w_r_low_rad_s"] is None and d["low_mode_stable"] is False and d["low_mode_growth_rate_1_s"] > 0
    r = runner.invoke(app, ["model", "frequencies", "--mounting", "wing_up"])
    assert "UNSTABLE" in r.stdout


def test_kinematics_json():
    r = runner.invoke(app, ["model", "kinematics", "--phs-deg", "7", "--json"])
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    assert abs(d["flap_max_rad"] - 0.6) < 0.03 and abs(d["flap_min_rad"] + 0.65) < 0.0325
    assert abs(d["pin_diff_max_deg"] - 4.73) < 0.24


def test_bad_input_exits_2_with_one_line(tmp_path):
    r = runner.invoke(app, ["model", "frequencies", "--mounting", "sideways"])
    assert r.exit_code == 2 and "--mounting" in r.output
    r = runner.invoke(app, ["model", "kinematics", "--phs-deg", "500"])
    assert r.exit_code == 2 and "--phs-deg" in r.output
    bad = tmp_path / "b.yaml"
    bad.write_text("damping_nms_rad: -1\n")
    r = runner.invoke(app, ["model", "frequencies", "--params", str(bad)])
    assert r.exit_code == 2 and "damping_nms_rad" in r.output
    r = runner.invoke(app, ["model", "frequencies", "--plot", str(tmp_path / "x.jpg")])
    assert r.exit_code == 2 and "--plot" in r.output
