"""`rig trace RUN --params FILE` and `rig analyze RUN --params FILE` start from the friction a parameters file
holds (what `rig identify --write-params` writes): the nominal model includes it, and a friction effect the
tracer still finds is a change to it, reported beside the identified value and the total, with intervals.

The data are the session's simulated recordings (``tests/analysis/trace_sim.py``): the simulator's Coulomb
friction (0.25 N·m per crank, its own code) is the truth; only the starting value in the parameters file is
chosen here, below, at and above it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rig.cli import app
from rig.model import default_params, load_params

TRUE_NM = 0.25          # tests.analysis.trace_sim.HIDDEN_PARAMS["coulomb_friction"]
runner = CliRunner()


@pytest.fixture(scope="module")
def suite(rig_suite):
    return rig_suite


def _params_file(path: Path, coulomb_nm: float | None, sigma_nm: float = 0.005) -> Path:
    """The built-in model's parameters with ``coulomb_nm`` per crank and direction (None: no friction)."""
    d = json.loads(default_params().model_dump_json())
    if coulomb_nm is not None:
        for k in ("crank1", "crank2"):
            d["friction"][k]["coulomb_nm"] = {"positive": coulomb_nm, "negative": coulomb_nm}
            d["friction"][k]["coulomb_sigma_nm"] = {"positive": sigma_nm, "negative": sigma_nm}
        d["friction"]["source"] = "rig identify ident.mcap"
    path.write_text(yaml.safe_dump(d))
    return path


def _trace(rec: str, params: Path | None, out: Path | None = None) -> dict:
    args = ["trace", rec, "--json"] + (["--params", str(params)] if params else []) + \
        (["--out", str(out)] if out else [])
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output[-2000:]
    return json.loads(res.stdout)


def _coulomb(rep: dict) -> list[dict]:
    return [e for e in rep["effects"] if e["name"] == "coulomb_friction"]


def _err(rep: dict, when: str) -> float:
    return sum(rep["channels"][ch][when]["relative_error_pct"] for ch in ("current_1", "current_2"))


@pytest.mark.parametrize("start_nm", [0.20, 0.30])
def test_the_missing_part_is_a_change_to_the_identified_friction_and_the_total_is_the_truth(suite, tmp_path,
                                                                                          start_nm):
    rec = suite[0]["coulomb_friction"]
    plain = suite[1]["coulomb_friction"]
    rep = _trace(rec, _params_file(tmp_path / "p.yaml", start_nm), tmp_path / "out")
    # the nominal model includes the identified friction: its error is lower than the built-in model's
    assert _err(rep, "before") < 0.6 * _err(plain, "before"), (rep["channels"], plain["channels"])
    assert rep["nominal"]["friction"]["crank1"]["coulomb_nm"]["positive"] == start_nm
    (e,) = _coulomb(rep)
    change = e["parameters"]["torque_nm"]
    assert change == pytest.approx(TRUE_NM - start_nm, abs=0.1 * TRUE_NM)
    assert np.sign(change) == np.sign(TRUE_NM - start_nm)
    for k in ("crank1", "crank2"):
        for dr in ("positive", "negative"):
            assert e["start"][k][dr] == start_nm
            assert e["start_ci95"][k][dr] == pytest.approx(1.96 * 0.005, rel=1e-3)
            assert e["total"][k][dr] == pytest.approx(TRUE_NM, rel=0.10)
            assert e["total_ci95"][k][dr] == pytest.approx(e["ci95"]["torque_nm"])
            assert e["change_ci95"][k][dr] > e["ci95"]["torque_nm"]          # the start's uncertainty added
    assert e["within_start_interval"] is False                               # 0.05 N·m is far outside
    # the same total as from the built-in model: the start does not bias what the data say
    assert e["total"]["crank1"]["positive"] == pytest.approx(_coulomb(plain)[0]["parameters"]["torque_nm"], rel=0.02)
    # the error after is the same whichever the start
    assert _err(rep, "after") == pytest.approx(_err(plain, "after"), rel=0.02)
    # the traced model file carries the total, with its sigma, and tracing from it again finds no change
    model_file = Path(rep["model_file"])
    p = load_params(model_file)
    assert p.friction.crank2.coulomb_nm.negative == pytest.approx(TRUE_NM, rel=0.10)
    assert p.friction.crank2.coulomb_sigma_nm.negative == pytest.approx(e["sigma"]["torque_nm"])
    again = _trace(rec, model_file)
    assert all(c["within_start_interval"] for c in _coulomb(again)), _coulomb(again)


def test_an_identified_value_the_data_agree_with_is_not_named_again(suite, tmp_path):
    rec = suite[0]["coulomb_friction"]
    rep = _trace(rec, _params_file(tmp_path / "p.yaml", TRUE_NM))
    assert all(c["within_start_interval"] for c in _coulomb(rep)), _coulomb(rep)
    assert _err(rep, "before") == pytest.approx(_err(suite[1]["coulomb_friction"], "after"), rel=0.02)


