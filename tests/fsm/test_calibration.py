"""Calibration maths against hand computations from report App. 8.1 (eqs. 138-141)."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.fsm.calibration import (
    Calibration,
    CalibrationError,
    calibration_from_dict,
    default_calibration,
    load_calibration,
    matrix_A,
    save_calibration,
)

# The report's S, typed in again here from App. 8.1 (not read from the package file).
S_REPORT = np.array([
    [0.2152, 0.0010, -0.0006, -0.0008, -0.0003, 0.0004],
    [0.0008, 0.2135, 0.0009, 0.0010, 0.0033, -0.0012],
    [-0.0001, -0.0003, 0.2162, 0.0004, 0.0026, 0.0007],
    [-0.0018, 0.0008, 0.0010, 0.2035, 0.0068, -0.0039],
    [0.0001, 0.0003, -0.0036, 0.0039, 0.2108, -0.0005],
    [0.0015, -0.0005, 0.0017, -0.0086, 0.0061, 0.2067],
])
A_M, B_M = 0.09, 0.08


def ideal() -> Calibration:
    return Calibration(S=0.2 * np.eye(6), a_m=A_M, b_m=B_M, name="ideal")


def unit(i: int) -> np.ndarray:
    e = np.zeros(6)
    e[i] = 1.0
    return e


def test_default_calibration_is_the_reports():
    cal = default_calibration()
    np.testing.assert_array_equal(cal.S, S_REPORT)
    assert (cal.a_m, cal.b_m) == (A_M, B_M)
    assert (cal.ranges.force_n, cal.ranges.moment_nm) == (50.0, 8.0)
    assert (cal.ranges.voltage_min_v, cal.ranges.voltage_max_v) == (-10.0, 10.0)
    assert cal.resolution == {"force_n": 0.009, "moment_nm": 0.0015}


def test_default_yaml_is_package_data():
    # the file must be reachable through importlib.resources (i.e. installed with the package)
    res = resources.files("drivers.fsm").joinpath("calibration_default.yaml")
    assert res.is_file()
    assert yaml.safe_load(res.read_text())["a_m"] == 0.09


def test_matrix_A_as_printed():
    A = matrix_A(A_M, B_M)
    # Fz = F1 + F2 + F3, Mx = b (F2 - F3), My = a (-F1 + F2 + F3), Fx = -(F4 + F5), Fy = -F6, Mz = b (F4 - F5)
    Fn = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    expect = [-(4 + 5), -6, 1 + 2 + 3, B_M * (2 - 3), A_M * (-1 + 2 + 3), B_M * (4 - 5)]
    np.testing.assert_allclose(A @ Fn, expect)
    # det: blocks (F1..F3 -> Fz, Mx, My) = 4ab and (F4..F6 -> Fx, Fy, Mz) = 2b, up to the row order sign
    assert abs(np.linalg.det(A)) == pytest.approx(4 * A_M * B_M * 2 * B_M)


# Ideal sensor S = 0.2 V/N · I. Flexure forces for a unit load through the origin, solved by hand from A:
#  Fz = 1 N : F1+F2+F3 = 1, F2 = F3 (Mx = 0), F1 = F2 + F3 (My = 0)  -> F1 = 0.5, F2 = F3 = 0.25
#             V = 0.2·F -> (0.1, 0.05, 0.05, 0, 0, 0)
#  Fx = 1 N : -(F4+F5) = 1, F4 = F5 (Mz = 0)                        -> F4 = F5 = -0.5 -> V4 = V5 = -0.1
#  Fy = 1 N : -F6 = 1                                                -> V6 = -0.2
#  Mx = 1 Nm: F2 - F3 = 1/b = 12.5, F2 + F3 = F1, F1 + F2 + F3 = 0   -> F1 = 0, F2 = 6.25, F3 = -6.25
#             -> V2 = 1.25, V3 = -1.25
#  My = 1 Nm: F1 = -(F2+F3), F2 = F3, a(-F1 + F2 + F3) = 4aF2 = 1   -> F2 = F3 = 2.7778, F1 = -5.5556
#             -> V1 = -1.11111, V2 = V3 = 0.555556
#  Mz = 1 Nm: F4 = -F5, b(F4 - F5) = 1                               -> F4 = 6.25, F5 = -6.25 -> V4 = 1.25, V5 = -1.25
IDEAL_CASES = [
    (0, [0, 0, 0, -0.1, -0.1, 0]),
    (1, [0, 0, 0, 0, 0, -0.2]),
    (2, [0.1, 0.05, 0.05, 0, 0, 0]),
    (3, [0, 1.25, -1.25, 0, 0, 0]),
    (4, [-1 / 0.9, 0.5 / 0.9, 0.5 / 0.9, 0, 0, 0]),
    (5, [0, 0, 0, 1.25, -1.25, 0]),
]


@pytest.mark.parametrize("axis, volts", IDEAL_CASES)
def test_ideal_sensor_unit_loads(axis, volts):
    cal = ideal()
    np.testing.assert_allclose(cal.wrench_to_volts(unit(axis)), volts, atol=1e-12)
    np.testing.assert_allclose(cal.volts_to_wrench(np.array(volts)), unit(axis), atol=1e-12)


# Report S: V = S · F_n with the same flexure forces as above, multiplied out by hand:
#  Fz = 1: V_i = 0.5 S_i1 + 0.25 (S_i2 + S_i3)
#     = 0.1076+0.0001, 0.0004+0.0536, -0.00005+0.053975, -0.0009+0.00045, 0.00005-0.000825, 0.00075+0.0003
#  Fx = 1: V_i = -0.5 (S_i4 + S_i5) = 0.00055, -0.00215, -0.0015, -0.10515, -0.10735, 0.00125
#  Mz = 1: V_i = 6.25 (S_i4 - S_i5) = -0.003125, -0.014375, -0.01375, 1.229375, -1.293125, -0.091875
REPORT_CASES = [
    (2, [0.1077, 0.0540, 0.053925, -0.00045, -0.000775, 0.00105]),
    (0, [0.00055, -0.00215, -0.0015, -0.10515, -0.10735, 0.00125]),
    (5, [-0.003125, -0.014375, -0.01375, 1.229375, -1.293125, -0.091875]),
]


@pytest.mark.parametrize("axis, volts", REPORT_CASES)
def test_report_sensor_unit_loads(axis, volts):
    cal = default_calibration()
    np.testing.assert_allclose(cal.wrench_to_volts(unit(axis)), volts, atol=1e-12)
    np.testing.assert_allclose(cal.volts_to_wrench(np.array(volts)), unit(axis), atol=1e-12)


def test_full_moment_range_saturates_daq_with_report_S():
    # Mx = 8 Nm -> F2 = -F3 = 8/(2b) = 50 N -> V2 = 50 (S22 - S23) = 50 (0.2135 - 0.0009) = 10.63 V > 10 V
    v = default_calibration().wrench_to_volts(8.0 * unit(3))
    assert v[1] == pytest.approx(10.63, abs=1e-9)


def test_flexure_forces():
    cal = default_calibration()
    v = cal.wrench_to_volts(unit(2))
    np.testing.assert_allclose(cal.flexure_forces(v), [0.5, 0.25, 0.25, 0, 0, 0], atol=1e-12)


def test_point_matrix_matches_hand_moment_transfer():
    # A 1 N force along x applied at P = (0, 0, 0.13) gives My = z·Fx = 0.13 N·m at the origin (r × F).
    cal = ideal()
    v = cal.wrench_to_volts(unit(0), point_m=(0, 0, 0.13))
    w0 = cal.volts_to_wrench(v)
    np.testing.assert_allclose(w0, [1, 0, 0, 0, 0.13, 0], atol=1e-12)
    np.testing.assert_allclose(cal.volts_to_wrench(v, point_m=(0, 0, 0.13)), unit(0), atol=1e-12)


finite = st.floats(-40, 40, allow_nan=False)
coord = st.floats(-0.5, 0.5, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(w=st.lists(finite, min_size=6, max_size=6), p=st.lists(coord, min_size=3, max_size=3))
def test_round_trip_random_wrench_at_random_point(w, p):
    cal = default_calibration()
    w = np.array(w)
    v = cal.wrench_to_volts(w, point_m=p)
    np.testing.assert_allclose(cal.volts_to_wrench(v, point_m=p), w, atol=1e-9, rtol=1e-9)


def test_round_trip_time_varying_points():
    rng = np.random.default_rng(1)
    cal = default_calibration()
    n = 500
    w = rng.uniform(-20, 20, (6, n))
    pts = rng.uniform(-0.3, 0.3, (n, 3))
    v = cal.wrench_to_volts(w, point_m=pts)
    np.testing.assert_allclose(cal.volts_to_wrench(v, point_m=pts), w, atol=1e-9)
    # the same as converting sample by sample with the fixed-point matrices
    for k in (0, 17, n - 1):
        np.testing.assert_allclose(cal.volts_to_point_matrix(pts[k]) @ v[:, k], w[:, k], atol=1e-9)


def test_condition_numbers():
    cal = default_calibration()
    c = cal.condition_numbers()
    assert 1.0 <= c["S"] < 1.2  # near-diagonal, diagonal 0.2035..0.2162
    # ideal S: total = A / 0.2 so cond(total) = cond(A)
    ci = ideal().condition_numbers()
    assert ci["total"] == pytest.approx(ci["A"], rel=1e-9)
    assert ci["A"] == pytest.approx(c["A"])


def test_calibration_id_changes_with_numbers():
    a = default_calibration()
    d = a.to_dict()
    d["S"][0][0] = 0.2153
    b = calibration_from_dict(d)
    assert a.calibration_id != b.calibration_id
    assert a.calibration_id == calibration_from_dict(a.to_dict()).calibration_id


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_save_load_round_trip(tmp_path, suffix):
    cal = default_calibration()
    p = tmp_path / f"cal{suffix}"
    save_calibration(cal, p)
    back = load_calibration(p)
    np.testing.assert_array_equal(back.S, cal.S)
    assert back.calibration_id == cal.calibration_id


def _doc() -> dict:
    return json.loads(json.dumps(default_calibration().to_dict()))


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d.pop("S"), "missing field 'S'"),
        (lambda d: d["S"].pop(), "got 5 rows"),
        (lambda d: d["S"][2].pop(), "row 3 must have 6 numbers, got 5"),
        (lambda d: d["S"][1].__setitem__(4, "x"), "row 2 column 5"),
        (lambda d: d.__setitem__("S", [[0.0] * 6] * 6), "singular"),
        (lambda d: d.__setitem__("a_m", -0.09), "'a_m' = -0.09 m is outside the allowed range (0, 10]"),
        (lambda d: d.__setitem__("b_m", "eight"), "field 'b_m' must be a number"),
        (lambda d: d["ranges"].__setitem__("force_n", 0), "'ranges.force_n' = 0.0 is outside"),
        (lambda d: d["ranges"].__setitem__("voltage_max_v", -20), "voltage_min_v"),
        (lambda d: d["units"].__setitem__("S", "mV/N"), "'units.S' is 'mV/N'; only 'V/N'"),
        (lambda d: d.__setitem__("version", 7), "field 'version' is 7"),
        (lambda d: d.__setitem__("colour", "red"), "unknown field(s) colour"),
    ],
)
def test_validation_names_the_field(mutate, needle):
    d = _doc()
    mutate(d)
    with pytest.raises(CalibrationError) as ei:
        calibration_from_dict(d, source="x.yaml")
    assert needle in str(ei.value)
    assert "x.yaml" in str(ei.value)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(CalibrationError, match=r"calibration file '.*missing\.yaml': cannot read the file \(No such file"):
        load_calibration(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("S: [1, 2\n  a_m: :")
    with pytest.raises(CalibrationError, match=r"calibration file '.*bad\.yaml': not valid YAML at line 2, column"):
        load_calibration(bad)
