"""The loopback-socket wire format of the simulated DAQ, and the client source ``SocketDaqSource``.

A stream of frames, each = a 36-byte little-endian header then the samples (see docs/fsm.md):

====== ======= =========================================================================
offset type    field
====== ======= =========================================================================
0      4 bytes magic ``b"RFSM"``
4      u8      version (1)
5      u8      sample type: 1 = float32, 2 = float64 (little-endian)
6      u16     n_channels (1..64; 6 for the FSM)
8      i64     t0_ns: host-monotonic time of the first sample
16     f64     rate_hz
24     i64     first_index: index of the first sample since start
32     u32     n: samples per channel in this frame (0..2**24)
36     data    n_channels × n samples, channel-major (all of channel 0, then channel 1, ...)
====== ======= =========================================================================

The simulator serves it with :func:`encode_block`; the client decodes with :class:`BlockDecoder` (incremental:
feed any chunking of the byte stream) and re-chunks to the sizes the reader asks for.
"""

from __future__ import annotations

import socket
import struct
import time
from collections import deque

import numpy as np

from drivers.fsm.daq import (
    DaqBlock,
    DaqEndOfData,
    DaqError,
    DaqOverrun,
    DaqProtocolError,
    DaqSourceBase,
    DaqTimeout,
    block_t0_ns,
)

MAGIC = b"RFSM"
VERSION = 1
HEADER = struct.Struct("<4sBBHqdqI")
HEADER_SIZE = HEADER.size  # 36
DTYPE_CODES = {1: np.dtype("<f4"), 2: np.dtype("<f8")}
MAX_SAMPLES_PER_FRAME = 1 << 24
MAX_CHANNELS = 64
# paced reads of a block: after a frame, sleep this share of the time the missing samples take to come
# (at most PACE_MAX_S), so the reader wakes a few times per block instead of once per frame
PACE_FRACTION = 0.6
PACE_MAX_S = 0.02


def encode_block(block: DaqBlock, dtype: str = "float64") -> bytes:
    """One frame for ``block``; ``dtype`` is ``"float64"`` (exact) or ``"float32"`` (half the bytes)."""
    if dtype in ("float64", "f8", "<f8"):
        code = 2
    elif dtype in ("float32", "f4", "<f4"):
        code = 1
    else:
        raise ValueError(f"encode_block: dtype must be 'float32' or 'float64', got {dtype!r}")
    v = np.asarray(block.volts)
    if v.ndim != 2 or not 1 <= v.shape[0] <= MAX_CHANNELS:
        raise ValueError(f"encode_block: volts must have shape (channels 1..{MAX_CHANNELS}, n), got {v.shape}")
    if v.shape[1] > MAX_SAMPLES_PER_FRAME:
        raise ValueError(f"encode_block: at most {MAX_SAMPLES_PER_FRAME} samples per frame, got {v.shape[1]}")
    header = HEADER.pack(MAGIC, VERSION, code, v.shape[0], int(block.t0_ns), float(block.rate_hz),
                         int(block.first_index), v.shape[1])
    return header + np.ascontiguousarray(v, dtype=DTYPE_CODES[code]).tobytes()