def test_without_friction_in_the_file_nothing_changes(suite, tmp_path):
    rec = suite[0]["coulomb_friction"]
    plain = suite[1]["coulomb_friction"]
    rep = _trace(rec, _params_file(tmp_path / "p.yaml", None))
    assert [(e["name"], e["parameters"]) for e in rep["effects"]] == \
        [(e["name"], e["parameters"]) for e in plain["effects"]]
    assert not any("start" in e or "total" in e for e in rep["effects"] + plain["effects"])
    assert rep["channels"]["current_1"] == plain["channels"]["current_1"]
    assert rep["nominal"]["friction"]["any"] is False


def test_the_console_gives_the_start_the_change_and_the_total(suite, tmp_path):
    res = runner.invoke(app, ["trace", suite[0]["coulomb_friction"], "--params",
                              str(_params_file(tmp_path / "p.yaml", 0.2))])
    assert res.exit_code == 0, res.output[-2000:]
    out = " ".join(res.output.split())
    assert "start: the model's friction (rig identify ident.mcap)" in out
    m = re.search(r"coulomb_friction\[crank\]: change ([+-][\d.]+) ± ([\d.]+) \(95 %\)", out)
    assert m, out
    change, ci = float(m.group(1)), float(m.group(2))
    assert abs(change - (TRUE_NM - 0.2)) < max(ci, 0.1 * (TRUE_NM - 0.2)), (change, ci)  # the missing 0.05 N m
    assert "outside the identified value's interval" in out
    assert "model: " in out and "p.yaml" in out


def test_the_api_takes_the_same_file(suite, tmp_path):
    from rig import api

    t = api.trace(suite[0]["coulomb_friction"], params=_params_file(tmp_path / "p.yaml", 0.2), out=tmp_path / "o")
    e = t.effect("coulomb_friction")
    assert e.parameters["torque_nm"] == pytest.approx(TRUE_NM - 0.2, abs=0.1 * TRUE_NM)
    assert t.report["effects"][0]["total"]["crank1"]["negative"] == pytest.approx(TRUE_NM, rel=0.10)


def test_params_errors_name_the_file_and_write_nothing(suite, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"friction": {"crank1": {"coulomb_nm": {"positive": -1.0}}}}))
    for p, words in ((tmp_path / "none.yaml", "no such file"), (bad, "coulomb_nm.positive")):
        res = runner.invoke(app, ["trace", suite[0]["clean"], "--params", str(p), "--out", str(tmp_path / "o")])
        assert res.exit_code != 0
        assert str(p.name) in res.output and words in " ".join(res.output.split()), res.output
    assert not (tmp_path / "o").exists()
    res = runner.invoke(app, ["trace", "--axis-csv", str(tmp_path / "axis.csv"), "--params", str(bad)])
    assert res.exit_code != 0 and "--params is for run recordings" in res.output


def test_analyze_puts_the_identified_friction_in_the_model_currents(suite, tmp_path):
    """The realistic rig's own friction is 0.02 N·m per crank (the simulator's): a file saying so brings the
    model's mean current to the measured one.

    One step's mean current (3 s, IQ at the telemetry rate) scatters by about 0.03 A (1 σ) from one simulator
    realisation to the next around the model with friction (−0.08…+0.05 A), while the friction's share is
    0.072 A; so the comparison is over the campaign's six step × drive means, whose mean scatters by 0.016 A (1 σ)
    over six realisations (−0.022…+0.017 A): within 2.5 σ of zero, closer than the frictionless model's, and each
    step within 0.1 A."""
    rec = suite[0]["realistic_clean"]
    docs = {}
    for name, c in (("default", None), ("identified", 0.02)):
        args = ["analyze", rec, "--json"] + (["--params", str(_params_file(tmp_path / "p.yaml", c, 0.001))] if c else [])
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output[-2000:]
        docs[name] = json.loads(res.stdout)
    assert docs["default"]["model"] == {"source": "default", "friction": None}
    m = docs["identified"]["model"]
    assert m["source"].endswith("p.yaml") and m["friction"]["crank2"]["coulomb_nm"]["negative"] == 0.02
    r0, r1 = [], []  # measured - model, without and with the friction
    for s0, s1 in zip(docs["default"]["steps"], docs["identified"]["steps"]):
        for c0, c1 in zip(s0["currents_a"], s1["currents_a"]):
            assert c1["mean"] == c0["mean"]
            r0.append(c0["mean"] - c0["model_mean"])
            r1.append(c1["mean"] - c1["model_mean"])
            assert abs(r1[-1]) < 0.1, (s0["index"], c0, c1)
    assert len(r1) == 6
    m0, m1 = float(np.mean(r0)), float(np.mean(r1))
    assert abs(m1) < 0.04 and abs(m1) < abs(m0), (r0, r1)  # the frictionless model misses by the friction's 0.072 A
    res = runner.invoke(app, ["analyze", rec, "--params", str(tmp_path / "p.yaml")])
    assert "friction in the model currents (+ / - direction): crank1 Coulomb 0.02 / 0.02 N·m" in \
        " ".join(res.output.split())
