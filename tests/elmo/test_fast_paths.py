"""The telemetry fast paths of the driver: the reply parser taking slices (same result as byte by byte), echo
off and back on (EO) from either state, the quiet-line rule (a lost terminator is a garbled reply at once, not
a timeout), paced reading, and the direct POSIX read (over a real pty)."""

from __future__ import annotations

import os
import pty

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from drivers.elmo import Command, ElmoDrive, ElmoProtocolError, ElmoTimeout
from drivers.elmo.drive import _posix_read, transact_concurrently
from drivers.elmo.protocol import ProtocolViolation, ReplyParser, parse_value
from tests.support.scripted_port import ScriptedPort

mnemonics = st.sampled_from(["PX", "VX", "IQ", "TM", "MF", "MO", "JV", "KP[2]"])
# reply bytes that exercise every branch: digits, signs, '?', CR/LF, bytes above 127, stray ';'
noise_bytes = st.binary(max_size=40)


def _parse(cmds, data: bytes, chunks: list[int] | None, echo: bool):
    """Feed ``data`` in the given chunk sizes (None: one byte at a time); the replies, or the error text."""
    p = ReplyParser(cmds, echo=echo)
    try:
        if chunks is None:
            for b in data:
                p._feed_byte(b)
        else:
            i = 0
            for n in chunks + [len(data)]:
                p.feed(data[i:i + n])
                i += n
                if i >= len(data):
                    break
    except ProtocolViolation as exc:
        return ("error", str(exc))
    return ("ok", [(r.value, r.error, r.error_byte) for r in p.replies], p.done, p.pending_semiq)


@given(st.lists(st.tuples(mnemonics, st.text(alphabet="0123456789-+.e", max_size=11)), min_size=1, max_size=6),
       st.booleans(), st.lists(st.integers(1, 9), max_size=12), noise_bytes, st.integers(0, 80))
def test_slice_parser_equals_byte_parser(pairs, echo, chunks, noise, at):
    """Whatever arrives (well-formed replies with noise spliced in at any place), in whatever chunks: the
    slice-at-a-time parser ends in the same replies, or raises the same error, as the byte-at-a-time one."""
    cmds = [f"{mn};" for mn, _ in pairs]
    good = b"".join(((c.encode() if echo else b"") + v.encode() + b";") for c, (_, v) in zip(cmds, pairs))
    at = min(at, len(good))
    data = good[:at] + noise + good[at:]
    assert _parse(cmds, data, chunks, echo) == _parse(cmds, data, None, echo)


@given(st.one_of(st.integers(-2**31, 2**31 - 1).map(str), st.text(alphabet="0123456789+-._ e", max_size=8)))
def test_parse_value_fast_path_agrees_with_the_grammar(text):
    import re

    v = parse_value(text)
    t = text.strip()
    if re.fullmatch(r"[+-]?[0-9]+", t):
        assert v == int(t) and type(v) is int
    else:
        assert type(v) is not int or t.lower().startswith("0x")


def test_command_text_is_cached_and_equal_commands_stay_equal():
    a, b = Command("JV", None, 144000), Command("JV", None, 144000)
    assert a.text == "JV=144000;" and a.text is a.text
    assert a == b and hash(a) == hash(b)
    with pytest.raises(ValueError):
        Command("J1").text  # an invalid command still fails when encoded, not when made


def drive_for(script, **kw):
    return ElmoDrive(port=ScriptedPort(script), name="test", **kw)


def test_echo_off_from_echo_on_then_telemetry_without_echo():
    # with echo on when EO=0 arrives, the drive echoes it; its answer ';' and all later replies come bare
    d = drive_for([(b"EO=0;", b"EO=0;;"), (b"PX;TM;", b"12;4000123;")])
    d.set_echo(False)
    assert d.echo is False
    assert d.read("PX", "TM") == {"PX": 12, "TM": 4000123}
    assert d.port.finished


def test_echo_on_from_a_drive_left_with_echo_off():
    # a drive a crashed run left in EO=0 answers EO=1 without echo: the driver takes either answer
    d = drive_for([(b"EO=1;", b";"), (b"VR;", b"VR;Whistle;")])
    d.set_echo(True)
    assert d.echo is True
    assert d.query("VR") == "Whistle"


