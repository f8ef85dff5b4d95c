"""Paced reading (``PACE_MARGIN_BYTES``): after the first part of a tick's replies the driver sleeps until a few
bytes before the line's expected end (the last line of that shape), then (virtual clock) once more to the end,
instead of waking per chunk. Checked on a port whose replies arrive at the baud rate on a virtual clock: fewer reads, the
same values, at most a byte time late for a reply as long as the last one and the shortfall beyond the margin
more for a shorter one, the whole of a longer one, and garbled replies still reported at once."""

from __future__ import annotations

import pytest

from drivers.clock import VirtualClock
from drivers.elmo import Command, ElmoDrive, ElmoProtocolError
from drivers.elmo import drive as dmod
from drivers.elmo.drive import transact_concurrently

BAUD = 57600
BYTE_NS = 10e9 / BAUD
TEL = [Command("PX"), Command("TM"), Command("VX"), Command("IQ")]


class TimedPort:
    """Answers each written line with the next scripted reply, its bytes arriving one byte time apart after
    ``latency_ns``; ``read(size)`` waits (virtual time) until ``size`` bytes are there or the timeout."""

    def __init__(self, replies: list[bytes], latency_ns: int = 300_000, timeout: float = 0.02) -> None:
        self.replies = list(replies)
        self.clock = VirtualClock()
        self.timeout = timeout
        self.baudrate = BAUD
        self.port = "timed"
        self.latency_ns = latency_ns
        self._pending: list[tuple[int, int]] = []  # (arrival ns, byte)
        self.reads = 0
        self.last_arrival_ns = 0

    def _ready(self) -> int:
        now = self.clock.now_ns()
        return sum(1 for t, _ in self._pending if t <= now)

    @property
    def in_waiting(self) -> int:
        return self._ready()

    def reset_input_buffer(self) -> None:
        now = self.clock.now_ns()
        self._pending = [(t, b) for t, b in self._pending if t > now]

    def write(self, data: bytes) -> int:
        if data == b";":  # a drain's bare terminator: the drive answers nothing
            return 1
        reply = self.replies.pop(0)
        t0 = self.clock.now_ns() + self.latency_ns
        self._pending += [(int(t0 + (k + 1) * BYTE_NS), b) for k, b in enumerate(reply)]
        self.last_arrival_ns = self._pending[-1][0] if self._pending else t0
        return len(data)

    def read(self, size: int = 1) -> bytes:
        self.reads += 1
        deadline = self.clock.now_ns() + int(self.timeout * 1e9)
        if len(self._pending) >= size:
            t_have = self._pending[size - 1][0]
            self.clock.sleep_until_ns(min(max(t_have, self.clock.now_ns()), deadline))
        else:
            self.clock.sleep_until_ns(deadline)
        now = self.clock.now_ns()
        out = bytes(b for t, b in self._pending if t <= now)
        self._pending = [(t, b) for t, b in self._pending if t > now]
        return out

    def close(self) -> None:
        pass


def _line(px: int, tm: int, vx: int, iq: str) -> bytes:
    return f"{px};{tm};{vx};{iq};".encode()


@pytest.fixture(params=[False], ids=["margin-wake"])
def to_end(request):
    """The virtual clock's paced reading: the margin's wake, then the last bytes as they come (the variant with a
    second sleep to the expected end, PACE_TO_END_VIRTUAL, was removed with its switch)."""
    return request.param


def _run(replies: list[bytes], margin: int | None, monkeypatch) -> tuple[TimedPort, list]:
    monkeypatch.setattr(dmod, "PACE_MARGIN_BYTES", margin)
    port = TimedPort(replies)
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    out = []
    for _ in replies:
        reads0 = port.reads
        (r,) = transact_concurrently([(d, TEL)], quiet_s=0.01)
        out.append((r, port.reads - reads0, port.last_arrival_ns))
    return port, out


