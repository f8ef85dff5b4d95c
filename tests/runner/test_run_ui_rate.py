"""The live panel is rebuilt at most REFRESH_PER_S times a wall second, however often the runner reports (on a
virtual clock many times a wall second), and a report after that interval is drawn."""

from __future__ import annotations

import io

from rich.console import Console

from rig.campaign import Step
from rig.cli import run_ui


def test_panel_rebuilt_at_most_at_the_refresh_rate(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(run_ui.time, "monotonic", lambda: now[0])
    ui = run_ui.RichUi(Console(file=io.StringIO(), force_terminal=False))
    renders = []
    real = ui._render
    ui._render = lambda status=None: (renders.append(status), real(status))[1]
    ui.start("c", 1, 1.0)
    renders.clear()
    step = Step(index=0, f_hz=2.0, phs_deg=7.0, dwell_s=1.0)
    status = {"step": step, "state": "dwell", "f_cmd": 2.0, "phase": 7.0, "error": 0.0, "iq": [0.1, 0.2],
              "t_ns": 0, "paused": False}
    for k in range(50):  # 50 reports within 0.1 s of wall time
        now[0] += 0.002
        ui.update({**status, "t_ns": k})
    assert len(renders) == 1 and renders[0]["t_ns"] == 0
    now[0] += 1.0 / run_ui.REFRESH_PER_S
    ui.update({**status, "t_ns": 99})
    assert len(renders) == 2 and renders[1]["t_ns"] == 99
    ui.stop()
