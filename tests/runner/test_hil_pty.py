"""Hardware-in-the-loop style: `rig sim serve` in a child process (two drive ptys + the DAQ socket, wall
clock), and `rig run` against it with a rig file that says `backend: hardware` — the production path,
unchanged, talking to ttys and a socket."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from rig.cli import app
from rig.recorder import read_topics

pytestmark = [pytest.mark.pty, pytest.mark.slow]


@pytest.fixture
def served():
    proc = subprocess.Popen([sys.executable, "-m", "rig", "sim", "serve", "--drives", "2", "--baud", "57600"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info = json.loads(proc.stdout.readline())
        yield info
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_campaign_over_ptys_and_the_daq_socket(served, tmp_path: Path):
    assert "daq" in served, served
    rig = {
        "backend": "hardware",
        "drives": [{"name": d["name"], "port": d["port"], "baud": d["baud"], "timeout_s": 0.5}
                   for d in served["drives"]],
        "fsm": {"source": "socket", "socket": served["daq"], "rate_hz": 5000},
    }
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    camp = {"name": "hil", "steps": [{"f_hz": 2, "phs_deg": 0, "dwell_s": 1.0}, {"f_hz": 2, "phs_deg": 5, "dwell_s": 1.5}],
            "ramp_hz_per_s": 8, "settle_s": 0.3}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(camp))
    r = CliRunner().invoke(app, ["run", str(tmp_path / "c.yaml"), "--rig", str(tmp_path / "rig.yaml"),
                                 "--out", str(tmp_path / "runs"), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["exit_reason"] == "finished" and out["motors_off"] is True
    assert out["telemetry_hz"] > 50
    topics = read_topics(out["run_file"])
    assert len(topics["/fsm/wrench"]["t_ns"]) > 5000  # the DAQ socket streamed at 5 kS/s
    assert abs(topics["/phase"]["measured_deg"][-20:].mean() - 5.0) < 0.5
    for s in out["steps"]:
        assert s["phase_error_deg"]["max"] < 0.5
