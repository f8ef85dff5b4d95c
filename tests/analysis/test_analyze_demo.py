"""`rig analyze` on a real simulated-rig recording (`rig demo`: runner + simulated drives + simulated DAQ)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.analysis.loads import analyze_run


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    from rig.cli import app

    out = tmp_path_factory.mktemp("demo")
    res = CliRunner().invoke(app, ["demo", "--out", str(out), "--json"])
    if res.exit_code != 0:
        pytest.fail(f"rig demo failed: {res.output[-2000:]}")
    files = sorted(out.rglob("*.mcap"))
    assert files
    if not files[0].stat().st_size:
        pytest.fail("empty demo recording")
    return files[0]


def test_demo_recording_analyses_and_the_model_explains_the_measurement(demo_file):
    res = analyze_run(demo_file)
    assert len(res.steps) == 4
    assert [s.step.f_hz for s in res.steps] == [2.0, 2.0, 4.0, 4.0]
    for s in res.steps:
        # the simulated rig runs the nominal model (no aero by default): the oscillating part of the measured
        # wrench is the simulated one; aero = meas - sim keeps only a small remainder
        swing_meas = np.ptp(s.meas.cycle, axis=-1)
        swing_aero = np.ptp(s.aero.cycle, axis=-1)
        for i in (1, 3):   # Fy, Mx: the large inertial/gravity channels
            assert swing_aero[i] < 0.2 * swing_meas[i], (i, swing_aero, swing_meas)
        for c in s.currents_a:
            # the simulated drives may carry the simulator's default disturbances (friction ...), which the
            # nominal model lacks by design: only the order of magnitude is checked here (the synthetic tests
            # check the model currents exactly)
            assert 0.5 * c["rms"] < c["model_rms"] < 1.5 * c["rms"]
        assert s.phase_error_deg["max"] < 1.0
        assert abs(s.f_measured_hz - s.step.f_hz) < 0.05 * s.step.f_hz
    json.dumps([s.step.index for s in res.steps])
