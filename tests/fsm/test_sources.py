"""ArrayDaqSource and the loopback-socket wire format / client."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.clock import VirtualClock
from drivers.fsm.array_source import ArrayDaqSource
from drivers.fsm.daq import DaqBlock, DaqEndOfData, DaqOverrun, DaqProtocolError
from drivers.fsm.daq_socket import HEADER_SIZE, BlockDecoder, BlockRechunker, SocketDaqSource, encode_block


def test_array_source_blocks_and_end():
    v = np.arange(6 * 25, dtype=float).reshape(6, 25)
    src = ArrayDaqSource(v, rate_hz=10.0, t0_ns=1000)
    src.start()
    blocks = []
    with pytest.raises(DaqEndOfData):
        while True:
            blocks.append(src.read_block(10))
    assert [b.n for b in blocks] == [10, 10, 5]
    assert [b.first_index for b in blocks] == [0, 10, 20]
    assert blocks[2].t0_ns == 1000 + 2_000_000_000  # sample 20 at 10 S/s = 2 s
    np.testing.assert_array_equal(np.concatenate([b.volts for b in blocks], axis=1), v)


def test_array_source_paces_a_virtual_clock():
    clock = VirtualClock(start_ns=0)
    src = ArrayDaqSource(np.zeros((6, 100)), rate_hz=100.0, t0_ns=None, clock=clock)
    src.start()
    src.read_block(50)
    assert clock.now_ns() == 500_000_000  # the block is complete when its last sample has been taken


def block(first, n, t0=0, rate=1000.0, nch=6, seed=0):
    rng = np.random.default_rng(seed + first)
    return DaqBlock(t0_ns=t0, rate_hz=rate, volts=rng.normal(size=(nch, n)), first_index=first)


def test_header_layout():
    b = DaqBlock(t0_ns=-5, rate_hz=41667.0, volts=np.ones((6, 3)), first_index=7)
    raw = encode_block(b)
    assert raw[:4] == b"RFSM" and raw[4] == 1 and raw[5] == 2
    assert int.from_bytes(raw[6:8], "little") == 6
    assert int.from_bytes(raw[8:16], "little", signed=True) == -5
    assert int.from_bytes(raw[24:32], "little") == 7
    assert int.from_bytes(raw[32:36], "little") == 3
    assert len(raw) == HEADER_SIZE + 6 * 3 * 8
    assert len(encode_block(b, dtype="float32")) == HEADER_SIZE + 6 * 3 * 4


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(0, 40), min_size=1, max_size=6),
       cuts=st.lists(st.integers(1, 200), min_size=1, max_size=30),
       f32=st.booleans())
def test_decoder_round_trip_any_chunking(sizes, cuts, f32):
    blocks, first = [], 0
    for i, n in enumerate(sizes):
        blocks.append(block(first, n, t0=10**12 + i, rate=5000.0 + i))
        first += n
    stream = b"".join(encode_block(b, dtype="float32" if f32 else "float64") for b in blocks)
    dec, out, pos, k = BlockDecoder(), [], 0, 0
    while pos < len(stream):
        step = cuts[k % len(cuts)]
        out += dec.feed(stream[pos:pos + step])
        pos += step
        k += 1
    assert dec.pending_bytes == 0
    assert len(out) == len(blocks)
    for a, b in zip(out, blocks):
        assert (a.t0_ns, a.rate_hz, a.first_index) == (b.t0_ns, b.rate_hz, b.first_index)
        if f32:
            np.testing.assert_array_equal(a.volts, b.volts.astype(np.float32).astype(np.float64))
        else:
            np.testing.assert_array_equal(a.volts, b.volts)


def test_decoder_rejects_garbage():
    with pytest.raises(DaqProtocolError, match="bad frame magic"):
        BlockDecoder().feed(b"XXXX" + bytes(40))


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(1, 30), min_size=1, max_size=8), n=st.integers(1, 50))
def test_rechunker_reassembles_contiguous_stream(sizes, n):
    r, first, src = BlockRechunker(), 0, []
    for s in sizes:
        b = block(first, s, t0=first * 1_000_000)  # 1 kS/s: sample k at k ms
        src.append(b)
        r.push(b)
        first += s
    out = []
    while (b := r.pop(n, partial=True)) is not None:
        out.append(b)
    assert all(b.n == n for b in out[:-1])
    np.testing.assert_array_equal(np.concatenate([b.volts for b in out], 1), np.concatenate([b.volts for b in src], 1))
    for b in out:
        assert b.t0_ns == b.first_index * 1_000_000


def test_rechunker_stops_at_gap():
    r = BlockRechunker()
    r.push(block(0, 10))
    r.push(block(15, 10))
    a = r.pop(8)
    b = r.pop(8)  # only 2 contiguous samples left before the gap: returned short, not merged across
    c = r.pop(8)
    assert (a.first_index, a.n, b.first_index, b.n, c.first_index, c.n) == (0, 8, 8, 2, 15, 8)


class _Server:
    """A tiny DAQ-simulator stand-in: sends the given frames, then closes."""

    def __init__(self, frames: list[bytes], chunk: int = 97) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.frames, self.chunk = frames, chunk
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        conn, _ = self.sock.accept()
        data = b"".join(self.frames)
        for i in range(0, len(data), self.chunk):
            conn.sendall(data[i:i + self.chunk])
        conn.close()
        self.sock.close()


def test_socket_source_rechunks_reports_gap_and_ends():
    b0, b1, b2 = block(0, 30, t0=0), block(30, 30, t0=30_000_000), block(70, 20, t0=70_000_000)  # 10 lost
    srv = _Server([encode_block(b) for b in (b0, b1, b2)])
    src = SocketDaqSource.from_address(f"127.0.0.1:{srv.port}")
    with src:
        src.start()
        assert src.rate_hz == 1000.0 and src.n_channels == 6
        r1 = src.read_block(25)
        r2 = src.read_block(25)
        r3 = src.read_block(25)  # only 10 before the gap
        with pytest.raises(DaqOverrun) as ei:
            src.read_block(25)
        assert ei.value.lost_samples == 10 and ei.value.first_lost_index == 60
        r4 = src.read_block(25)  # end of stream: the last 20 samples
        with pytest.raises(DaqEndOfData):
            src.read_block(25)
    assert [(r.first_index, r.n) for r in (r1, r2, r3, r4)] == [(0, 25), (25, 25), (50, 10), (70, 20)]
    assert r2.t0_ns == 25_000_000
    np.testing.assert_array_equal(np.concatenate([r1.volts, r2.volts, r3.volts], 1),
                                  np.concatenate([b0.volts, b1.volts], 1))
    np.testing.assert_array_equal(r4.volts, b2.volts)
    srv.thread.join(2)


def test_socket_address_validation_and_refused_connection():
    with pytest.raises(ValueError, match="host:port"):
        SocketDaqSource.from_address("localhost")
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens here now
    src = SocketDaqSource("127.0.0.1", port, connect_timeout_s=1.0)
    with pytest.raises(Exception, match="cannot connect to the DAQ simulator"):
        src.start()
