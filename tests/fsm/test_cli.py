"""``rig fsm convert`` / ``rig fsm info`` through typer's CliRunner."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from drivers.fsm.calibration import default_calibration
from drivers.fsm.transforms import wrench_at_point
from rig.cli import app

runner = CliRunner()
KEYS = ["fx", "fy", "fz", "mx", "my", "mz"]
V = [-0.1, 0.05, -0.05, 0.02, -0.3, 0.001]


def run(*args):
    return runner.invoke(app, ["fsm", *map(str, args)])


def check_json(result, expect):
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert list(doc)[:6] == KEYS
    np.testing.assert_allclose([doc[k] for k in KEYS], expect, rtol=1e-12, atol=1e-15)
    return doc


def test_convert_json_negative_values_without_dashdash():
    expect = default_calibration().volts_to_wrench(np.array(V))
    doc = check_json(run("convert", *V, "--json"), expect)
    assert doc["over_range"] == [] and doc["at_m"] is None


def test_convert_json_with_dashdash_and_options_after_it():
    expect = default_calibration().volts_to_wrench(np.array(V))
    check_json(run("convert", "--json", "--", *V), expect)
    check_json(run("convert", "--", *V, "--json"), expect)


def test_convert_at_point_negative_coordinates():
    cal = default_calibration()
    p = (0.0, -0.025, 0.142)
    expect = wrench_at_point(cal.volts_to_wrench(np.array(V)), p)
    doc = check_json(run("convert", "--at", *p, *V, "--json"), expect)
    assert doc["at_m"] == list(p)
    # the hand rule: force unchanged, M_P = M_O - r × F
    w0 = cal.volts_to_wrench(np.array(V))
    assert doc["mx"] == pytest.approx(w0[3] - (p[1] * w0[2] - p[2] * w0[1]))


def test_convert_table_output():
    r = run("convert", *V)
    assert r.exit_code == 0
    assert "fz" in r.stdout and "N·m" in r.stdout and "sensor origin" in r.stdout


def test_convert_over_range_warning():
    v = default_calibration().wrench_to_volts(np.array([0, 0, 60.0, 0, 0, 0]))
    r = run("convert", *v, "--json")
    assert r.exit_code == 0
    assert "fz" in json.loads(r.stdout)["over_range"][0]
    assert "warning: over range: fz" in r.stderr


@pytest.mark.parametrize(
    "args, needle",
    [
        (["1", "2", "3"], "expected 6 voltages (V1..V6), got 3"),
        (["1", "2", "3", "4", "5", "abc"], "voltage 6 is 'abc', not a number"),
        (["1", "2", "3", "4", "5", "6", "--calibration", "/nonexistent/cal.yaml"],
         "calibration file '/nonexistent/cal.yaml': cannot read the file"),
        (["1", "2", "3", "4", "5", "6", "--frobnicate"], "unknown option '--frobnicate'"),
    ],
)
def test_convert_bad_input_exit_2_one_line(args, needle):
    r = run("convert", *args)
    assert r.exit_code == 2
    assert needle in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert "Traceback" not in r.output


def test_convert_invalid_calibration_file(tmp_path):
    p = tmp_path / "cal.yaml"
    p.write_text("S: [[1, 2]]\na_m: 0.09\nb_m: 0.08\n")
    r = run("convert", *V, "--calibration", p)
    assert r.exit_code == 2
    assert "field 'S' must be a list of 6 rows" in r.stderr


def test_info_json():
    r = run("info", "--json")
    assert r.exit_code == 0
    doc = json.loads(r.stdout)
    cal = default_calibration()
    assert doc["calibration_id"] == cal.calibration_id
    np.testing.assert_allclose(doc["volts_to_origin"], cal.volts_to_origin)
    assert doc["condition_numbers"]["S"] == pytest.approx(np.linalg.cond(cal.S))
