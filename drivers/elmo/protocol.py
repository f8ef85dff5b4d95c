"""The SimplIQ ASCII protocol as pure functions: encoding commands, parsing replies. No I/O here.

Framing (``shared/reference/elmo-simpliq-protocol.md``): a command is a two-letter mnemonic, an optional
``[index]``, an optional ``=value`` and a terminator (``;`` or CR). With echo on, the drive echoes every
character, then sends the value and ``;``. An error reply carries an error byte and ``?`` instead of a
value; the order varies between sources, so both ``<err>?;`` and ``<err>;?`` are recognised. The host then
queries ``EC`` for the code.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cached_property
from typing import Iterable, Sequence, Union

Value = Union[int, float, str]

TERMINATOR = ";"
_MNEMONIC_RE = re.compile(r"^[A-Za-z]{2}$")
_INT_RE = re.compile(r"^[+-]?\d+$")
# a byte that sends ReplyParser.feed byte by byte: non-ASCII, '?' (error replies), CR, LF (one search, not four)
_SLOW_BYTE = re.compile(rb"[?\r\n\x80-\xff]")
_FLOAT_RE = re.compile(r"^[+-]?(\d+\.\d*|\.\d+|\d+)([eE][+-]?\d+)?$")

MAX_VALUE_BYTES = 1 << 17  # a recorder upload (BH) of 16384 samples in hex fits
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

# Commands with side effects beyond setting a value: never re-sent blindly, even without "=".
ACTION_MNEMONICS = frozenset({"BG", "ST", "SV", "LD", "RS", "XQ", "KL", "HX", "BH"})
# Assignments that must never be repeated automatically (motion, state changes, persistent effects).
NEVER_RESEND = frozenset({"BG", "PA", "PR", "MO", "JV", "SV", "TC", "PX", "PY", "SP", "UM", "BH", "RR", "TM",
                          "BT", "EO"})
# Assignments that are safe to repeat: setting the same value twice has the same effect as once.
SAFE_REPEAT_ASSIGN = {("MO", 0)}


@dataclass(frozen=True)
class Command:
    """One SimplIQ command. ``value is None`` means a query (or a bare action such as ``BG``)."""

    mnemonic: str
    index: int | None = None
    value: Value | None = None

    @cached_property
    def text(self) -> str:
        """The encoded command (computed once, at first use; a Command is immutable). Kept in the instance's
        ``__dict__``, so later reads are plain attribute reads (a telemetry line reads half a dozen per tick)."""
        return encode_command(self.mnemonic, self.index, self.value)

    @property
    def is_query(self) -> bool:
        return self.value is None and self.mnemonic.upper() not in ACTION_MNEMONICS

    @property
    def idempotent(self) -> bool:
        """True when sending it twice is harmless, so a lost reply may be retried: queries, and assignments
        of plain parameters (a gain, a limit, a profile value: setting it twice is setting it once) — never
        an action (BG, ST, SV, ...) or an assignment that moves or changes state (PA, PR, JV, MO=1, UM, PX, TC)."""
        mn = self.mnemonic.upper()
        if self.value is None:
            return mn not in ACTION_MNEMONICS
        if (mn, self.value) in SAFE_REPEAT_ASSIGN:
            return True
        return mn not in NEVER_RESEND and mn not in ACTION_MNEMONICS


def format_value(value: Value) -> str:
    """Format a value the way the drive parses it: ints without a decimal point, reals with one.

    ``150`` -> ``150``; ``150.0`` -> ``150.0``; ``1e7`` (a float) -> ``10000000.0``; ``2.5e-05`` stays in
    exponent form. Booleans are sent as 0/1. NaN and infinity are refused.
    """
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        if not INT32_MIN <= value <= INT32_MAX:
            raise ValueError(f"integer {value} does not fit the drive's 32-bit range [{INT32_MIN}, {INT32_MAX}]")
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot send {value!r} to the drive: only finite numbers")
        s = f"{value:.9g}"
        if "e" in s:
            mant, exp = s.split("e")
            return f"{mant}e{int(exp)}"
        if "." not in s:
            s += ".0"
        elif s.endswith("."):
            s += "0"
        return s
    if isinstance(value, str):
        if not value or any(c in value for c in ";\r\n") or not value.isascii():
            raise ValueError(f"invalid value text {value!r}: must be non-empty ASCII without ';' or CR")
        return value
    raise TypeError(f"cannot send a {type(value).__name__} to the drive: use int, float or str")


def encode_command(mnemonic: str, index: int | None = None, value: Value | None = None) -> str:
    """``encode_command("KP", 2, 150)`` -> ``"KP[2]=150;"``. Mnemonics are sent upper case."""
    if not isinstance(mnemonic, str) or not _MNEMONIC_RE.match(mnemonic):
        raise ValueError(f"invalid mnemonic {mnemonic!r}: must be two letters, e.g. 'PX'")
    text = mnemonic.upper()
    if index is not None:
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise ValueError(f"invalid index {index!r} for {text}: must be a non-negative integer")
        text += f"[{index}]"
    if value is not None:
        text += "=" + format_value(value)
    return text + TERMINATOR


def encode_line(commands: Iterable[Command]) -> bytes:
    """Several commands on one line, e.g. ``PX;VX;IQ;TM;`` (one round trip, values from one instant)."""
    line = "".join(c.text for c in commands)
    if not line:
        raise ValueError("nothing to send: the command list is empty")
    return line.encode("ascii")


def parse_command(text: str) -> Command:
    """Parse ``"KP[2]=150"`` or ``"px"`` (without terminator) into a Command; inverse of ``encode_command``."""
    m = re.match(r"^\s*([A-Za-z]{2})(?:\[(\d+)\])?(?:=(.+))?\s*$", text.rstrip(";\r"))
    if not m:
        raise ValueError(f"not a SimplIQ command: {text!r}")
    mn, idx, val = m.group(1).upper(), m.group(2), m.group(3)
    value: Value | None = None
    if val is not None:
        value = parse_value(val)
    return Command(mn, int(idx) if idx is not None else None, value)


def parse_value(text: str) -> Value:
    """A reply value: int if it has no decimal point or exponent, float if it does, else the text."""
    t = text.strip()
    if t.isascii():
        if t.isdigit() or (t[:1] in ("-", "+") and t[1:].isdigit()):
            return int(t)  # the common case, without a regex (same result as _INT_RE)
        # ASCII text that is not [+-]digits matches neither _INT_RE nor, without a '.' or an exponent, _FLOAT_RE
        if ("." in t or "e" in t or "E" in t) and _FLOAT_RE.match(t):
            return float(t)
    elif _INT_RE.match(t):  # non-ASCII digits (\d): as the patterns always took them
        return int(t)
    elif _FLOAT_RE.match(t):
        return float(t)
    if t.lower().startswith("0x"):
        try:
            return int(t, 16)
        except ValueError:
            pass
    return t


@dataclass(frozen=True)
class Reply:
    """The answer to one command of a line."""

    command: str  # as sent, with terminator
    value: str  # the text between echo and ';' ('' for assignments and actions)
    error: bool = False
    error_byte: int | None = None


def _plain_reply(command: str, value: str, _new=object.__new__) -> Reply:
    """``Reply(command, value, False, None)`` at half the cost of the frozen dataclass's ``__init__`` (its four
    ``object.__setattr__`` calls); the same object (equal, same hash). A telemetry line parses a dozen."""
    r = _new(Reply)
    d = r.__dict__
    d["command"] = command
    d["value"] = value
    d["error"] = False
    d["error_byte"] = None
    return r


class ReplyParser:
    """Incremental parser of the replies to one line of commands.

    Feed it the received bytes as they come; ``done`` turns true when every command has its reply.
    Raises ``ValueError`` subclasses through ``ProtocolViolation`` when the bytes cannot be a reply
    (echo mismatch, bytes outside 0..127, more data than expected).
    """

    def __init__(self, commands: Sequence[str], echo: bool = True, encoded: Sequence[bytes] | None = None) -> None:
        self.commands = list(commands)
        # ``encoded``: the commands as bytes, if the caller has them already; needed with echo on only (the echo
        # is compared with them)
        self._cmd_bytes = (encoded if encoded is not None
                           else [c.encode("latin-1") for c in self.commands] if echo else [])
        self.echo = echo
        self.replies: list[Reply] = []
        self._i = 0  # index of the command whose reply is being read
        self._stage = "echo" if echo else "value"
        self._echo_pos = 0
        self._value = bytearray()
        self.pending_semiq = False  # last reply complete, but a trailing '?' (semiq order) may still follow

    @property
    def done(self) -> bool:
        return self._i >= len(self.commands)

    def min_remaining(self) -> int:
        """A lower bound on the bytes still to come: the rest of the echo, and at least ``;`` per reply.
        Reading this many never reads past the replies, and saves a read call per byte."""
        left = len(self.commands) - self._i
        if left <= 0:
            return 0
        if not self.echo:
            return left  # a ';' per reply still to come
        n = 0
        cmd = self.commands[self._i]
        if self._stage == "echo":
            n += len(cmd) - self._echo_pos
        n += 1
        for c in self.commands[self._i + 1:]:
            n += (len(c) if self.echo else 0) + 1
        return n

    def feed(self, data: bytes) -> None:
        """Consume received bytes. Plain ASCII without '?', CR or LF (the usual case) is taken a slice at a
        time — echo compared by slice, values split at ';' — anything else byte by byte, with the same result."""
        if not data:
            return
        if self._i >= len(self.commands) or _SLOW_BYTE.search(data) is not None:
            for b in data:
                self._feed_byte(b)
            return
        if self.echo:
            self._feed_fast(bytes(data))
        else:
            self._feed_values(bytes(data))

    def _feed_fast(self, data: bytes) -> None:
        if not self.echo:
            self._feed_values(data)
            return
        i, n = 0, len(data)
        cmds = self._cmd_bytes
        while i < n:
            if self.done:
                for b in data[i:]:
                    self._feed_byte(b)  # raises: bytes after the last reply
                return
            if self._stage == "echo":
                cmd = cmds[self._i]
                pos = self._echo_pos
                take = min(len(cmd) - pos, n - i)
                if data[i:i + take] != cmd[pos:pos + take]:
                    for b in data[i:]:
                        self._feed_byte(b)  # raises the exact echo mismatch
                    return
                i += take
                pos += take
                if pos == len(cmd):
                    self._stage = "value"
                    self._echo_pos = 0
                else:
                    self._echo_pos = pos
                continue
            j = data.find(b";", i)
            if j < 0:
                self._value += data[i:]
                if len(self._value) > MAX_VALUE_BYTES:
                    raise ProtocolViolation(f"reply value longer than {MAX_VALUE_BYTES} bytes without ';'")
                return
            self._value += data[i:j]
            if len(self._value) > MAX_VALUE_BYTES:
                raise ProtocolViolation(f"reply value longer than {MAX_VALUE_BYTES} bytes without ';'")
            self._finish_value()
            i = j + 1

    def _feed_values(self, data: bytes) -> None:
        """Echo off, plain ASCII without '?', CR or LF: the values are the pieces between the ';' — one split
        for the whole chunk (a tick's replies arrive in one or two chunks). More pieces than replies still to
        come: byte by byte, which raises the exact error."""
        parts = data.split(b";")
        tail = parts.pop()  # after the last ';': the start of a value still to come
        commands, replies = self.commands, self.replies
        i = self._i
        if len(parts) > len(commands) - i:
            for b in data:
                self._feed_byte(b)
            return
        if parts:
            if self._value:  # the first piece ends a value begun in an earlier chunk
                parts[0] = bytes(self._value) + parts[0]
                self._value.clear()
                if parts[0].endswith(b"?"):  # cannot be: '?' goes byte by byte; kept exact all the same
                    self._value += parts[0]
                    self._finish_value()
                    i = self._i
                    parts = parts[1:]
            for p in parts:
                if len(p) > MAX_VALUE_BYTES:
                    raise ProtocolViolation(f"reply value longer than {MAX_VALUE_BYTES} bytes without ';'")
                replies.append(_plain_reply(commands[i], p.decode("ascii")))
                i += 1
            self._i = i
            if i >= len(commands):
                self.pending_semiq = self.last_may_be_error()
                for b in tail:
                    self._feed_byte(b)  # bytes after the last reply: the exact error (or a semiq '?')
                return
        if tail:
            self._value += tail
            if len(self._value) > MAX_VALUE_BYTES:
                raise ProtocolViolation(f"reply value longer than {MAX_VALUE_BYTES} bytes without ';'")

    def _feed_byte(self, b: int) -> None:
        if b > 127:
            raise ProtocolViolation(f"byte 0x{b:02X} outside the 7-bit range (line noise or wrong baud rate)")
        if self.done:
            if b == ord("?") and self.replies and not self.replies[-1].error:
                self._mark_last_error()
                self.pending_semiq = False
                return
            raise ProtocolViolation(f"unexpected byte {bytes([b])!r} after the last reply")
        cmd = self.commands[self._i]
        if self._stage == "echo":
            # a '?' right where the next echo should start finishes an error reply in '<err>;?' order
            if self._echo_pos == 0 and b == ord("?") and self.replies and not self.replies[-1].error:
                self._mark_last_error()
                return
            expected = ord(cmd[self._echo_pos])
            if b != expected:
                got = cmd[: self._echo_pos] + chr(b)
                raise ProtocolViolation(f"echo mismatch: sent {cmd!r}, echo began {got!r}")
            self._echo_pos += 1
            if self._echo_pos == len(cmd):
                self._stage = "value"
                self._echo_pos = 0
            return
        # value stage
        if not self.echo and not self._value and b == ord("?") and self.replies and not self.replies[-1].error:
            self._mark_last_error()
            return
        if b == ord(";"):
            self._finish_value()
            return
        if b in (0x0D, 0x0A) and not self._value:
            return  # tolerate a stray CR/LF between replies
        self._value.append(b)
        if len(self._value) > MAX_VALUE_BYTES:
            raise ProtocolViolation(f"reply value longer than {MAX_VALUE_BYTES} bytes without ';'")

    def _finish_value(self) -> None:
        raw = bytes(self._value)
        cmd = self.commands[self._i]
        if raw.endswith(b"?"):
            err = raw[:-1]
            self.replies.append(Reply(cmd, raw.decode("ascii"), True, err[0] if err else None))
        else:
            self.replies.append(Reply(cmd, raw.decode("ascii"), False, None))
        self._value.clear()
        self._i += 1
        self._stage = "echo" if self.echo else "value"
        if self.done:
            self.pending_semiq = self.last_may_be_error()

    def _mark_last_error(self) -> None:
        last = self.replies[-1]
        eb = last.value.encode("ascii")
        self.replies[-1] = Reply(last.command, last.value, True, eb[0] if eb else None)

    def last_may_be_error(self) -> bool:
        """Could the last reply be the error byte of a ``<err>;?`` reply whose ``?`` has not come yet?

        An assignment or action answers with an empty value, so any value there is suspicious; a query's
        value is printable text, so a control character (most error bytes) is suspicious too.
        """
        if not self.replies:
            return False
        last = self.replies[-1]
        if last.error:
            return False
        cmd = last.command
        is_assign_or_action = "=" in cmd or cmd[:2].upper() in ACTION_MNEMONICS
        if is_assign_or_action:
            return last.value != ""
        return len(last.value) == 1 and not last.value.isalnum() and last.value not in "+-."


class ProtocolViolation(ValueError):
    """The received bytes cannot be a reply to what was sent."""


def split_replies(sent: str, received: bytes, echo: bool = True) -> list[Reply]:
    """Parse a complete exchange at once (tests and tools): ``split_replies("PX;MS;", b"PX;12;MS;0;")``."""
    cmds = split_line(sent)
    p = ReplyParser(cmds, echo=echo)
    p.feed(received)
    if not p.done:
        raise ProtocolViolation(f"incomplete reply: {received!r} for {sent!r}")
    return p.replies


def split_line(line: str) -> list[str]:
    """``"PX;VX;"`` -> ``["PX;", "VX;"]`` (each with its terminator)."""
    out: list[str] = []
    cur = ""
    for ch in line:
        cur += ch
        if ch in ";\r":
            out.append(cur)
            cur = ""
    if cur:
        raise ValueError(f"line {line!r} does not end with a terminator")
    return out
