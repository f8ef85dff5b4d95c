"""The simulated drive's command shortcuts against the general paths they skip.

``receive_command`` answers a plain query met before from a reply cache (``_REPLIES``: raw bytes -> reply
function), ``_execute`` reuses a checked assignment's left side (``_TARGETS``), ``evaluate`` reads a plain decimal
integer without the parser, and ``format_real`` clamps without ``max``/``min``. Each must give exactly what the
uncached path gives: the same reply bytes, the same command log, the same error codes, the same state.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.clock import VirtualClock
from drivers.elmo import codes
from sim_backends.plant import RigidPlant
from sim_backends.runtime import SimRuntime
from sim_backends.whistle import interpreter
from sim_backends.whistle.config import WhistleConfig
from sim_backends.whistle.errors import CommandError
from sim_backends.whistle.expressions import _Parser, evaluate
from sim_backends.whistle.interpreter import format_real


class _NoCache(dict):
    """A cache that never keeps anything: every command takes the general path."""

    def __setitem__(self, key, value) -> None:
        pass


def _rig():
    clock = VirtualClock()
    cfgs = [WhistleConfig(name="a", tm_skew_ppm=12.0, tm_offset_us=5_000)]
    rt = SimRuntime(RigidPlant(n_axes=1), cfgs, clock, seed=4)
    return rt, rt.drives[0]


# queries (plain, lower case, with whitespace, indexed, unknown, bad index), assignments (new left sides and met
# ones, expressions, out of range, empty), actions -- with the motor on so that PX/VX/IQ/TM move
SCRIPT = [b"MO=1", b"UM=5", b"PX", b"TM", b"VX", b"IQ", b"JV", b"MF", b"SR", b"px", b"P X", b"KP[2]", b"KP[9]",
          b"XQ", b"JV=2000", b"JV", b"BG", b"PX", b"IQ", b"TM", b"JV=-3000", b"JV=1e9", b"JV=", b"JV=2*1000+5",
          b"jv=0x10", b"KP[2]=120", b"KP[2]", b"EC", b"VR", b"SN[1]", b"PX", b"VX", b"ST", b"MO=0", b"PX", b"IQ"]


def _run(monkeypatch, cached: bool) -> tuple:
    if not cached:
        for name in ("_REPLIES", "_QUERIES", "_TARGETS"):
            monkeypatch.setattr(interpreter, name, _NoCache())
    rt, d = _rig()
    replies = []
    t = 0
    for rnd in range(3):  # the later rounds answer from the caches (when on)
        for text in SCRIPT:
            t += 1_700_000
            rt.advance_to(t)
            replies.append(d.receive_command(text, 0x3B, t))
    return replies, list(d.log), d.ec, d.internal_errors, rt.plant.crank_angle_rad(0)


def test_cached_commands_answer_as_the_general_path(monkeypatch):
    cached = _run(monkeypatch, cached=True)
    assert interpreter._REPLIES  # (the cache was used)
    assert interpreter._TARGETS
    uncached = _run(monkeypatch, cached=False)
    assert cached == uncached
    # and the answers are what the protocol says (hand-checked pieces)
    replies = cached[0]
    assert replies[SCRIPT.index(b"KP[9]")] == (True, b";" + bytes([codes.EC_BAD_INDEX]) + b"?;")
    assert replies[SCRIPT.index(b"JV=2000") + 1] == (True, b";2000;")


def test_a_cached_query_after_a_framing_error_still_answers_ec_32():
    """The cache is skipped while the message is corrupt (a dropped byte seen by the UART)."""
    rt, d = _rig()
    assert d.receive_command(b"MF", 0x3B, 1000)[1] == b";0;"
    assert d.receive_command(b"MF", 0x3B, 2000)[1] == b";0;"  # a hit
    assert d.receive_byte(0xF0, 3000, framing_error=True) == b""
    assert d.receive_command(b"MF", 0x3B, 4000)[1] == b";" + bytes([codes.EC_COMMUNICATION]) + b"?;"
    assert d.receive_command(b"MF", 0x3B, 5000)[1] == b";0;"


def _parse(text: str):
    """The expression parser alone (what ``evaluate`` did for every value before its integer shortcut)."""
    p = _Parser(text, lambda name, index: 7)
    v = p.expr()
    if p.i != len(text):
        raise CommandError(codes.EC_SYNTAX, "trailing")
    return v


def _outcome(fn, text):
    try:
        v = fn(text)
        return type(v), v
    except CommandError as exc:
        return "error", exc.code


@settings(max_examples=300, deadline=None)
@given(text=st.one_of(
    st.integers(-(2**33), 2**34).map(str),
    st.from_regex(r"-?0*[0-9]{1,12}", fullmatch=True),
    st.from_regex(r"-?[0-9]{0,3}[.eE+x]?[0-9]{0,3}", fullmatch=True).filter(bool),
))
def test_integer_shortcut_of_evaluate_matches_the_parser(text):
    assert _outcome(lambda s: evaluate(s, lambda n, i: 7), text) == _outcome(_parse, text)


def test_integer_shortcut_hand_values():
    lookup = lambda n, i: 0  # noqa: E731
    assert evaluate("0042", lookup) == 42
    assert evaluate("-2147483648", lookup) == -(2**31)
    assert evaluate("4294967295", lookup) == 2**32 - 1  # a positive literal may use all 32 bits
    with pytest.raises(CommandError) as e:
        evaluate("-2147483649", lookup)
    assert e.value.code == codes.EC_OUT_OF_RANGE
    with pytest.raises(CommandError) as e:
        evaluate("4294967296", lookup)
    assert e.value.code == codes.EC_TOO_LONG_NUMBER


def _format_real_reference(x: float) -> str:
    """``format_real`` as it was written before (``max``/``min`` clamp, ``struct.pack``)."""
    if not math.isfinite(x):
        x = 0.0
    x = max(-3.4e38, min(3.4e38, x))
    x = struct.unpack("<f", struct.pack("<f", x))[0]
    s = f"{x:.7g}"
    if "e" in s:
        mant, exp = s.split("e")
        if "." not in mant:
            mant += ".0"
        return f"{mant}e{exp}"
    if "." not in s:
        s += ".0"
    return s


@settings(max_examples=300, deadline=None)
@given(x=st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([3.4e38, -3.4e38, 3.41e38, -1e39, 0.0, -0.0, 1e-45, 150.0, 0.55])))
def test_format_real_matches_its_previous_form(x):
    assert format_real(x) == _format_real_reference(x)


def test_format_real_hand_values():
    assert format_real(float("nan")) == "0.0"
    assert format_real(float("inf")) == "0.0"
    assert format_real(1e39) == "3.4e+38"
    assert format_real(0.55) == "0.55"
