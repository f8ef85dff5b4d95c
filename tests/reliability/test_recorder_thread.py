"""An exception inside the recorder's own flush thread (wall clock): the thread dies, but no message is lost —
the writers flush on their own when the interval is due — and the file closes valid. (In the fault matrix
the run uses a virtual clock, where the recorder has no thread and the same fault hits the writing thread.)"""

from __future__ import annotations

import threading
import time

import numpy as np

from drivers.clock import RealClock
from rig.recorder import RunRecorder, read_topics
from rig.recorder.mcap_io import FastMcapWriter


def test_flush_thread_exception_loses_nothing(tmp_path, monkeypatch):
    orig = FastMcapWriter.flush
    hit = threading.Event()

    def flush(w, *a, **kw):
        if threading.current_thread().name.startswith("recorder-flush"):
            hit.set()
            raise RuntimeError("injected fault in the recorder thread")
        return orig(w, *a, **kw)

    monkeypatch.setattr(FastMcapWriter, "flush", flush)
    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # the dying thread's traceback: expected
    path = tmp_path / "run.mcap"
    rec = RunRecorder(path, metadata={"op": "t"}, clock=RealClock(), flush_interval_s=0.02, background_flush=True)
    n = 0
    rec.write_samples("/fsm/volts", np.arange(10, dtype=np.int64),
                      {f"v{i}": np.zeros(10, np.float32) for i in range(1, 7)})
    n += 10
    assert hit.wait(5.0), "the flush thread never ran"
    rec._thread.join(5.0)
    assert not rec._thread.is_alive()
    for k in range(5):  # the run goes on writing after the thread died
        t = np.arange(100 * (k + 1), 100 * (k + 1) + 10, dtype=np.int64)
        rec.write_samples("/fsm/volts", t, {f"v{i}": np.full(10, k, np.float32) for i in range(1, 7)})
        n += 10
        time.sleep(0.03)
    rec.close()
    got = read_topics(path)["/fsm/volts"]["t_ns"]
    assert got.size == n