def test_echo_answer_garbled_is_settled_by_reading_eo_back():
    d = drive_for([(b"EO=0;", b"EO=0;?"), (b";", b""), (b"EO;", b"0;")], timeout_s=0.05)
    d.set_echo(False)
    assert d.echo is False and d.port.finished


def test_echo_that_cannot_be_established_is_an_error():
    d = drive_for([(b"EO=0;", b"xx"), (b";", b""), (b"EO;", b"zz"), (b";", b"")] * 3, timeout_s=0.02, retries=2)
    with pytest.raises(ElmoProtocolError, match="EO=0"):
        d.set_echo(False)


def test_lost_terminator_is_a_garbled_reply_at_once_not_a_timeout():
    """The last ';' of 'PX;TM;' lost on the line: the replies stop one short. With quiet_s the driver says
    'garbled' within the quiet time (+ one read timeout), well before its 0.5 s deadline; the line is then
    drained with a bare ';'."""
    port = ScriptedPort([(b"PX;TM;", b"12;4000123"), (b";", b"")])
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    t0 = d.clock.now_ns()
    (r,) = transact_concurrently([(d, [Command("PX"), Command("TM")])], quiet_s=0.01)
    assert isinstance(r, ElmoProtocolError) and "quiet" in str(r)
    assert d.clock.now_ns() - t0 < 0.1e9
    # without the rule: the whole deadline, then a timeout
    port2 = ScriptedPort([(b"PX;TM;", b"12;4000123"), (b";", b"")])
    d2 = ElmoDrive(port=port2, name="d", echo=False, timeout_s=0.5, retries=0)
    t0 = d2.clock.now_ns()
    (r2,) = transact_concurrently([(d2, [Command("PX"), Command("TM")])])
    assert isinstance(r2, ElmoTimeout) and d2.clock.now_ns() - t0 >= 0.5e9


def test_silence_is_still_a_timeout_with_the_quiet_rule():
    """No byte at all (a lost line) is never mistaken for noise: it stays a timeout."""
    d = ElmoDrive(port=ScriptedPort([(b"PX;", b""), (b";", b"")]), name="d", echo=False, timeout_s=0.1, retries=0)
    (r,) = transact_concurrently([(d, [Command("PX")])], quiet_s=0.01)
    assert isinstance(r, ElmoTimeout)


def test_paced_reading_learns_the_line_time_and_keeps_the_values():
    """Lines of the same shape: from the second one on, the first read waits for PACE_FRACTION of the last
    one's time; the replies are the same."""
    from drivers.elmo import drive as dmod

    class SlowPort(ScriptedPort):  # every read takes 2 ms (a reply on its way)
        def read(self, size=1):
            self.clock.sleep(0.002)
            return super().read(size)

    port = SlowPort([(b"PX;TM;", b"12;4000123;"), (b"PX;TM;", b"13;4000999;")])
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    (a,) = transact_concurrently([(d, [Command("PX"), Command("TM")])], quiet_s=0.01)
    first = a.t_done_ns - a.t_write_ns
    assert first == 2_000_000 and d._reply_ns == {"PX;TM;": first}
    (b,) = transact_concurrently([(d, [Command("PX"), Command("TM")])], quiet_s=0.01)
    assert (a["PX"], b["PX"], b["TM"]) == (12, 13, 4000999)
    # the paced wait, then the one 2 ms read (without pacing: 2 ms)
    assert b.t_done_ns - b.t_write_ns == int(dmod.PACE_FRACTION * first) + 2_000_000


def test_posix_read_over_a_pty_returns_what_arrived_and_times_out_empty():
    master, slave = pty.openpty()
    try:
        port = serial.Serial(os.ttyname(slave), baudrate=57600, timeout=0.05)
        try:
            os.write(master, b"PX;12;")
            got = b""
            while len(got) < 6:
                got += _posix_read(port.fd, 0.5)
            assert got == b"PX;12;"
            assert _posix_read(port.fd, 0.01) == b""
            # and the drive over that port: one echo-on query through the direct read path
            d = ElmoDrive(port=port, name="pty", timeout_s=0.5)
            assert d._posix_fd() == port.fd
            os.write(master, b"PX;345;")  # the answer is waiting before the query is written
            port.reset_input_buffer = lambda: None  # keep it (a real drive answers after the write)
            assert d.query("PX") == 345
        finally:
            port.close()
    finally:
        os.close(master)
        os.close(slave)
