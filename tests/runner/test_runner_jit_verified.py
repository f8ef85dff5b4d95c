"""A whole runner campaign on the simulated rig with the compiled servo runner's skip checked on every call.

The numba runner (``sim_backends.jit_runner``) re-reads the servos' state only when ``Servo.gen`` or ``Servo.k``
moved; every production writer of servo state (the interpreter's commands, ``trip``, the servo's own methods) must
bump ``gen``. ``RIG_SIM_JIT_VERIFY=1`` makes the runner compare each skipped re-read with the attributes and raise
``StaleServoState`` on any difference. Here the runner's real command mix -- start-up checks and gains, UM/AC/SF,
jogs with JV trims every tick, BG, phase moves, frequency ramps, ST, MO=0 at shutdown -- runs under that check, so a
command path that writes servo state without ``touch()`` fails this test rather than silently simulating the old
state. (tests/sim_core/test_jit_runner.py covers the servo-level scenarios.)"""

from __future__ import annotations

import pytest

from sim_backends import jit_runner
from tests.runner.test_runner_sim import assert_safe_end, make

CAMPAIGN = {
    "name": "t",
    "steps": [
        {"f_hz": 2, "phs_deg": 0, "dwell_s": 0.6},
        {"f_hz": 2, "phs_deg": 5, "dwell_s": 0.6},
        {"f_hz": 3, "phs_deg": 5, "dwell_s": 0.6},
    ],
    "ramp_hz_per_s": 8,
    "settle_s": 0.2,
}


def test_runner_campaign_with_every_skipped_reread_verified(tmp_path, monkeypatch):
    if jit_runner.kernel_module() is None or not jit_runner.jit_enabled():
        pytest.skip(f"the compiled runner is not in use here ({jit_runner.unavailable_reason() or 'RIG_SIM_JIT'})")
    monkeypatch.setenv(jit_runner.VERIFY_ENV, "1")
    runner, session = make(tmp_path, CAMPAIGN)
    run = session.sim.runtime._batch()
    assert getattr(run, "jit", False) and run.verify, "the verified numba runner is not the one in use"
    result = runner.run()
    assert result.exit_reason == "finished", result.exit_reason
    assert [s.f_hz for s in result.steps] == [2, 2, 3]
    assert_safe_end(session, result)
