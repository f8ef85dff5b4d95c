"""The RS232 line between a host and a simulated drive: wire time, latency, jitter and faults.

A ``WireLink`` sits between a transport (the in-process pyserial handler or a pty server) and a
``WhistleDrive``. It computes when each byte reaches the drive and when each byte of the drive's answer
reaches the host, at 10 bit times per byte each way (8N1), with the drive's transmitter busy while it sends.
It also injects faults: dropped or corrupted bytes, a stalled reply, a disconnect, and a baud-rate mismatch
(a host at the wrong baud sees only garbage, which is how ``probe()`` finds the baud).

All times are ns on the link's clock (virtual or real).

Cost model (the in-process simulator must run many times faster than real time): the drive acts only at a
terminator, so a line costs ONE scheduled runtime event per command (at its terminator's arrival), not one per
byte. The other bytes wait in the link (``_to_drive``) and are handed to the drive lazily, in order, with their
own arrival times: by their command's event, or once the runtime has processed events up to their arrival
(``SimRuntime.processed_ns``) as soon as anything looks at the link. Towards the host, bytes are kept in runs
of equally spaced arrivals (``_to_host``: ``[first_arrival_ns, bytes, read_pos]``, one byte time apart), so
``in_waiting``/``read`` count what has arrived arithmetically. Everything the host sees (bytes and their
virtual arrival times), the order of the random draws of the fault injection and what the drive executes when
are the same as handing every byte to the drive as its own event (pinned by ``tests/sim_transport``).

Per host call: ``ready_count``/``pop_ready`` skip the runtime when no event is due (its early out inlined),
``read_virtual`` (the handler's read on a virtual clock) pops bytes that are there already under one lock, a
host write schedules its terminators in one ``SimRuntime.schedule_many`` (found by ``bytes.find``), and a
terminator's event runs under the runtime's lock without taking it again.
"""

from __future__ import annotations

import random
import threading
from collections import deque
from dataclasses import dataclass
from functools import partial

import serial