REPLIES = [_line(100000 + 1000 * k, 4000000 + 8000 * k, 36000, "0.125") for k in range(6)]


def test_paced_reading_reads_less_and_is_not_late(monkeypatch, to_end):
    _, paced = _run(REPLIES, 2, monkeypatch)
    _, unpaced = _run(REPLIES, None, monkeypatch)
    for k, ((r, n, t_last), (u, m, _)) in enumerate(zip(paced, unpaced)):
        # the values: as sent, with or without pacing
        assert (r["PX"], r["TM"], r["VX"], r["IQ"]) == (100000 + 1000 * k, 4000000 + 8000 * k, 36000, 0.125)
        assert (u["PX"], u["TM"]) == (r["PX"], r["TM"])
        if k >= 1:  # the shape is known from the second line on
            # the first wake, the margin's wake, then (virtual clock) one more or one read per margin byte
            assert n <= (3 if to_end else 2 + 2) < m, (k, n, m)  # margin 2
            # a reply as long as the last one: done at most one byte time after its last byte (the driver
            # cannot tell how long before its wake-up the last byte of the first part arrived)
            assert 0 <= r.t_done_ns - t_last <= BYTE_NS


@pytest.mark.parametrize("short_by", [1, 2, 3, 5])
def test_a_shorter_reply_costs_at_most_its_shortfall_beyond_the_margin(monkeypatch, short_by, to_end):
    long_ = _line(123456, 4000000, 36000, "0.12345")
    short = _line(123456, 4000000, 36000, "0.12345"[: len("0.12345") - short_by])
    _, out = _run([long_, long_, short], 2, monkeypatch)
    r, _, t_last = out[-1]
    assert r["IQ"] == float("0.12345"[: len("0.12345") - short_by])
    late_ns = r.t_done_ns - t_last
    # woken `margin` bytes before the expected end: a reply shorter by more has ended that much before; one
    # shorter by at most the margin is still arriving, and the second sleep (virtual clock) runs to the expected
    # end; plus at most one byte time for when the last byte of the first part arrived
    margin = dmod.PACE_MARGIN_BYTES
    bound_bytes = (short_by - margin if short_by > margin else (short_by if to_end else 0)) + 1
    assert 0 <= late_ns <= bound_bytes * BYTE_NS, (late_ns, bound_bytes)


def test_a_longer_reply_is_read_in_full(monkeypatch, to_end):
    short = _line(1, 4000000, 0, "0")
    long_ = _line(-123456789, 4000000, -360000, "-1.23456")
    _, out = _run([short, short, long_], 2, monkeypatch)
    r, n, t_last = out[-1]
    assert (r["PX"], r["VX"], r["IQ"]) == (-123456789, -360000, -1.23456)
    assert r.t_done_ns >= t_last


def test_a_lost_terminator_under_pacing_is_garbled_at_once(monkeypatch, to_end):
    good = _line(100000, 4000000, 36000, "0.125")
    lost = good[:-1] + b"5"  # the last ';' garbled into a digit: the replies stop one short
    port, out = _run([good, good, lost], 2, monkeypatch)
    r, _, t_last = out[-1]
    assert isinstance(r, ElmoProtocolError) and "quiet" in str(r)
    # the quiet time after the last byte, plus at most one read timeout: far from the 0.5 s deadline
    assert port.clock.now_ns() - t_last < 0.01e9 + 0.02e9 + 0.01e9


def test_an_extra_terminator_under_pacing_is_a_garbled_reply(monkeypatch, to_end):
    """A digit garbled into ';' makes one reply too many: the paced read takes the rest of the line at once
    and the parser rejects the extra bytes — a garbled tick, not values shifted by one."""
    good = _line(100000, 4000000, 36000, "0.125")
    extra = good.replace(b"4000000", b"40;0000")
    _, out = _run([good, good, extra], 2, monkeypatch)
    r, _, _ = out[-1]
    assert isinstance(r, ElmoProtocolError)
