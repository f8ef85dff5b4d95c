"""`rig sim serve` puts what its start-up built out of the garbage collector's reach once every drive answers
(``gc.freeze``), before it prints the ports: a full collection over that heap (~80 ms) would hold every drive's
answer as long. Run in-process on a stand-in for the simulated rig (no ptys, no simulation)."""

from __future__ import annotations

import gc
import json
import signal
from types import SimpleNamespace

from typer.testing import CliRunner

from rig.cli import app
from sim_backends.simrig import SimulatedRig


class _StandInRig:
    """Answers at once, then reports its server failed (which ends ``serve``'s loop)."""

    def __init__(self, calls: list[str]) -> None:
        self.calls = calls
        self.ports = ["/dev/pts/a", "/dev/pts/b"]
        self.daq_address = None
        self.servers = [SimpleNamespace(path="/dev/pts/a", error=RuntimeError("stand-in stops"))]

    def wait_ready(self, timeout_s: float) -> None:
        self.calls.append("ready")

    def close(self) -> None:
        self.calls.append("close")


def test_serve_freezes_the_start_up_heap_once_the_drives_answer(monkeypatch):
    calls: list[str] = []
    monkeypatch.setattr(SimulatedRig, "on_ptys", classmethod(lambda cls, *a, **k: _StandInRig(calls)))
    monkeypatch.setattr(gc, "freeze", lambda: calls.append("freeze"))
    monkeypatch.setattr(signal, "signal", lambda *a: None)  # (the test process keeps its own handlers)
    r = CliRunner().invoke(app, ["sim", "serve", "--rigid"])
    assert calls == ["ready", "freeze", "close"], (calls, r.output)
    assert json.loads(r.stdout.splitlines()[0])["drives"][0]["port"] == "/dev/pts/a"
    assert r.exit_code == 1 and "stand-in stops" in r.output
