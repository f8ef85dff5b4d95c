"""The socket source's paced reads (sleep while the missing samples are on their way): the samples, their
indexes and timing are exactly those sent, block after block, and the reader wakes fewer times than frames."""

from __future__ import annotations

import socket
import threading
import time
import types

import numpy as np

import drivers.fsm.daq_socket as ds
from drivers.fsm.daq import DaqBlock
from drivers.fsm.daq_socket import SocketDaqSource, encode_block

RATE = 20000.0
FRAME = 100  # samples per frame, one frame every 5 ms as a DAQ simulator sends them


def _frames(n_frames: int) -> list[DaqBlock]:
    rng = np.random.default_rng(3)
    return [DaqBlock(t0_ns=int(k * FRAME * 1e9 / RATE), rate_hz=RATE, first_index=k * FRAME,
                     volts=rng.normal(0, 1, (6, FRAME))) for k in range(n_frames)]


def _serve(frames: list[DaqBlock]) -> tuple[int, threading.Thread]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def run():
        conn, _ = srv.accept()
        try:
            for b in frames:
                conn.sendall(encode_block(b))
                time.sleep(FRAME / RATE)
        except OSError:
            pass  # the reader has what it wanted and closed
        conn.close()
        srv.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return srv.getsockname()[1], t


def test_paced_blocks_hold_every_sample_in_order_with_fewer_receives(monkeypatch):
    frames = _frames(40)  # 0.2 s of stream
    port, thread = _serve(frames)
    src = SocketDaqSource("127.0.0.1", port)
    sleeps: list[float] = []

    def sleep(s: float) -> None:
        sleeps.append(s)
        time.sleep(s)

    monkeypatch.setattr(ds, "time", types.SimpleNamespace(sleep=sleep))  # the reader's sleeps only
    with src:
        src.start()
        got = [src.read_block(1000, timeout_s=2.0) for _ in range(3)]  # 3 x 50 ms blocks of 10 frames
    thread.join(3)
    sent = np.concatenate([b.volts for b in frames], axis=1)
    assert [(b.first_index, b.n) for b in got] == [(0, 1000), (1000, 1000), (2000, 1000)]
    np.testing.assert_array_equal(np.concatenate([b.volts for b in got], axis=1), sent[:, :3000])
    assert got[1].t0_ns == int(1000 * 1e9 / RATE)
    # the reader slept between frames (paced), fewer times than the 30 frames it took in, each time for
    # at most PACE_FRACTION of what the missing samples of its block take to come (<= 1000 / RATE = 50 ms)
    assert 0 < len(sleeps) < 30
    assert max(sleeps) <= min(ds.PACE_FRACTION * 1000 / RATE, ds.PACE_MAX_S) + 1e-12