@dataclass
class WireConfig:
    """Line settings and fault injection of one link."""

    baud: int = 57600
    """The drive's baud rate; a host at another rate gets garbage both ways."""
    emulate_wire_time: bool = True
    """10 bit times per byte each way; off = infinitely fast line (pure logic tests)."""
    latency_us: float = 0.0
    """Fixed delay of every byte towards the host (USB-serial adapters buffer ~0.1–1 ms)."""
    jitter_us: float = 0.0
    """Mean of an exponential random extra delay added to each answer of the drive."""
    drop_prob: float = 0.0
    """Probability that a byte is lost, per byte and direction."""
    corrupt_prob: float = 0.0
    """Probability that a byte has one bit flipped, per byte and direction."""
    seed: int | None = 0

    def validate(self) -> "WireConfig":
        if self.baud <= 0:
            raise ValueError(f"wire baud must be positive, got {self.baud}")
        for name in ("drop_prob", "corrupt_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"wire {name} must be within [0, 1], got {v}")
        for name in ("latency_us", "jitter_us"):
            if getattr(self, name) < 0:
                raise ValueError(f"wire {name} must be >= 0, got {getattr(self, name)}")
        return self


@dataclass
class WireStats:
    host_bytes: int = 0
    drive_bytes: int = 0
    dropped: int = 0
    corrupted: int = 0


_TERMINATORS = (0x3B, 0x0D)  # ';' and CR: the bytes at which a drive acts (sim_backends.whistle.interpreter)


class LinkDisconnected(serial.SerialException):
    """The simulated cable was pulled."""


def reply_arrivals(t_ns: int, n: int, stall_ns: int, tx_free_ns: int, last_arrival_ns: int, byte_ns: int,
                   latency_ns: int, processing_ns: int, jitter_ns: int) -> tuple[int, int | None, int, int]:
    """When an answer of ``n`` >= 1 bytes produced at ``t_ns`` reaches the host, with no line faults (pure).

    The first byte (the terminator's echo, or the whole answer's start) leaves as soon as the drive's transmitter
    is free and no stall holds it; the rest leaves ``processing_ns + jitter_ns`` after ``t_ns`` at the earliest,
    then back to back. Arrivals are ``latency_ns`` later and never before the previous byte's. Returns (arrival
    of the first byte, arrival of the second (None if ``n`` == 1), when the transmitter is free again, arrival of
    the last byte) -- the closed form of the per-byte rule in ``WireLink._queue_from_drive``."""
    depart = t_ns if t_ns > stall_ns else stall_ns
    if depart < tx_free_ns:
        depart = tx_free_ns
    free = depart + byte_ns
    a0 = free + latency_ns
    if a0 < last_arrival_ns:
        a0 = last_arrival_ns
    if n == 1:
        return a0, None, free, a0
    depart = t_ns + processing_ns + jitter_ns
    if depart < stall_ns:
        depart = stall_ns
    if depart < free:
        depart = free
    a1 = depart + byte_ns + latency_ns
    if a1 < a0:
        a1 = a0
    return a0, a1, depart + (n - 1) * byte_ns, a1 + (n - 2) * byte_ns


class WireLink:
    """One host <-> drive line. Thread-safe (lock order: the drive's/runtime's lock, then the link's)."""

    def __init__(self, drive, config: WireConfig | None = None, clock=None) -> None:
        self.drive = drive
        self.config = (config or WireConfig()).validate()
        self.clock = clock
        self._stats = WireStats()
        self.connected = True
        self._rng = random.Random(self.config.seed)
        self._lock = threading.Lock()
        # towards the host: runs of bytes one byte time apart, [first_arrival_ns, bytearray, next unread index]
        self._to_host: deque[list] = deque()
        # towards the drive, not yet handed to it:
        # [first_arrival_ns, bytes, next index, stream index of byte 0, stream index after the held bytes]
        self._to_drive: deque[list] = deque()
        self._stream = 0  # stream index of the next byte queued towards the drive
        self._host_tx_free = 0
        self._drive_tx_free = 0
        self._last_arrival = 0
        self._stall_until = 0
        self._byte_ns = int(round(10e9 / self.config.baud)) if self.config.emulate_wire_time else 0
        self._latency_ns = int(self.config.latency_us * 1000)
        delay_us = getattr(getattr(drive, "config", None), "processing_delay_us", 0.0) or 0.0
        self._processing_ns = int(delay_us * 1000)
        runtime = getattr(drive, "runtime", None)
        self._runtime = runtime if runtime is not None and hasattr(runtime, "schedule") else None
        self._drive_lock = getattr(self._runtime, "lock", None) or threading.RLock()
        # the runtime runs its events holding its lock; where that is the drive's lock too, an event of this
        # link needs no lock round trip of its own
        self._events_hold_drive_lock = (self._runtime is not None
                                        and getattr(self._runtime, "lock", None) is self._drive_lock)
        self._receive_text = getattr(drive, "receive_text", None)
        self._receive_command = getattr(drive, "receive_command", None)

    @property
    def stats(self) -> WireStats:
        """Byte and fault counts (bytes that have reached the drive by now are counted first)."""
        self._catch_up()
        return self._stats

    # ------------------------------------------------------------------ faults
    def disconnect(self) -> None:
        """Pull the cable: every later read or write of the host fails."""
        self._catch_up()
        with self._lock:
            self.connected = False
            self._to_host.clear()

    def reconnect(self) -> None:
        self._catch_up()
        with self._lock:
            self.connected = True

    def stall(self, seconds: float, t_ns: int | None = None) -> None:
        """Hold every answer due in the next ``seconds`` until the stall ends (a drive busy elsewhere)."""
        now = self._now(t_ns)
        self._catch_up()
        with self._lock:
            self._stall_until = max(self._stall_until, now + int(seconds * 1e9))

    def set_faults(self, *, drop_prob: float | None = None, corrupt_prob: float | None = None) -> None:
        self._catch_up()
        with self._lock:
            if drop_prob is not None:
                self.config.drop_prob = drop_prob
            if corrupt_prob is not None:
                self.config.corrupt_prob = corrupt_prob
            self.config.validate()

    # ------------------------------------------------------------------ host side
    def host_write(self, data: bytes, t_ns: int | None = None, host_baud: int | None = None) -> int:
        """The host sends ``data`` starting at ``t_ns``. Returns when its last byte has left the host.

        Each byte reaches the drive one byte time after the previous one. With a drive that belongs to a
        ``SimRuntime`` each terminator is scheduled there (one event per command), so the commands of several
        links are executed in true-time order; otherwise (plain test drives) the bytes are delivered at once.
        Line faults are decided here, per byte, as the bytes are sent."""
        now = t_ns if type(t_ns) is int else self._now(t_ns)
        if type(data) is not bytes:
            data = bytes(data)
        runtime = self._runtime
        if runtime is None:
            return self._host_write_immediate(data, now, host_baud)
        if self._to_drive:
            self._catch_up()
        byte = self._byte_ns
        events: list[tuple[int, int]] = []
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            cfg = self.config
            mismatch = host_baud is not None and host_baud != cfg.baud and int(host_baud) != cfg.baud
            t = self._host_tx_free
            if t < now:
                t = now
            n = len(data)
            self._stats.host_bytes += n
            if not n:
                self._host_tx_free = t
                return t
            if not mismatch and not cfg.drop_prob and not cfg.corrupt_prob:
                runs = ((t + byte, data, self._stream),)
                self._stream += n
                t += n * byte
            else:  # per byte, in order: the same random draws as ever
                runs = []
                cur = bytearray()
                t_cur = base = 0
                for b in data:
                    t += byte
                    if mismatch:
                        b = _garble(b)
                    else:
                        b, lost = self._line_fault(b)
                        if lost:
                            if cur:
                                runs.append((t_cur, bytes(cur), base))
                                cur = bytearray()
                            continue
                    if not cur:
                        t_cur, base = t, self._stream
                    cur.append(b)
                    self._stream += 1
                if cur:
                    runs.append((t_cur, bytes(cur), base))
            self._host_tx_free = t
            q = self._to_drive
            done = runtime.processed_ns
            for t0, chunk, base in runs:
                held = 0
                if t0 <= done:
                    # bytes arriving at or before what the runtime has processed already (a host writing "in
                    # the past" of a simulation run ahead, or no wire time): each its own event, as ever
                    held = len(chunk) if byte == 0 else min(len(chunk), (done - t0) // byte + 1)
                    events.extend((t0 + k * byte, base + k) for k in range(held))
                # [first arrival, bytes, next index, stream index of byte 0, end of the held bytes, all 7-bit]
                q.append([t0, chunk, 0, base, base + held, chunk.isascii()])
                # the terminators from the held bytes on, in order (found by bytes.find, not a loop over bytes)
                k_sc = chunk.find(b";", held)
                k_cr = chunk.find(b"\r", held)
                while k_sc >= 0 or k_cr >= 0:
                    if k_cr < 0 or 0 <= k_sc < k_cr:
                        k, k_sc = k_sc, chunk.find(b";", k_sc + 1)
                    else:
                        k, k_cr = k_cr, chunk.find(b"\r", k_cr + 1)
                    events.append((t0 + k * byte, base + k))
        if events:
            on_term = self._on_terminator
            runtime.schedule_many([(t_term, partial(on_term, idx)) for t_term, idx in events])
        return t

    def _host_write_immediate(self, data: bytes, now: int, host_baud: int | None) -> int:
        """A drive outside a runtime: every byte delivered at once (with its arrival time)."""
        deliveries: list[tuple[int, int]] = []
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            mismatch = host_baud is not None and int(host_baud) != self.config.baud
            t = max(now, self._host_tx_free)
            for b in data:
                t += self._byte_ns
                self._stats.host_bytes += 1
                if mismatch:
                    b = _garble(b)
                else:
                    b, lost = self._line_fault(b)
                    if lost:
                        continue
                deliveries.append((t, b))
            self._host_tx_free = t
        for t_b, b in deliveries:
            self._deliver(b, t_b)
        return t

    # ------------------------------------------------------------------ towards the drive
    def _deliver(self, b: int, t_ns: int) -> None:
        """One byte to the drive at ``t_ns`` (bytes > 127 are framing errors: a garbled or corrupted byte)."""
        out = self.drive.receive_byte(b, t_ns, framing_error=b > 127)
        if out:
            with self._lock:
                if self.connected:
                    self._queue_from_drive(out, t_ns)

    def _on_terminator(self, idx: int, t_ns: int | None = None) -> None:
        """The runtime reached the byte with stream index ``idx`` (a terminator, or a held byte): the drive gets
        every byte up to it. (``_feed`` in one piece for the common case: the plain characters of one command
        and its terminator.)"""
        q = self._to_drive
        byte = self._byte_ns
        lock = self._drive_lock
        # as the runtime's event (t_ns given), run_events holds the runtime's lock, which is the drive's
        locked = t_ns is None or not self._events_hold_drive_lock
        if locked:
            lock.acquire()
        try:
            while q:
                seg = q[0]
                t0, chunk, pos, base, _, plain = seg
                n = len(chunk)
                end = idx - base + 1
                if end <= pos:
                    return
                if end > n:
                    end = n
                last = chunk[end - 1]
                if last != 0x3B and last != 0x0D:
                    self._feed_run(chunk, pos, end, t0)
                elif (self._receive_command is not None and not self.config.drop_prob
                      and not self.config.corrupt_prob
                      and (plain or end - 1 == pos or max(chunk[pos:end - 1]) <= 127)):
                    self._command_fast(chunk[pos:end - 1], last, t0 + pos * byte, t0 + (end - 1) * byte)
                else:
                    if end - 1 > pos:
                        self._feed_run(chunk, pos, end - 1, t0)
                    t = t0 + (end - 1) * byte
                    out = self.drive.receive_byte(last, t)
                    if out:
                        with self._lock:
                            if self.connected:
                                self._queue_from_drive(out, t)
                if end >= n:
                    q.popleft()
                else:
                    seg[2] = end
                    return
        finally:
            if locked:
                lock.release()

    def _command_fast(self, text: bytes, term: int, t_text: int, t_term: int) -> None:
        """One command on the fast path (no line faults, plain characters): the drive takes ``text`` (its first
        character arriving at ``t_text``, one byte time apart) and the terminator at ``t_term``; what it sends
        back is queued in closed form -- the same arrivals as ``_queue_echo_run`` then ``_queue_from_drive``."""
        echoed, out = self._receive_command(text, term, t_term)
        with self._lock:
            if not self.connected:
                return
            byte, lat = self._byte_ns, self._latency_ns
            stall, free, last = self._stall_until, self._drive_tx_free, self._last_arrival
            q = self._to_host
            tail = q[-1] if q else None
            # when a byte appended to the last run towards the host would arrive (None: no run to extend)
            tail_end = tail[0] + len(tail[1]) * byte if tail is not None else None
            n_text = len(text) if echoed else 0
            if n_text:
                depart = t_text if t_text > stall else stall
                if depart < free:
                    depart = free
                a = depart + byte + lat
                if a < last:
                    a = last
                if tail_end == a:
                    tail[1] += text
                else:
                    tail = [a, bytearray(text), 0]
                    q.append(tail)
                tail_end = a + n_text * byte
                free = depart + n_text * byte
                last = a + (n_text - 1) * byte
            m = len(out)
            if m:
                a0, a1, free, last = reply_arrivals(t_term, m, stall, free, last, byte, lat, self._processing_ns,
                                                    self._jitter_ns(m))
                if a1 is None or a1 == a0 + byte:  # one byte, or back to back: one run
                    if tail_end == a0:
                        tail[1] += out
                    else:
                        q.append([a0, bytearray(out), 0])
                else:  # the first byte (the terminator's echo, say), then the rest after the delay
                    if tail_end == a0:
                        tail[1].append(out[0])
                    else:
                        q.append([a0, bytearray(out[:1]), 0])
                    q.append([a1, bytearray(out[1:]), 0])
            self._drive_tx_free = free
            self._last_arrival = last
            self._stats.drive_bytes += n_text + m

    def _catch_up(self) -> None:
        """Hand the drive every waiting byte that arrived by the time the runtime has processed its events to
        (never a terminator or a held byte: those wait for their own event)."""
        rt = self._runtime
        if rt is None:
            return
        head = self._pending_head_ns()
        if head is None or head > rt.processed_ns:
            return
        self._feed(None, rt.processed_ns)

    def _feed_stuck_head(self) -> None:
        """Hand the drive the first waiting byte and all before it, whatever it is (see ``arrival_of``)."""
        try:
            seg = self._to_drive[0]
            pos, base = seg[2], seg[3]
        except IndexError:
            return
        self._on_terminator(base + pos)

    def _pending_head_ns(self) -> int | None:
        """Arrival of the first byte not yet handed to the drive (None: none). Lock-free: the runtime's thread
        may take bytes meanwhile (wall-clock modes)."""
        try:
            seg = self._to_drive[0]
            t0, pos = seg[0], seg[2]
        except IndexError:
            return None
        return t0 + pos * self._byte_ns

    def _feed(self, upto_idx: int | None, upto_ns: int | None) -> None:
        """Hand the drive the waiting bytes up to stream index ``upto_idx`` (a terminator's event), or those
        that arrived by ``upto_ns`` as far as the next terminator (catching up)."""
        byte = self._byte_ns
        with self._drive_lock:
            q = self._to_drive
            while q:
                seg = q[0]
                t0, chunk, pos, base, held_end, _ = seg
                n = len(chunk)
                if upto_idx is not None:
                    end = min(n, upto_idx - base + 1)
                else:
                    if t0 + pos * byte > upto_ns or base + pos < held_end:
                        return
                    end = n if byte == 0 else min(n, (upto_ns - t0) // byte + 1)
                    k = chunk.find(b";", pos, end)
                    if k >= 0:
                        end = k
                    k = chunk.find(b"\r", pos, end)
                    if k >= 0:
                        end = k
                if end <= pos:
                    return
                self._feed_run(chunk, pos, end, t0)
                if end >= n:
                    q.popleft()
                else:
                    seg[2] = end
                    return

    def _feed_run(self, chunk: bytes, pos: int, end: int, t0: int) -> None:
        """The drive receives ``chunk[pos:end]`` (at most its last byte a terminator), byte k at t0 + k bytes."""
        byte = self._byte_ns
        cfg = self.config
        last = chunk[end - 1]
        plain_end = end - 1 if last == 0x3B or last == 0x0D else end
        recv_text = self._receive_text
        if plain_end > pos and recv_text is not None and not cfg.drop_prob and not cfg.corrupt_prob:
            text = chunk[pos:plain_end]
            if max(text) <= 127:
                # the fast path: a run of plain characters (no terminator, no framing error) in one call
                echo = recv_text(text)
                if echo:
                    with self._lock:
                        if self.connected:
                            self._queue_echo_run(echo, t0 + pos * byte)
                pos = plain_end
        if end - pos == 1:
            self._deliver(last, t0 + pos * byte)
            return
        deliver = self._deliver
        for k in range(pos, end):
            deliver(chunk[k], t0 + k * byte)

    # ------------------------------------------------------------------ towards the host
    def _pump(self, until_ns: int) -> None:
        """Let the simulation handle every byte that has reached a drive by ``until_ns`` (all links of the
        runtime, in true-time order). Never further: a line another link writes at the current time must
        still find the simulation at that time."""
        rt = self._runtime
        if rt is not None:
            rt.run_events(until_ns)  # (its own early out when nothing is due: no lock round trip)
            if self._to_drive:
                self._catch_up()

    def pop_ready(self, t_ns: int | None = None, max_bytes: int | None = None) -> bytes:
        """Bytes that have reached the host by ``t_ns`` (at most ``max_bytes``)."""
        now = t_ns if type(t_ns) is int else self._now(t_ns)
        self._pump(now)
        byte = self._byte_ns
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            q = self._to_host
            if not q:
                return b""
            want = -1 if max_bytes is None else max_bytes
            if not want:
                return b""
            seg = q[0]
            a0, buf, pos = seg
            if now < a0 + pos * byte:
                return b""
            n = len(buf)
            end = n if byte == 0 else min(n, (now - a0) // byte + 1)
            if want > 0 and end - pos > want:
                end = pos + want
            if end < n or len(q) == 1 or want == end - pos:
                # the common case: all that is due is in the first run (one slice, no join)
                if end >= n:
                    q.popleft()
                    return bytes(buf) if pos == 0 else bytes(buf[pos:])
                seg[2] = end
                return bytes(buf[pos:end])
            parts = [buf[pos:end]]
            if want > 0:
                want -= end - pos
            q.popleft()
            while q and want:
                seg = q[0]
                a0, buf, pos = seg
                n = len(buf)
                if now < a0 + pos * byte:
                    break
                end = n if byte == 0 else min(n, (now - a0) // byte + 1)
                if want > 0 and end - pos > want:
                    end = pos + want
                parts.append(buf[pos:end])
                if want > 0:
                    want -= end - pos
                if end >= n:
                    q.popleft()
                else:
                    seg[2] = end
                    break
            return b"".join(parts)

    def ready_count(self, t_ns: int | None = None) -> int:
        now = t_ns if type(t_ns) is int else self._now(t_ns)
        self._pump(now)
        byte = self._byte_ns
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            count = 0
            for a0, buf, pos in self._to_host:
                n = len(buf)
                if now < a0 + pos * byte:
                    break
                end = n if byte == 0 else min(n, (now - a0) // byte + 1)
                count += end - pos
                if end < n:
                    break
            return count

    def read_virtual(self, n: int, deadline_ns: int, clock) -> bytes:
        """A host's blocking read of ``n`` bytes on a virtual clock: ``clock`` jumps to when the ``n``-th unread
        byte arrives (or to ``deadline_ns``), then what has arrived by then is returned (at most ``n`` bytes).
        The same as ``arrival_of`` + ``clock.sleep_until_ns`` + ``pop_ready``, in one call."""
        t = None
        q = self._to_host
        if q and not self._to_drive and n > 0:
            # the common case: the bytes asked for are queued already (arrival_of's first look, inlined), and
            # if they have arrived by now with no runtime event due, popped under the same lock (pop_ready's
            # result then: the first n unread bytes)
            now = clock.now_ns()
            rt = self._runtime
            with self._lock:
                if q and self.connected:
                    seg = q[0]
                    a0, buf, pos = seg
                    end = pos + n
                    if end <= len(buf):
                        t = a0 + (end - 1) * self._byte_ns
                        if t <= now and t <= deadline_ns:
                            ev = rt._events if rt is not None else None
                            if not ev or ev[0][0] > now:
                                if rt is not None and now > rt.processed_ns and not rt._in_events:
                                    rt.processed_ns = now  # what pop_ready's run_events(now) would do
                                if end >= len(buf):
                                    q.popleft()
                                    return bytes(buf) if pos == 0 else bytes(buf[pos:])
                                seg[2] = end
                                return bytes(buf[pos:end])
        if t is None or t > deadline_ns:
            t = self.arrival_of(n, deadline_ns)
            if t is None:
                t = deadline_ns
        now = clock.now_ns()
        if t > now:
            clock.sleep_until_ns(t)
            now = clock.now_ns()
        return self.pop_ready(now, n)

    def last_queued_arrival_ns(self) -> int | None:
        """When the last byte now queued towards the host arrives (None: nothing queued)."""
        self._catch_up()
        with self._lock:
            if not self._to_host:
                return None
            a0, buf, _ = self._to_host[-1]
            return a0 + (len(buf) - 1) * self._byte_ns

    def next_arrival_ns(self) -> int | None:
        """When the next byte reaches the host, or (bytes still on their way to the drive) when the
        simulation must next be looked at; None when the line is idle."""
        if self.clock is not None:
            self._pump(self.clock.now_ns())
        times = []
        with self._lock:
            if self._to_host:
                a0, _, pos = self._to_host[0]
                times.append(a0 + pos * self._byte_ns)
            own = self._pending_head_ns()
            if own is not None:
                times.append(own)
        rt = self._runtime
        nxt_event = rt.next_event_ns() if rt is not None else None
        if nxt_event is not None:
            times.append(nxt_event)
        return min(times) if times else None

    def _unread_arrival(self, n: int) -> int | None:
        """Arrival of the ``n``-th unread byte queued towards the host (None: fewer queued). Link lock held."""
        byte = self._byte_ns
        for a0, buf, pos in self._to_host:
            k = len(buf) - pos
            if n <= k:
                return a0 + (pos + n - 1) * byte
            n -= k
        return None

    def arrival_of(self, n: int, horizon_ns: int) -> int | None:
        """When the ``n``-th byte not yet read reaches the host — simulating ahead as far as needed, but not
        past ``horizon_ns``. None if fewer than ``n`` bytes will have arrived by then.

        For a virtual clock: the host is blocked in a read, so nothing it does can come between now and
        then, and simulating ahead in one go (all links, in true-time order) gives the same result as
        waking up for every byte."""
        rt = self._runtime
        while True:
            if self._to_drive:
                self._catch_up()
            with self._lock:
                if not self.connected:
                    raise LinkDisconnected("simulated drive disconnected (cable pulled)")
                t = self._unread_arrival(n)
                if t is not None:
                    return t if t <= horizon_ns else None
                own = self._pending_head_ns()
            if rt is None:
                return None
            nxt = rt.next_event_ns()
            if own is not None and (nxt is None or own < nxt):
                if own <= rt.processed_ns and not rt._in_events:
                    # a terminator (or held byte) whose event is gone (an exception escaped an event):
                    # hand it over now rather than wait for ever
                    self._feed_stuck_head()
                    continue
                nxt = own
            if nxt is None or nxt > horizon_ns:
                # as if every byte of every link had been an event: all those due by the horizon are done
                rt.run_events(horizon_ns)
                return None
            rt.run_events(nxt)

    def discard_ready(self, t_ns: int | None = None) -> int:
        """Flush what has reached the host's input buffer (bytes still on the wire stay)."""
        return len(self.pop_ready(t_ns))

    # ------------------------------------------------------------------ internals
    def _now(self, t_ns: int | None) -> int:
        if t_ns is not None:
            return int(t_ns)
        if self.clock is None:
            raise ValueError("WireLink without a clock needs explicit times")
        return self.clock.now_ns()

    def _line_fault(self, b: int) -> tuple[int, bool]:
        cfg = self.config
        if cfg.drop_prob and self._rng.random() < cfg.drop_prob:
            self._stats.dropped += 1
            return b, True
        if cfg.corrupt_prob and self._rng.random() < cfg.corrupt_prob:
            self._stats.corrupted += 1
            b ^= 1 << self._rng.randrange(8)
        return b, False

    def _append_to_host(self, arrival: int, data) -> None:
        """Queue ``data`` towards the host, its first byte arriving at ``arrival``, the rest one byte apart."""
        q = self._to_host
        if q:
            seg = q[-1]
            buf = seg[1]
            if seg[0] + len(buf) * self._byte_ns == arrival:
                buf += data
                return
        q.append([arrival, bytearray(data), 0])

    def _queue_echo_run(self, echo: bytes, t_first: int) -> None:
        """The echo of a run of plain characters, byte k produced at ``t_first + k`` byte times (one answer of
        one byte per character: no jitter, no processing delay; no line faults on this path).

        The per-byte rule (each leaves when ready, after the stall and once the transmitter is free) gives
        back-to-back departures from the first one on, as the characters come in one byte time apart."""
        byte = self._byte_ns
        n = len(echo)
        self._stats.drive_bytes += n
        depart = t_first
        if depart < self._stall_until:
            depart = self._stall_until
        if depart < self._drive_tx_free:
            depart = self._drive_tx_free
        arrival = depart + byte + self._latency_ns
        if arrival < self._last_arrival:
            arrival = self._last_arrival  # (never: the last arrival is the transmitter's free time + latency)
        self._append_to_host(arrival, echo)
        self._drive_tx_free = depart + n * byte
        self._last_arrival = arrival + (n - 1) * byte

    def _jitter_ns(self, n: int) -> int:
        """The random extra delay of an answer of ``n`` bytes (drawn only for answers longer than one byte)."""
        jit_us = self.config.jitter_us
        if jit_us > 0 and n > 1:
            return int(self._rng.expovariate(1.0 / jit_us) * 1000)
        return 0

    def _queue_from_drive(self, out: bytes, t_ns: int) -> None:
        """Schedule the drive's answer bytes, produced at ``t_ns``, on the drive->host line."""
        cfg = self.config
        jitter = self._jitter_ns(len(out))
        byte, lat = self._byte_ns, self._latency_ns
        n = len(out)
        if not cfg.drop_prob and not cfg.corrupt_prob:
            # closed form of the per-byte rule below: the first byte when ready, the rest back to back
            a0, a1, free, last = reply_arrivals(t_ns, n, self._stall_until, self._drive_tx_free, self._last_arrival,
                                                byte, lat, self._processing_ns, jitter)
            q = self._to_host
            tail = q[-1] if q else None
            pieces = ((a0, out),) if a1 is None or a1 == a0 + byte else ((a0, out[:1]), (a1, out[1:]))
            for a, data in pieces:
                if tail is not None and tail[0] + len(tail[1]) * byte == a:
                    tail[1] += data
                else:
                    tail = [a, bytearray(data), 0]
                    q.append(tail)
            self._drive_tx_free, self._last_arrival = free, last
            self._stats.drive_bytes += n
            return
        for i, b in enumerate(out):
            ready = t_ns if i == 0 else t_ns + self._processing_ns + jitter
            ready = max(ready, self._stall_until)
            depart = max(ready, self._drive_tx_free)
            self._drive_tx_free = depart + byte
            arrival = max(self._drive_tx_free + lat, self._last_arrival)
            self._last_arrival = arrival
            self._stats.drive_bytes += 1
            b, lost = self._line_fault(b)
            if lost:
                continue
            self._append_to_host(arrival, bytes((b,)))


def _garble(b: int) -> int:
    """What a byte looks like to a receiver at the wrong baud rate (never a valid 7-bit character)."""
    return ((b * 37 + 0x5B) & 0x7F) | 0x80
