"""Paced reading: a runner line (``quiet_s`` given) is first looked at as long after its write as the last line of the
same shape took -- earlier after a line found whole at that look (a byte time; after two such lines in a row, half
the excess over the line's bytes at the baud), so the estimate does not stay late -- then its replies are read as
they come. Checked on a port whose replies arrive at the baud rate on a virtual clock: the same values as unpaced,
fewer looks, not late for a reply as long as the last one, late by at most its shortfall for a shorter one, the
whole of a longer one, garbled replies still reported at once, a line the host came to late or whose replies were
held back does not make the lines after it late, and a pace far too late comes back within a few lines."""

from __future__ import annotations

import pytest

from drivers.clock import VirtualClock
from drivers.elmo import Command, ElmoDrive, ElmoProtocolError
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

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        """pyserial's ``read_until`` on this line: returns when the first ``expected`` byte has arrived (the bytes
        up to it), or at the timeout what has arrived by then."""
        self.reads += 1
        deadline = self.clock.now_ns() + int(self.timeout * 1e9)
        t_end = next((t for t, b in self._pending if b == expected[0]), None)
        self.clock.sleep_until_ns(max(self.clock.now_ns(), min(deadline, t_end if t_end is not None else deadline)))
        now = self.clock.now_ns()
        out = bytearray()
        while self._pending and self._pending[0][0] <= now:
            t, b = self._pending.pop(0)
            out.append(b)
            if b == expected[0]:
                break
        return bytes(out)

    def close(self) -> None:
        pass


def _line(px: int, tm: int, vx: int, iq: str) -> bytes:
    return f"{px};{tm};{vx};{iq};".encode()


def _run(replies: list[bytes], paced: bool = True) -> tuple[TimedPort, list]:
    port = TimedPort(replies)
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    out = []
    for _ in replies:
        reads0 = port.reads
        (r,) = transact_concurrently([(d, TEL)], quiet_s=0.01 if paced else None)
        out.append((r, port.reads - reads0, port.last_arrival_ns))
    return port, out


REPLIES = [_line(100000 + 1000 * k, 4000000 + 8000 * k, 36000, "0.125") for k in range(8)]


def test_paced_reading_reads_less_and_is_not_late():
    _, paced = _run(REPLIES)
    _, unpaced = _run(REPLIES, paced=False)
    for k, ((r, n, t_last), (u, m, _)) in enumerate(zip(paced, unpaced)):
        assert (r["PX"], r["TM"], r["VX"], r["IQ"]) == (100000 + 1000 * k, 4000000 + 8000 * k, 36000, 0.125)
        assert (u["PX"], u["TM"], u.t_done_ns - u.t_write_ns) == (r["PX"], r["TM"], r.t_done_ns - r.t_write_ns) \
            or k >= 1
        if k >= 1:  # the shape is known from the second line on
            assert n <= 2 < m, (k, n, m)  # one read of what is there, at most one more up to the last ';'
            # a reply as long as the last one: done when its last byte arrived
            assert r.t_done_ns == t_last, (k, r.t_done_ns - t_last)


@pytest.mark.parametrize("short_by", [1, 2, 3, 5])
def test_a_shorter_reply_is_late_by_at_most_its_shortfall(short_by):
    long_ = _line(123456, 4000000, 36000, "0.12345")
    short = _line(123456, 4000000, 36000, "0.12345"[: len("0.12345") - short_by])
    _, out = _run([long_, long_, long_, short])
    r, n, t_last = out[-1]
    assert r["IQ"] == float("0.12345"[: len("0.12345") - short_by])
    late_ns = r.t_done_ns - t_last
    assert 0 <= late_ns <= short_by * BYTE_NS + 1, (late_ns, short_by)
    assert n == 1  # found whole at the first look


def test_the_estimate_comes_back_after_a_run_of_short_replies():
    """After shorter replies (each found whole at the look, which then moves earlier), a reply of
    the old length is read in full, up to its last byte, and the next one of that length is not late."""
    long_ = _line(123456, 4000000, 36000, "0.12345")
    short = _line(123456, 4000000, 36000, "0.1")
    _, out = _run([long_, long_] + [short] * 6 + [long_, long_, long_])
    for r, _, t_last in out[-3:]:
        assert r["IQ"] == 0.12345 and r.t_done_ns - t_last <= BYTE_NS + 1


def test_a_longer_reply_is_read_in_full():
    short = _line(1, 4000000, 0, "0")
    long_ = _line(-123456789, 4000000, -360000, "-1.23456")
    _, out = _run([short, short, long_])
    r, n, t_last = out[-1]
    assert (r["PX"], r["VX"], r["IQ"]) == (-123456789, -360000, -1.23456)
    assert r.t_done_ns == t_last  # the read up to its last ';' returns when that byte arrives


