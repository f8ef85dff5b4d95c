"""The transport of one ELMO drive: a line of commands written to its serial port, the replies read back.

The port is anything with pyserial's interface (a real port, a pty, a URL handler such as ``elmosim://``, a test
double), and only that interface is used: ``write``, ``in_waiting``, ``read``, ``read_until``,
``reset_input_buffer`` and the ``timeout`` every read waits at most. One lock per drive serialises its
transactions, so two drives on two ports can be used from two threads at once, or from one thread with
``transact_concurrently`` (both lines written, then both read: one round trip for two drives).

Rules kept here:
- a transaction is one line written, then the replies read until each command has its reply;
- with echo on, the echo must match what was sent (else ``ElmoProtocolError``);
- an error reply raises ``ElmoError`` with the code its byte carries, confirmed with ``EC`` where the byte
  leaves a doubt (a code the driver does not know, a byte that is also framing);
- only idempotent commands are retried after a timeout or a garbled reply, and after an error code that a
  well-formed command cannot earn on its own (line noise: EC 32, 19, 162 — never "bad command", which a drive
  without that command answers); motion commands (BG, PA, PR, MO=1, JV, SV, ...) are never re-sent blindly.

The read loop: the bytes already there are read at once (``read(in_waiting)``); otherwise it blocks for the
bytes certain to come (the rest of an echo: ``read(n)``) or up to the next terminator (``read_until(b";")``).
Lines of the runner (``quiet_s`` given) are paced: the first look waits until as long after the write as the
last line of the same shape took, so a tick's replies are usually taken in one ``in_waiting`` and one ``read``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from itertools import repeat
from typing import Mapping, Sequence

import serial

from drivers.clock import Clock, RealClock
from drivers.elmo import codes
from drivers.elmo.errors import (
    ElmoConnectionError,
    ElmoError,
    ElmoException,
    ElmoProtocolError,
    ElmoTimeout,
)
from drivers.elmo.protocol import (
    ACTION_MNEMONICS,
    Command,
    ProtocolViolation,
    Reply,
    ReplyParser,
    Value,
    encode_line,
    parse_value,
)

# After a last reply that a byte still to come could turn into an error (``ReplyParser.open_end``), wait this many
# byte times (and GRACE_EXTRA_S: a USB adapter hands bytes over in frames) for it.
GRACE_BYTES = 3
GRACE_EXTRA_S = 0.002
# Lines whose encoding is kept (bytes, shape, value keys): a tick's few shapes; JV lines differ by value
LINE_CACHE_SIZE = 64
# Registers whose value is text; every other query answers a number (anything else is a garbled reply).
TEXT_REGISTERS = frozenset({"VR"})
# Error codes a command garbled on its way can earn (what a caller may count as line noise). Bad command (2) is one
# of them, but a drive that lacks the command answers it too: the driver does not retry it (RETRY_CODES).
NOISE_CODES = frozenset({codes.EC_COMMUNICATION, codes.EC_SYNTAX, codes.EC_BAD_COMMAND, codes.EC_BAD_NUMBER_FORMAT})
# Error codes a well-formed command never earns on its own: an idempotent line answered with one is sent again.
RETRY_CODES = NOISE_CODES - {codes.EC_BAD_COMMAND}
# What a failing port raises is not one type: pyserial's SerialException, OSError (EIO once a USB adapter is
# pulled), termios.error from tcflush/tcgetattr on a hung-up tty (not an OSError), ValueError from select or a read
# on a closed fd. Every port call here takes these for the port's failure (ElmoConnectionError naming the original
# type: the drive is then unreachable); only the port calls sit inside those try blocks. Anything else (a bug, an
# exception a signal handler raises in the middle of a read) is not a lost port: transact_concurrently keeps it
# apart from the other drives' lines and raises it after them.
try:
    import termios as _termios

    PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, ValueError, _termios.error)
except ImportError:  # pragma: no cover - Windows
    PORT_ERRORS = (serial.SerialException, OSError, ValueError)


def port_fault(exc: BaseException) -> str:
    """What a port call raised, as text: pyserial's and the OS's own messages as they are (``[Errno 5]
    Input/output error``), any other type named (``termios.error: (5, 'Input/output error')``)."""
    if isinstance(exc, (serial.SerialException, OSError)):
        return str(exc) or type(exc).__name__
    t = type(exc)
    mod = t.__module__.split(".")[0]
    return f"{t.__qualname__ if mod == 'builtins' else mod + '.' + t.__qualname__}: {exc}"


@dataclass(frozen=True)
class Sample:
    """Values of one batched read, all from the same instant of the drive.

    ``t_write_ns``/``t_done_ns`` bracket the transaction on the host clock; the drive sampled the values
    in between (after the line's last terminator reached it).
    """

    values: Mapping[str, Value]
    t_write_ns: int
    t_done_ns: int

    def __getitem__(self, key: str) -> Value:
        return self.values[key]


@dataclass
class DriveStats:
    transactions: int = 0
    retries: int = 0
    timeouts: int = 0
    protocol_errors: int = 0
    drive_errors: int = 0
    bytes_written: int = 0
    bytes_read: int = 0
    reads: int = 0
    """Looks at the port for reply bytes: one ``in_waiting`` and one read each (a grace look included)."""


class _Line:
    """A line written whose replies are still to be read.

    ``quiet_ns``: a reply begun and then quiet this long (ns) is incomplete for good: a terminator was garbled on
    the line, so a reply will never come — ElmoProtocolError at once instead of waiting for the deadline.
    ``wake_ns``: paced reading: the first look at the port (the replies' expected arrival). ``names``: the
    commands' value keys (``PX``, ``KP[2]``) for the line's Sample; ``text_ok``: per reply, whether its value may
    be text (an assignment's or action's, a text register's)."""

    __slots__ = ("parser", "text", "t_write_ns", "deadline_ns", "quiet_ns", "wake_ns", "shape", "names", "text_ok")

    def __init__(self, parser: ReplyParser, text: str, t_write_ns: int, deadline_ns: int, quiet_ns: int | None,
                 wake_ns: int | None, shape: str | None, names: tuple[str, ...], text_ok: tuple[bool, ...]) -> None:
        self.parser = parser
        self.text = text
        self.t_write_ns = t_write_ns
        self.deadline_ns = deadline_ns
        self.quiet_ns = quiet_ns
        self.wake_ns = wake_ns
        self.shape = shape
        self.names = names
        self.text_ok = text_ok


def _name(key: Command) -> str:
    return key.mnemonic if key.index is None else f"{key.mnemonic}[{key.index}]"


class _Replies(list):
    """The replies of a line (empty when only the values were wanted), with their values parsed once
    (``parsed``) and whether any is an error reply."""

    __slots__ = ("parsed", "has_error", "errors")
    parsed: list[Value | None]
    has_error: bool
    errors: dict[int, Reply]


def _new_sample(values: dict[str, Value], t_write_ns: int, t_done_ns: int, _new=object.__new__) -> Sample:
    """``Sample(values, t_write_ns, t_done_ns)`` without the frozen dataclass's ``__init__`` (three
    ``object.__setattr__`` calls); the same object (equal, same hash and repr). One per drive per tick."""
    s = _new(Sample)
    d = s.__dict__
    d["values"] = values
    d["t_write_ns"] = t_write_ns
    d["t_done_ns"] = t_done_ns
    return s


def _sample(cmds: Sequence[Command], replies: Sequence[Reply], t_write_ns: int, t_done_ns: int,
            names: Sequence[str] | None = None) -> Sample:
    """The one place every reply line becomes a Sample."""
    parsed = getattr(replies, "parsed", None)
    if parsed is None:
        parsed = [parse_value(r.value) for r in replies]
    if names is None:
        names = [_name(c) for c in cmds]
    return _new_sample(dict(zip(names, parsed)), t_write_ns, t_done_ns)


def _as_command(item: str | Command) -> Command:
    if isinstance(item, Command):
        return item
    text = item.strip().upper()
    if "[" in text:
        mn, rest = text.split("[", 1)
        return Command(mn, int(rest.rstrip("]")))
    return Command(text)


def _parse_values(values: list[bytes], text_ok: tuple[bool, ...], errors: dict[int, Reply]) -> list[Value | None]:
    """Each reply's value: ``[-]digits`` an int and ``[+-]digits.digits`` a float without a decode (what
    ``parse_value`` gives for them), else ``parse_value``; an error reply's None. Raises ValueError (index,
    text) for a value that is text where a number was expected (a garbled reply)."""
    parsed: list[Value | None] = []
    for k, p in enumerate(values):
        if errors and k in errors:
            parsed.append(None)
            continue
        if p.isdigit() or (p[:1] == b"-" and p[1:].isdigit()):
            parsed.append(int(p))
            continue
        if not p:  # an assignment's or action's answer: parse_value's ''
            if not text_ok[k]:
                raise ValueError(k, "")
            parsed.append("")
            continue
        a, dot, b = p.partition(b".")
        if dot and b.isdigit():
            s0 = a[:1]
            if a.isdigit() or ((s0 == b"-" or s0 == b"+") and a[1:].isdigit()):
                parsed.append(float(p))
                continue
        s = p.decode("ascii")
        v = parse_value(s)
        if type(v) is str and not text_ok[k]:
            raise ValueError(k, s)
        parsed.append(v)
    return parsed


class Transport:
    """One drive's serial line: transactions of command lines over a port with pyserial's interface.

    ``ElmoDrive`` is this plus the command API. ``clock``: the clock the reads wait on (default: the port's
    ``clock`` attribute if it has one, else the wall clock). ``error_order``: the drive's error-reply order
    (``"qsemi"`` = ``<err>?;``, ``"semiq"`` = ``<err>;?``) if known; None: both are accepted and the first
    error reply that shows it decides.
    """

    def __init__(self, port: serial.SerialBase, *, name: str = "drive", timeout_s: float = 0.2, echo: bool = True,
                 retries: int = 2, clock: Clock | None = None, baudrate: int | None = None,
                 error_order: str | None = None) -> None:
        self.port = port
        self.name = name
        self.timeout_s = float(timeout_s)
        self.echo = echo
        self.retries = int(retries)
        self.error_order = error_order
        self.clock: Clock = clock or getattr(port, "clock", None) or RealClock()
        self.stats = DriveStats()
        self._lock = threading.Lock()
        self._closed = False
        self._raw_got = b""  # the bytes of the last _raw_exchange
        self._pace: dict[str, int] = {}  # paced reading: line shape -> when (ns after the write) to look first
        self._whole: set[str] = set()  # paced reading: the shapes whose last line was whole at its first look
        # line text -> (bytes, shape, value keys, per reply: may it be text, the commands as bytes and as text,
        # per command: an assignment or action)
        self._lines: dict[str, tuple] = {}
        baud = getattr(port, "baudrate", None) or baudrate or 57600
        self._byte_time_s = 10.0 / float(baud)
        self._byte_ns = int(1e9 * self._byte_time_s)
        # reads block at most this long so that the overall deadline is kept closely
        try:
            port.timeout = min(self.timeout_s, 0.02)
        except Exception:  # pragma: no cover - exotic ports
            pass

    # ------------------------------------------------------------------ transactions
    def transact(self, commands: Sequence[Command]) -> list[Reply]:
        """Send ``commands`` on one line and return one reply each. Raises on any error reply."""
        return self._transact_timed(commands)[0]

    def _transact_timed(self, commands: Sequence[Command], quiet_s: float | None = None,
                        timeout_s: float | None = None) -> tuple[list[Reply], int, int]:
        if self._closed:
            raise ElmoConnectionError(self.name, "the drive object is closed; open a new ElmoDrive")
        commands = list(commands)
        idempotent = all(c.idempotent for c in commands)
        attempts = 1 + (self.retries if idempotent else 0)
        last_exc: ElmoException | None = None
        with self._lock:
            for attempt in range(attempts):
                if attempt:
                    self.stats.retries += 1
                try:
                    replies, t_write, t_done = self._receive(self._send(commands, quiet_s, timeout_s))
                except (ElmoTimeout, ElmoProtocolError) as exc:
                    last_exc = exc
                    if isinstance(exc, ElmoTimeout):
                        self.stats.timeouts += 1
                    else:
                        self.stats.protocol_errors += 1
                    self._drain()
                    continue
                if replies.has_error:
                    try:
                        self._raise_on_error(replies)
                    except ElmoError as exc:
                        # line noise the drive itself reported: harmless to repeat an idempotent line
                        if exc.code in RETRY_CODES and attempt + 1 < attempts:
                            last_exc = exc
                            continue
                        raise
                return replies, t_write, t_done
        assert last_exc is not None
        if not idempotent and isinstance(last_exc, ElmoTimeout):
            last_exc.args = (
                last_exc.args[0] + "; the command was NOT re-sent because it moves the motor or changes state —"
                " query the drive (MO, MS, PX) before deciding to send it again",
            )
        raise last_exc

    def _exchange(self, commands: Sequence[Command]) -> tuple[_Replies, int, int]:
        return self._receive(self._send(commands))

    def _send(self, commands: Sequence[Command], quiet_s: float | None = None,
              timeout_s: float | None = None) -> _Line:
        """Write the line of ``commands`` (stale input dropped first); its replies are read by ``_receive``."""
        texts = [c.text for c in commands]
        key = "".join(texts)
        cached = self._lines.get(key)
        if cached is None:
            if len(self._lines) >= LINE_CACHE_SIZE:  # lines with a new JV value each: keep it bounded
                self._lines.clear()
            line = key.encode("ascii") if key else encode_line(commands)  # (encode_line: "nothing to send")
            mns = [t[:2].upper() for t in texts]
            acts = tuple(["=" in t or mn in ACTION_MNEMONICS for t, mn in zip(texts, mns)])
            text_ok = tuple([a or mn in TEXT_REGISTERS for a, mn in zip(acts, mns)])
            shape = "".join([c.mnemonic + ("=" if c.value is not None else ";") for c in commands])
            cached = self._lines[key] = (line, shape, tuple([_name(c) for c in commands]), text_ok,
                                         [t.encode("ascii") for t in texts], texts, acts)
        line, shape_key, names, text_ok, encoded, texts, acts = cached
        port = self.port
        try:
            if port.in_waiting:
                port.reset_input_buffer()
        except PORT_ERRORS as exc:
            raise ElmoConnectionError(self.name, f"the port failed before {key!r} was written ({port_fault(exc)}); "
                                      "the drive or cable was lost") from exc
        try:
            t_write = self.clock.now_ns()
            port.write(line)
        except PORT_ERRORS as exc:
            raise ElmoConnectionError(self.name, f"write failed ({port_fault(exc)}); is the cable connected?") from exc
        stats = self.stats
        stats.transactions += 1
        stats.bytes_written += len(line)
        wake_ns = shape = None
        if quiet_s is not None:
            shape = shape_key
            est = self._pace.get(shape)
            if est is not None:
                wake_ns = t_write + est
        return _Line(ReplyParser(texts, self.echo, encoded, self.error_order, acts), key, t_write,
                     t_write + int((self.timeout_s if timeout_s is None else timeout_s) * 1e9),
                     None if quiet_s is None else int(quiet_s * 1e9), wake_ns, shape, names, text_ok)

    def _receive(self, f: _Line, want_replies: bool = True) -> tuple[_Replies, int, int]:
        """Read and parse the replies of the line ``f``; ``want_replies=False``: the values only (``parsed``,
        ``has_error``, ``errors``: what transact_concurrently makes a Sample of)."""
        clock = self.clock
        now_ns = clock.now_ns
        wake = f.wake_ns
        if wake is not None and now_ns() < wake:
            clock.sleep_until_ns(wake)
        parser = f.parser
        port = self.port
        quiet_ns = f.quiet_ns
        t_last = 0  # when bytes last came
        looked = False  # the last look at the port before a timeout or a quiet line is declared
        looks = 0  # passes of the loop below that read
        took_all = False  # the last read took what was there without waiting: the next one may wait at once
        n_replies = len(parser.commands)
        try:
            read, read_until = port.read, port.read_until
            while True:
                if len(parser.values) >= n_replies:  # every reply in (the last possibly open to a byte to come)
                    if not parser.open_end or not self._grace(parser, f):
                        try:
                            parser.finish()
                        except ProtocolViolation as exc:
                            raise ElmoProtocolError(str(exc), f.text, bytes(parser.buf), self.name) from None
                        break
                    continue
                looks += 1
                n = 0 if took_all else port.in_waiting
                if n:
                    took_all = True  # (what is there, without waiting: the next read may wait at once)
                    chunk = read(n)
                else:
                    took_all = False
                    chunk = read(parser.need) if parser.in_echo else read_until(b";")  # (an echo's rest: known)
                if chunk:
                    looked = False
                    try:
                        parser.feed(chunk)
                    except ProtocolViolation as exc:
                        raise ElmoProtocolError(str(exc), f.text, bytes(parser.buf), self.name) from None
                    if quiet_ns is not None:
                        t_last = now_ns()
                    continue
                now = now_ns()
                quiet = quiet_ns is not None and parser.buf and now - t_last >= quiet_ns
                if now < f.deadline_ns and not quiet:
                    continue
                if not looked:
                    # this process may have been off the CPU past the deadline (a loaded host) while the reply
                    # arrived: one last look at the port before calling it missing or garbled
                    looked = True
                    if port.in_waiting:
                        continue
                if now >= f.deadline_ns:
                    raise ElmoTimeout(f.text, (f.deadline_ns - f.t_write_ns) * 1e-9, bytes(parser.buf), self.name)
                raise ElmoProtocolError(
                    f"reply incomplete and the line quiet for {(now - t_last) * 1e-6:.0f} ms "
                    f"({len(parser.values)} of {len(parser.commands)} replies): a terminator was garbled",
                    f.text, bytes(parser.buf), self.name)
        except PORT_ERRORS as exc:
            raise ElmoConnectionError(self.name, f"read failed after {f.text!r} ({port_fault(exc)}); the drive or "
                                      "cable was lost") from exc
        t_done = now_ns()
        stats = self.stats
        stats.reads += looks
        stats.bytes_read += len(parser.buf)
        if f.shape is not None:
            byte = self._byte_ns
            wire = max(len(f.text), len(parser.buf)) * byte  # the line's bytes each way at the baud: a lower bound
            if wake is not None and looks == 1:
                # the whole line at the first look: it may have been there for a while; look earlier next time (a
                # look that finds a part of the line measures its end exactly): a byte time, and when the line
                # before was whole at its first look too, half the look's excess over the wire's lower bound if
                # that is more, so that a pace far too late comes back within a few lines, not a byte time a line
                ahead = wake - f.t_write_ns
                step = byte
                whole = self._whole
                if f.shape in whole:
                    half = (ahead - wire) // 2
                    if half > step:
                        step = half
                else:
                    whole.add(f.shape)
                est = ahead - step
                self._pace[f.shape] = est if est > 0 else 0
            elif looks == 1:
                # the whole line at the first look with no pace to go by (the host came to it late, e.g. after the
                # other drive's line failed and was drained): it may have been there for long, so t_done says
                # nothing; start from the wire's lower bound, which the next line's first look then measures from
                self._pace[f.shape] = wire
                self._whole.discard(f.shape)
            else:
                self._whole.discard(f.shape)
                took = t_done - f.t_write_ns
                if wake is not None and took > wake - f.t_write_ns + wire:
                    # longer after the first look than the whole line's bytes at the baud: the host or the drive
                    # stalled meanwhile (a pause of either's interpreter, a core busy elsewhere), which says nothing
                    # of the next line; the pace grows by at most that (a first look too early costs a look)
                    took = wake - f.t_write_ns + wire
                self._pace[f.shape] = took
        if parser.order_seen is not None and self.error_order is None:
            self.error_order = parser.order_seen
        errors = parser.errors
        try:
            parsed = _parse_values(parser.values, f.text_ok, errors)
        except ValueError as exc:
            k, s = exc.args
            raise ElmoProtocolError(f"garbled value {s!r} for {parser.commands[k]!r} (a number was expected)",
                                    f.text, bytes(parser.buf), self.name) from None
        replies = _Replies(parser.replies if want_replies else ())
        replies.parsed = parsed
        replies.has_error = bool(errors)
        replies.errors = errors
        return replies, f.t_write_ns, t_done

    def _grace(self, parser: ReplyParser, f: _Line) -> bool:
        """Wait a few byte times for a byte that would make the line's last reply an error; True if bytes came
        (fed to the parser)."""
        clock = self.clock
        clock.sleep_until_ns(clock.now_ns() + int((GRACE_BYTES * self._byte_time_s + GRACE_EXTRA_S) * 1e9))
        port = self.port
        self.stats.reads += 1
        n = port.in_waiting
        if not n:
            return False
        try:
            parser.feed(port.read(n))
        except ProtocolViolation as exc:
            raise ElmoProtocolError(str(exc), f.text, bytes(parser.buf), self.name) from None
        return True

    def _raise_on_error(self, replies: _Replies) -> None:
        """Raise ElmoError for the line's first error reply: the code its byte carries, confirmed with ``EC`` when
        that byte leaves a doubt (no byte, a framing byte, a code the driver does not know)."""
        errors = replies.errors
        if not errors:
            return
        self.stats.drive_errors += 1
        r = errors[min(errors)]
        code = r.error_byte
        confirmed = False
        if code is None or r.ambiguous or code == 0 or code not in codes.ERROR_MEANINGS:
            ec = self._query_ec_locked()
            if ec > 0:
                code, confirmed = ec, True
        raise ElmoError(-1 if code is None else code, r.command, self.name, error_byte=r.error_byte,
                        confirmed=confirmed)

    def _query_ec_locked(self) -> int:
        """EC, the drive's last error code (-1: it could not be read)."""
        for _ in range(1 + self.retries):
            try:
                replies, _, _ = self._exchange([Command("EC")])
            except (ElmoTimeout, ElmoProtocolError):
                self._drain()
                continue
            v = replies.parsed[0]
            return int(v) if not replies.has_error and isinstance(v, (int, float)) else -1
        return -1

    # ------------------------------------------------------------------ the line itself
    def drain(self) -> None:
        """After a garbled or missing reply: end any half-received command in the drive with a bare terminator
        (the drive ignores an empty command), let the line go quiet, discard what arrived. Port errors are
        ignored (the next transaction reports them)."""
        with self._lock:
            self._drain()

    def _drain(self) -> None:
        """``drain`` with the drive's lock held (or by a caller that owns the line)."""
        try:
            self.port.write(b";")
            quiet = max(0.002, 20 * self._byte_time_s)
            give_up = self.clock.now_ns() + int(max(0.05, 400 * self._byte_time_s) * 1e9)
            while True:
                self.clock.sleep(quiet)
                if not self.port.in_waiting:
                    break  # nothing arrived for `quiet`: the line is idle
                self.port.reset_input_buffer()
                if self.clock.now_ns() >= give_up:
                    break
        except PORT_ERRORS:
            pass

    def end_partial_message(self) -> None:
        """Write a bare terminator: it ends whatever half command the drive holds (a line cut short by an
        interrupted write) and is ignored by a drive that holds none. Whatever the drive answers to it is for
        the next transaction to discard. Errors are ignored (this precedes a shutdown)."""
        try:
            self.port.write(b";")
        except PORT_ERRORS:
            pass

    # ------------------------------------------------------------------ echo
    def set_echo(self, on: bool) -> None:
        """EO=1 / EO=0: the drive's echo on or off, and this driver's parsing with it.

        Echo off halves what a telemetry read costs on the line (``PX;TM;VX;IQ;`` answers ~37 bytes instead of
        ~49). Works whatever state the drive is in: the drive echoes ``EO=x;`` only if its echo was on when the
        line arrived, so the answer is ``EO=x;;`` or ``;`` — the first byte tells which. Garbled or missing:
        the line is drained and the echo state read back with ``EO;`` (answer ``EO;v;`` or ``v;``), retried.
        Raises ElmoProtocolError when the drive's echo state cannot be established.
        """
        want = 1 if on else 0
        cmd = f"EO={want};".encode("ascii")
        last = "no attempt"
        with self._lock:
            self._pace.clear()  # the replies' lengths change with the echo
            for attempt in range(1 + max(self.retries, 1)):
                self.stats.retries += attempt > 0  # (counted like transact's: a line ridden out shows)
                got = self._raw_exchange(cmd, (cmd + b";", b";"))
                if got is not None:
                    self.echo = bool(want)
                    return
                first = self._raw_got
                self._drain()
                got = self._raw_exchange(b"EO;", (b"EO;0;", b"EO;1;", b"0;", b"1;"))
                if got is not None:
                    self.echo = got.startswith(b"EO")
                    if got.endswith(f"{want};".encode()):
                        self.echo = bool(want)
                        return
                    last = f"EO reads {got!r} after EO={want}"
                elif first:
                    last = f"no clean answer to EO= (got {first!r})"
                else:
                    last = f"no reply within {self.timeout_s * 1000:.0f} ms to EO=" + (
                        f", then {self._raw_got!r} to EO;" if self._raw_got else " nor to EO;")
                self._drain()
        raise ElmoProtocolError(f"cannot set the drive's echo (EO={want}): {last}", f"EO={want};", port=self.name)

    def detect_echo(self) -> bool:
        """Read the drive's echo state with ``EO;`` (answer ``EO;1;`` with echo on, ``0;`` with it off) and parse
        with it from now on. The drive is not changed (a crashed run may have left it with ``EO=0``). Garbled or
        missing answers are drained and retried; raises ElmoProtocolError when no clean answer comes."""
        with self._lock:
            for attempt in range(1 + max(self.retries, 1)):
                self.stats.retries += attempt > 0
                got = self._raw_exchange(b"EO;", (b"EO;1;", b"EO;0;", b"0;", b"1;"))
                if got is not None:
                    if self.echo != got.startswith(b"EO"):
                        self._pace.clear()
                    self.echo = got.startswith(b"EO")
                    return self.echo
                self._drain()
        raise ElmoProtocolError("cannot read the drive's echo state: no clean answer to EO; (is it an ELMO drive "
                                "at this baud rate?)", "EO;", self._raw_got, port=self.name)

    def _raw_exchange(self, line: bytes, answers: tuple[bytes, ...]) -> bytes | None:
        """Write ``line`` and read a terminator at a time until the bytes equal one of ``answers`` (None: garbled
        or timed out)."""
        port = self.port
        try:
            if port.in_waiting:
                port.reset_input_buffer()
            port.write(line)
            self.stats.transactions += 1
            self.stats.bytes_written += len(line)
            got = b""
            deadline = self.clock.now_ns() + int(self.timeout_s * 1e9)
            while self.clock.now_ns() < deadline:
                got += port.read_until(b";")
                self.stats.reads += 1
                if not any(a.startswith(got) and a != got for a in answers):
                    break  # an answer, or bytes that cannot become one
            self.stats.bytes_read += len(got)
            self._raw_got = got  # (what came, for the caller's message when it is not an answer)
            return got if got in answers else None
        except PORT_ERRORS as exc:
            raise ElmoConnectionError(self.name, f"EO exchange failed ({port_fault(exc)}); is the cable "
                                      "connected?") from exc

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        """Close the port (idempotent). Does not move the motor; use ``safe_off`` or the context manager."""
        if self._closed:
            return
        self._closed = True
        try:
            self.port.close()
        except Exception:
            pass


def transact_concurrently(
    jobs: Sequence[tuple[Transport, Sequence[str | Command]]],
    *,
    quiet_s: float | None = None,
    timeout_s: float | None = None,
) -> list[Sample | ElmoException]:
    """One line to each of several drives, written back to back, then all replies read.

    The lines travel on separate serial ports at the same time, so two drives cost one round trip, not
    two — from a single thread, deterministic on a virtual clock. Entries of the result are a ``Sample`` or
    the exception that drive raised (a failed idempotent line is retried alone, as ``transact`` would).
    Locks are always released. ``quiet_s``: a reply begun and then silent this long is garbled for good
    (ElmoProtocolError at once rather than a timeout) — for lines of quick commands only, never SV/BH; such lines
    are paced (``Transport._receive``). ``timeout_s`` overrides the drives' own timeout for this line (a first,
    short attempt at a shutdown).
    """
    # the runner's lines are Commands already: converted only when some item is text
    # (a Command, or a subclass, is what _as_command returns unchanged: the same lists either way)
    cmd_lists = [cmds if all(map(isinstance, cmds, repeat(Command))) else [_as_command(c) for c in cmds]
                 for _, cmds in jobs]
    n_jobs = len(jobs)
    results: list[Sample | ElmoException | None] = [None] * n_jobs
    inflight: list[_Line | None] = [None] * n_jobs
    locked: list[bool] = [False] * n_jobs
    n_ok = 0  # lines answered (their Sample in results)
    # Each drive's line is isolated from every other's: a port failure is that drive's ElmoConnectionError (the
    # port calls raise nothing else), and anything else one drive's line raises (a bug) is kept until every other
    # line has been written and read, then raised.
    bug: BaseException | None = None
    try:
        for i in range(n_jobs):
            drive = jobs[i][0]
            if drive._closed:
                results[i] = ElmoConnectionError(drive.name, "the drive object is closed; open a new ElmoDrive")
                continue
            drive._lock.acquire()
            locked[i] = True
            try:
                inflight[i] = drive._send(cmd_lists[i], quiet_s, timeout_s)
            except ElmoException as exc:
                results[i] = exc
            except Exception as exc:  # noqa: BLE001 - raised below, after the other drives' lines
                bug = bug or exc
        for i in range(n_jobs):
            f = inflight[i]
            if f is None:
                continue
            drive = jobs[i][0]
            try:
                replies, t_w, t_d = drive._receive(f, False)
                if replies.has_error:
                    drive._raise_on_error(replies)
                # through _sample, the one place every reply line becomes a Sample (a seam the fault matrix uses)
                results[i] = _sample(cmd_lists[i], replies, t_w, t_d, f.names)
                n_ok += 1
            except (ElmoTimeout, ElmoProtocolError) as exc:
                if isinstance(exc, ElmoTimeout):
                    drive.stats.timeouts += 1
                else:
                    drive.stats.protocol_errors += 1
                drive._drain()
                results[i] = exc
            except ElmoException as exc:
                results[i] = exc
            except Exception as exc:  # noqa: BLE001 - raised below, after the other drives' lines
                bug = bug or exc
    finally:
        for i, (drive, _) in enumerate(jobs):
            if locked[i]:
                drive._lock.release()
    if bug is not None:
        raise bug
    if n_ok == n_jobs:
        return results  # type: ignore[return-value]
    # retry failed idempotent lines one by one (the normal path with its retries, under the same line rules)
    for i, ((drive, _), cmds) in enumerate(zip(jobs, cmd_lists)):
        r = results[i]
        if isinstance(r, (ElmoTimeout, ElmoProtocolError)) and all(c.idempotent for c in cmds) and drive.retries:
            drive.stats.retries += 1
            try:
                replies, t_w, t_d = drive._transact_timed(cmds, quiet_s, timeout_s)
                results[i] = _sample(cmds, replies, t_w, t_d)
            except ElmoException as exc:
                results[i] = exc
    return results  # type: ignore[return-value]
