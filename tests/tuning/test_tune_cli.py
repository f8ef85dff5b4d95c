"""`rig tune` on the built-in simulated rig (experiments/sim_rig.yaml: coupled plant, realistic imperfections):
JSON summary, gains file the rig file can use, PNG per axis, one-line errors for bad input."""

from __future__ import annotations

import json

import typer
import yaml
from typer.testing import CliRunner

from rig.cli import tune_cmds
from rig.cli.run_cmds import experiment_file
from rig.config import load_rig

app = typer.Typer()
tune_cmds.register(app)


@app.command("noop")
def _noop() -> None:  # a second command keeps `tune` a sub-command
    pass


runner = CliRunner()


def test_tune_one_axis_writes_a_usable_gains_file(tmp_path):
    out = tmp_path / "t"
    res = runner.invoke(app, ["tune", "--rig", str(experiment_file("sim_rig.yaml")), "--axis", "1",
                              "--factor", "2", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    (ax,) = summary["axes"]
    assert ax["name"] == "drive1" and ax["trials"] >= 3 and set(ax["stopped"]) == {"KP2", "KI2", "KP3"}
    assert (out / "drive1_steps.png").stat().st_size > 10_000
    gains = yaml.safe_load((out / "gains.yaml").read_text())
    assert gains["drives"]["drive1"] == {"KP": {2: ax["KP2"], 3: ax["KP3"]}, "KI": {2: ax["KI2"]}}
    # a rig file that points at it gets the tuned gains on drive1 and keeps drive2's
    rig_text = experiment_file("sim_rig.yaml").read_text() + f"gains_file: {out / 'gains.yaml'}\n"
    (tmp_path / "rig.yaml").write_text(rig_text)
    cfg = load_rig(tmp_path / "rig.yaml")
    assert cfg.drives[0].gains.KP == {2: ax["KP2"], 3: ax["KP3"]} and cfg.drives[0].gains.KI == {2: ax["KI2"]}
    assert cfg.drives[1].gains == load_rig(experiment_file("sim_rig.yaml")).drives[1].gains


def _error_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def test_bad_input_is_one_precise_line_and_exit_2(tmp_path):
    res = runner.invoke(app, ["tune", "--axis", "3", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--axis must be 1, 2 or both, got '3'" in res.output
    res = runner.invoke(app, ["tune", "--factor", "9", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--factor = 9.0 is out of range; allowed 1.01..4" in res.output
    res = runner.invoke(app, ["tune", "--max-current", "12", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--max-current = 12.0 is out of range; allowed (0, 10] A" in res.output