def test_a_lost_terminator_under_pacing_is_garbled_at_once():
    good = _line(100000, 4000000, 36000, "0.125")
    lost = good[:-1] + b"5"  # the last ';' garbled into a digit: the replies stop one short
    port, out = _run([good, good, lost])
    r, _, t_last = out[-1]
    assert isinstance(r, ElmoProtocolError) and "quiet" in str(r)
    # the quiet time after the last byte, plus at most two read timeouts (the read that took the last bytes may have
    # ended at its timeout, so the quiet is counted from there): far from the 0.5 s deadline
    assert port.clock.now_ns() - t_last < 0.01e9 + 2 * 0.02e9 + 0.01e9


def test_an_extra_terminator_under_pacing_is_a_garbled_reply():
    """A digit garbled into ';' makes one reply too many: the paced read takes the rest of the line at once
    and the parser rejects the extra bytes — a garbled tick, not values shifted by one."""
    good = _line(100000, 4000000, 36000, "0.125")
    extra = good.replace(b"4000000", b"40;0000")
    _, out = _run([good, good, extra])
    r, _, _ = out[-1]
    assert isinstance(r, ElmoProtocolError)



class StallingPort(TimedPort):
    """A TimedPort whose host stalls 30 ms (virtual) at its first look for the first line's replies."""

    def __init__(self, replies: list[bytes]) -> None:
        super().__init__(replies)
        self.looks = 0

    @property
    def in_waiting(self) -> int:
        self.looks += 1
        if self.looks == 2:  # (the first call is the stale-input check before the write)
            self.clock.sleep(0.030)
        return self._ready()


def test_a_line_the_host_came_to_late_does_not_make_the_next_ones_late():
    """The first line of a shape read 30 ms after its write (the host was busy, e.g. draining the other drive's
    failed line): its t_done says nothing of the line's own time, so the next lines of the shape are not first
    looked at 30 ms after their write; from the third on, each is read the moment its last byte arrives."""
    port = StallingPort(REPLIES[:5])
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    out = []
    for _ in range(5):
        (r,) = transact_concurrently([(d, TEL)], quiet_s=0.01)
        out.append((r.t_done_ns - r.t_write_ns, r.t_done_ns - port.last_arrival_ns))
    assert out[0][0] >= 30e6
    assert all(took_ns < 5e6 for took_ns, _ in out[1:]), out
    assert all(0 <= late_ns <= BYTE_NS + 1 for _, late_ns in out[2:]), out


class LatencyPort(TimedPort):
    """A TimedPort whose k-th reply starts ``latencies_ns[k]`` after its line's write (the drive, or the line,
    holding a reply back: a pause of the simulator's interpreter, a drive busy elsewhere)."""

    def __init__(self, replies: list[bytes], latencies_ns: list[int]) -> None:
        super().__init__(replies)
        self.latencies = list(latencies_ns)

    def write(self, data: bytes) -> int:
        if data != b";":
            self.latency_ns = self.latencies.pop(0)
        return super().write(data)


def _late_ns(latencies_ns: list[int]) -> list[float]:
    """Per line: how long after its last byte arrived the line was done."""
    port = LatencyPort([REPLIES[0]] * len(latencies_ns), latencies_ns)
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    late = []
    for _ in latencies_ns:
        (r,) = transact_concurrently([(d, TEL)], quiet_s=0.01)
        late.append(r.t_done_ns - port.last_arrival_ns)
    return late


def test_one_reply_held_back_does_not_make_the_next_lines_late():
    """One line's replies come 80 ms late (the other side stalled): that line is read when they come, and the
    lines after it are not first looked at 80 ms after their write -- the pace grows by at most the line's own
    bytes at the baud -- and from the sixth after it on each is read within a byte time of its last byte."""
    late = _late_ns([300_000] * 4 + [80_000_000] + [300_000] * 12)
    assert 0 <= late[4] <= BYTE_NS + 1, late[4]
    wire_ns = len(REPLIES[0]) * BYTE_NS
    assert all(0 <= x <= wire_ns for x in late[5:]), late
    assert all(x <= BYTE_NS + 1 for x in late[10:]), late


def test_a_pace_far_too_late_comes_back_within_a_few_lines():
    """A drive that took 40 ms per line for a while, then answers at once: the lines found whole at their first
    look, one after another, move the pace earlier by half its excess over the wire's bytes (not a byte time per
    line), so within eight lines each is read within a byte time of its last byte again."""
    late = _late_ns([40_000_000] * 4 + [300_000] * 14)
    assert late[4] > 20e6  # the first fast line is looked at about when the slow ones were done
    assert all(x <= BYTE_NS + 1 for x in late[12:]), late
    assert sum(late[4:]) < 3 * 40e6, late