class BlockDecoder:
    """Incremental frame decoder: ``feed(bytes) -> list[DaqBlock]`` (complete frames only, in order)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._header: tuple | None = None

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[DaqBlock]:
        self._buf += data
        out: list[DaqBlock] = []
        while True:
            if self._header is None:
                if len(self._buf) < HEADER_SIZE:
                    return out
                self._header = self._parse_header(bytes(self._buf[:HEADER_SIZE]))
            _, _, code, nch, t0, rate, first, n = self._header
            dt = DTYPE_CODES[code]
            size = HEADER_SIZE + nch * n * dt.itemsize
            if len(self._buf) < size:
                return out
            raw = bytes(self._buf[HEADER_SIZE:size])
            del self._buf[:size]
            self._header = None
            volts = np.frombuffer(raw, dtype=dt).reshape(nch, n).astype(np.float64)
            out.append(DaqBlock(t0_ns=t0, rate_hz=rate, volts=volts, first_index=first))

    @staticmethod
    def _parse_header(raw: bytes) -> tuple:
        fields = HEADER.unpack(raw)
        magic, version, code, nch, _t0, rate, first, n = fields
        if magic != MAGIC:
            raise DaqProtocolError(f"DAQ socket: bad frame magic {magic!r}, expected {MAGIC!r} "
                                   "(is the other side a robird DAQ simulator?)")
        if version != VERSION:
            raise DaqProtocolError(f"DAQ socket: frame version {version}, this program reads version {VERSION}")
        if code not in DTYPE_CODES:
            raise DaqProtocolError(f"DAQ socket: sample type code {code}; allowed 1 (float32) or 2 (float64)")
        if not 1 <= nch <= MAX_CHANNELS:
            raise DaqProtocolError(f"DAQ socket: {nch} channels; allowed 1..{MAX_CHANNELS}")
        if not (rate > 0 and np.isfinite(rate)):
            raise DaqProtocolError(f"DAQ socket: rate {rate} S/s; must be > 0")
        if first < 0 or n > MAX_SAMPLES_PER_FRAME:
            raise DaqProtocolError(f"DAQ socket: first_index {first} / n {n} out of range")
        return fields


class BlockRechunker:
    """Turn blocks of any size into blocks of the size asked for, without hiding gaps.

    ``push(block)``; ``pop(n)`` returns ``n`` contiguous samples, or fewer if a gap (a jump in
    ``first_index``) comes first, or ``None`` when fewer than ``n`` contiguous samples are buffered.
    ``pop(n, partial=True)`` returns whatever contiguous samples there are (None if empty).
    """

    def __init__(self) -> None:
        self._blocks: deque[DaqBlock] = deque()
        self._offset = 0  # samples of _blocks[0] already consumed

    def push(self, block: DaqBlock) -> None:
        if block.n:
            self._blocks.append(block)

    @property
    def next_index(self) -> int | None:
        """``first_index`` of the next sample to be popped (None when empty)."""
        return self._blocks[0].first_index + self._offset if self._blocks else None

    def _contiguous(self) -> int:
        total, expect = 0, None
        for i, b in enumerate(self._blocks):
            start = b.first_index + (self._offset if i == 0 else 0)
            if expect is not None and start != expect:
                break
            total += b.end_index - start
            expect = b.end_index
        return total

    def pop(self, n: int, partial: bool = False) -> DaqBlock | None:
        if not self._blocks:
            return None
        avail = self._contiguous()
        if avail < n:
            gap_follows = sum(b.n for b in self._blocks) - self._offset > avail
            if not (partial or gap_follows):
                return None
            n = avail
        first = self._blocks[0]
        first_index = first.first_index + self._offset
        t0 = block_t0_ns(first.t0_ns, self._offset, first.rate_hz)
        rate = first.rate_hz
        parts, need = [], n
        while need:
            b = self._blocks[0]
            take = min(need, b.n - self._offset)
            parts.append(b.volts[:, self._offset:self._offset + take])
            need -= take
            self._offset += take
            if self._offset == b.n:
                self._blocks.popleft()
                self._offset = 0
        volts = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        return DaqBlock(t0_ns=t0, rate_hz=rate, volts=volts, first_index=first_index)


class SocketDaqSource(DaqSourceBase):
    """Client of the simulated DAQ: connects at ``start()`` to ``host:port`` and reads frames.

    ``rate_hz``/``n_channels`` are taken from the first frame (a given ``rate_hz`` is checked against it).
    ``read_block(n)`` returns exactly ``n`` samples; at a gap in the stream it first returns the samples
    before the gap, then raises :class:`DaqOverrun` once (counting the lost samples) and continues after it.
    The server closing the connection gives the remaining samples, then :class:`DaqEndOfData`.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, rate_hz: float | None = None,
                 connect_timeout_s: float = 5.0, recv_bytes: int = 1 << 18) -> None:
        super().__init__()
        if not isinstance(port, int) or not 0 < port < 65536:
            raise ValueError(f"SocketDaqSource: port must be 1..65535, got {port!r}")
        self.host, self.port = host, port
        self._expected_rate = rate_hz
        self.rate_hz = float(rate_hz) if rate_hz else float("nan")
        self.n_channels = 6
        self._connect_timeout_s = connect_timeout_s
        self._recv_bytes = recv_bytes
        self._sock: socket.socket | None = None
        self._decoder = BlockDecoder()
        self._chunks = BlockRechunker()
        self._eof = False
        self._expected_index: int | None = None
        self.samples_lost = 0

    @classmethod
    def from_address(cls, address: str, **kw) -> "SocketDaqSource":
        """``"host:port"`` (the rig file's ``fsm.socket``) -> a source; a precise error otherwise."""
        host, sep, port = str(address).rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"fsm.socket must be 'host:port' with port 1..65535, got {address!r}")
        return cls(host.strip("[]"), int(port), **kw)

    def _start(self) -> None:
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self._connect_timeout_s)
        except OSError as exc:
            raise DaqError(f"cannot connect to the DAQ simulator at {self.host}:{self.port}: "
                           f"{exc.strerror or exc}; is 'rig sim' running?") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._decoder = BlockDecoder()
        self._chunks = BlockRechunker()
        self._eof = False
        self._expected_index = None
        self._last_end = None
        self.samples_lost = 0
        self._fill(1, self._connect_timeout_s)  # learn the rate and channel count from the first frame

    def _accept(self, block: DaqBlock) -> None:
        if self._expected_index is None:
            if self._expected_rate and abs(block.rate_hz - self._expected_rate) > 1e-6 * self._expected_rate:
                raise DaqError(f"DAQ simulator sends {block.rate_hz} S/s but {self._expected_rate} S/s was "
                               "configured; make the rig file and the simulator agree")
            self.rate_hz = block.rate_hz
            self.n_channels = block.n_channels
        self._chunks.push(block)
        self._expected_index = block.end_index

    def _fill(self, n: int, timeout_s: float) -> None:
        """Receive until ``n`` contiguous samples (or a gap, or EOF) are buffered."""
        assert self._sock is not None
        self._sock.settimeout(timeout_s if timeout_s > 0 else None)
        paced = False
        while not self._eof and (have := self._chunks._contiguous()) < n and not self._gap_buffered():
            if paced and have and self.rate_hz > 0:
                # paced: sleep while most of the missing samples are still to come (they queue in the socket
                # buffer) instead of waking for every frame the server sends — fewer wakeups and recv calls
                time.sleep(min(PACE_FRACTION * (n - have) / self.rate_hz, PACE_MAX_S))
            try:
                data = self._sock.recv(self._recv_bytes)
            except socket.timeout:
                raise DaqTimeout(f"DAQ socket: {n} samples not received within {timeout_s} s") from None
            except OSError as exc:
                raise DaqError(f"DAQ socket receive failed: {exc.strerror or exc}") from None
            if not data:
                self._eof = True
                break
            for block in self._decoder.feed(data):
                self._accept(block)
            paced = True

    def _gap_buffered(self) -> bool:
        blocks = self._chunks._blocks
        return bool(blocks) and sum(b.n for b in blocks) - self._chunks._offset > self._chunks._contiguous()

    def _read(self, n: int, timeout_s: float) -> DaqBlock:
        self._fill(n, timeout_s)
        nxt = self._chunks.next_index
        if nxt is None:
            raise DaqEndOfData("DAQ socket: the simulator closed the stream")
        if self._last_end is not None and nxt != self._last_end:
            first_lost, self._last_end = self._last_end, nxt
            lost = nxt - first_lost
            if lost < 0:
                raise DaqProtocolError(f"DAQ socket: sample index went back from {first_lost} to {nxt}")
            self.samples_lost += lost
            raise DaqOverrun(lost, f"DAQ socket: {lost} samples per channel missing from the stream "
                             f"(index {first_lost} to {nxt - 1}); the simulator could not keep up",
                             first_lost_index=first_lost)
        # _fill stopped at n contiguous samples, a gap, or the end of the stream: take what is there
        block = self._chunks.pop(n, partial=True)
        assert block is not None
        self._last_end = block.end_index
        return block

    _last_end: int | None = None

    def _stop(self) -> None:
        self._close_socket()

    def _close(self) -> None:
        self._close_socket()

    def _close_socket(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass

