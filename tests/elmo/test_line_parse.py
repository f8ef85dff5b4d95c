"""The driver's one-pass parse of a whole echo-off line (``ElmoDrive._receive``: the chunks collected, split once at
the end) and its read pacing without ``in_waiting`` after a read that took all there was. Checked against an
independent reference: ``ReplyParser`` fed byte by byte (the pinned parser), ``parse_value`` per reply and the
rule that a query's reply (but VR's) must be a number; and the ``<err>;?`` grace kept for a suspicious last reply."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.elmo import Command, ElmoDrive, ElmoError, ElmoProtocolError
from drivers.elmo.drive import Sample, transact_concurrently
from drivers.elmo.protocol import ProtocolViolation, ReplyParser, parse_value
from tests.elmo.test_paced_reading import TimedPort
from tests.support.scripted_port import ScriptedPort

QUERIES = ["PX", "TM", "VX", "IQ", "MF", "MO", "JV", "VR", "KP[2]"]
commands = st.lists(st.one_of(st.sampled_from(QUERIES).map(lambda m: Command(m[:2], int(m[3]) if "[" in m else None)),
                              st.integers(-10**6, 10**6).map(lambda v: Command("JV", None, v)),
                              st.just(Command("BG"))), min_size=1, max_size=7)
# plain reply texts (no '?', CR, LF: those take the parser's byte path) including garbled ones
value_text = st.text(alphabet="0123456789-+.eE xZ", max_size=9)


def reference(cmds: list[Command], data: bytes):
    """What the driver must make of ``data`` as the whole answer to ``cmds`` (echo off): the values by name, or
    the error class — computed with the byte-at-a-time parser and parse_value, independently of the driver."""
    p = ReplyParser([c.text for c in cmds], echo=False)
    try:
        for b in data:
            p._feed_byte(b)
    except ProtocolViolation:
        return ElmoProtocolError
    assert p.done
    out = {}
    for c, r in zip(cmds, p.replies):
        v = parse_value(r.value)
        if isinstance(v, str) and c.value is None and c.mnemonic not in ("VR", "BG"):
            return ElmoProtocolError  # a query answered with text: a garbled reply
        out[c.mnemonic if c.index is None else f"{c.mnemonic}[{c.index}]"] = v
    return out


def _outcome(r):
    if isinstance(r, Sample):
        return dict(r.values)
    return type(r)


@settings(max_examples=150, deadline=None)
@given(commands, st.data())
def test_whole_line_values_equal_the_byte_parser(cmds, data):
    """Any plain answer with one value per command, whole or arriving a byte at a time, in the runner's call
    (transact_concurrently) and the generic one (transact): the values of the reference, or its error."""
    texts = [data.draw(value_text) for _ in cmds]
    answer = "".join(t + ";" for t in texts).encode()
    want = reference(cmds, answer)
    line = "".join(c.text for c in cmds).encode()
    # whole: the answer is there at once
    d = ElmoDrive(port=ScriptedPort([(line, answer), (b";", b"")]), name="d", echo=False, timeout_s=0.1, retries=0)
    (r,) = transact_concurrently([(d, cmds)], quiet_s=0.01)
    assert _outcome(r) == want, (texts, r)
    d2 = ElmoDrive(port=ScriptedPort([(line, answer), (b";", b"")]), name="d", echo=False, timeout_s=0.1, retries=0)
    try:
        replies = d2.transact(cmds)
    except ElmoProtocolError:
        assert want is ElmoProtocolError
    else:
        assert [r.value for r in replies] == texts and not any(r.error for r in replies)
    # a byte at a time, at the baud rate, paced (the second line learns the first's length)
    port = TimedPort([answer, answer])
    d3 = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    for _ in range(2):
        (r,) = transact_concurrently([(d3, cmds)], quiet_s=0.01)
        assert _outcome(r) == want, (texts, r)
        if want is ElmoProtocolError:
            break


class CountingPort(TimedPort):
    def __init__(self, replies):
        super().__init__(replies)
        self.waiting_calls = 0

    @property
    def in_waiting(self) -> int:
        self.waiting_calls += 1
        return self._ready()


def test_a_paced_line_asks_in_waiting_three_times_and_reads_as_before():
    """A telemetry line of a known shape: in_waiting only for the stale-input check, after the first wake and
    after the margin's wake (the bytes after that are read as they come: a read of one arrives with it); the
    reads and the values as without the saving (the existing paced-reading bound: at most 4 reads)."""
    tel = [Command("PX"), Command("TM"), Command("VX"), Command("IQ")]
    replies = [f"{100000 + 7 * k};{4000000 + 8000 * k};{-36000 - k};0.125;".encode() for k in range(6)]
    port = CountingPort(replies)
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    for k in range(6):
        w0, r0 = port.waiting_calls, port.reads
        (r,) = transact_concurrently([(d, tel)], quiet_s=0.01)
        assert (r["PX"], r["TM"], r["VX"], r["IQ"]) == (100000 + 7 * k, 4000000 + 8000 * k, -36000 - k, 0.125)
        # done when the last byte arrived (a read of the bytes certain to come returns with the last one)
        assert r.t_done_ns - port.last_arrival_ns <= 10e9 / 57600
        if k:
            assert port.waiting_calls - w0 <= 3, port.waiting_calls - w0
            assert port.reads - r0 <= 4


def test_a_suspicious_last_reply_still_waits_for_its_question_mark():
    """``JV=5;`` answered ``\\x05;`` then ``?`` a byte later: the last reply may be the error byte of a
    ``<err>;?`` reply, so the whole-line path leaves it to the parser and its grace; the '?' makes it an error
    reply, and the driver asks EC."""
    port = TimedPort([b"\x05;?", b"21;"])
    d = ElmoDrive(port=port, name="d", echo=False, timeout_s=0.5, retries=0)
    (r,) = transact_concurrently([(d, [Command("JV", None, 5)])], quiet_s=0.01)
    assert isinstance(r, ElmoError) and r.code == 21


@pytest.mark.parametrize("answer", [b"12;40;0000;5;", b"12;4\xb00;5;"])
def test_a_garbled_whole_line_is_a_protocol_error(answer):
    """One ';' too many (a digit garbled into it) or a byte above 127: ElmoProtocolError, as the parser says."""
    cmds = [Command("PX"), Command("TM"), Command("VX")]
    d = ElmoDrive(port=ScriptedPort([(b"PX;TM;VX;", answer), (b";", b"")]), name="d", echo=False, timeout_s=0.1,
                  retries=0)
    (r,) = transact_concurrently([(d, cmds)], quiet_s=0.01)
    assert isinstance(r, ElmoProtocolError)


@pytest.mark.parametrize("text", ["-0.125", "+1.5", "0.0", "1.", ".5", "-.5", "1.5e3", "-2E-3", "12", "-0", "+7",
                                  "0012", "-007", "1.2.3", "-", "+", ".", "", " 12", "1 .5", "0x1F", "1_000", "inf",
                                  "nan", "--1", "+-1", "1.-5", "9" * 30, "-1." + "5" * 20])
def test_the_number_fast_paths_give_what_parse_value_gives(text):
    """The whole-line path reads [-]digits and [+-]digits.digits without parse_value: the same value and type as
    parse_value for those, and for everything else parse_value itself (VR takes text, so nothing is garbled)."""
    n = 3
    line = b"VR;" * n
    answer = (text + ";").encode() * n
    d = ElmoDrive(port=ScriptedPort([(line, answer)]), name="d", echo=False, timeout_s=0.1, retries=0)
    replies = d.transact([Command("VR")] * n)
    want = parse_value(text)
    assert [(type(v), v) if v == v else "nan" for v in replies.parsed] == \
        [(type(want), want) if want == want else "nan"] * n
    assert [r.value for r in replies] == [text] * n
