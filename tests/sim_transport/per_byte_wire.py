"""The per-byte reference of the simulated RS232 line (``sim_backends.wire`` before issue 5, verbatim logic).

Every byte the host sends is its own runtime event at its arrival time, every byte towards the host its own
``(arrival_ns, byte)`` entry. ``tests/sim_transport/test_transport_equivalence.py`` runs the same host traffic
through this and through ``sim_backends.wire.WireLink`` and requires the same bytes at the same virtual times.
"""

from __future__ import annotations

import random
import threading
from collections import deque

from sim_backends.wire import LinkDisconnected, WireConfig, WireStats, _garble


class PerByteWireLink:
    """The link as it was before issue 5: every byte towards a drive its own runtime event, every byte towards
    the host its own queue entry. Kept verbatim (only trimmed of what the tests do not call)."""

    def __init__(self, drive, config: WireConfig | None = None, clock=None) -> None:
        self.drive = drive
        self.config = (config or WireConfig()).validate()
        self.clock = clock
        self.stats = WireStats()
        self.connected = True
        self._rng = random.Random(self.config.seed)
        self._lock = threading.Lock()
        self._to_host: deque[tuple[int, int]] = deque()  # (arrival_ns, byte)
        self._host_tx_free = 0
        self._drive_tx_free = 0
        self._last_arrival = 0
        self._stall_until = 0
        self._byte_ns = int(round(10e9 / self.config.baud)) if self.config.emulate_wire_time else 0
        self._latency_ns = int(self.config.latency_us * 1000)
        delay_us = getattr(getattr(drive, "config", None), "processing_delay_us", 0.0) or 0.0
        self._processing_ns = int(delay_us * 1000)

    # ------------------------------------------------------------------ faults
    def disconnect(self) -> None:
        """Pull the cable: every later read or write of the host fails."""
        with self._lock:
            self.connected = False
            self._to_host.clear()

    def reconnect(self) -> None:
        with self._lock:
            self.connected = True

    def stall(self, seconds: float, t_ns: int | None = None) -> None:
        """Hold every answer due in the next ``seconds`` until the stall ends (a drive busy elsewhere)."""
        now = self._now(t_ns)
        with self._lock:
            self._stall_until = max(self._stall_until, now + int(seconds * 1e9))

    def set_faults(self, *, drop_prob: float | None = None, corrupt_prob: float | None = None) -> None:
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
        ``SimRuntime`` the deliveries are scheduled there, so bytes of several links are handled in true-time
        order; otherwise (plain test drives) they are delivered at once.
        """
        now = self._now(t_ns)
        deliveries: list[tuple[int, int, bool, bool]] = []
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            mismatch = host_baud is not None and int(host_baud) != self.config.baud
            t = max(now, self._host_tx_free)
            for b in data:
                t += self._byte_ns
                self.stats.host_bytes += 1
                framing = False
                if mismatch:
                    b, framing = _garble(b), True
                else:
                    b, lost = self._line_fault(b)
                    if lost:
                        continue
                    framing = b > 127
                deliveries.append((t, b, framing, mismatch))
            self._host_tx_free = t
        runtime = getattr(self.drive, "runtime", None)
        schedule = getattr(runtime, "schedule", None)
        for t_b, b, framing, garble in deliveries:
            if schedule is not None:
                schedule(t_b, lambda t_e, b=b, f=framing, g=garble: self._deliver(b, t_e, f, g))
            else:
                self._deliver(b, t_b, framing, garble)
        return t

    def _deliver(self, b: int, t_ns: int, framing: bool, garble: bool) -> None:
        out = self.drive.receive_byte(b, t_ns, framing_error=framing)
        if out:
            with self._lock:
                if self.connected:
                    self._queue_from_drive(out, t_ns, garble)

    def _pump(self, until_ns: int) -> None:
        """Let the simulation handle every byte that has reached a drive by ``until_ns`` (all links of the
        runtime, in true-time order). Never further: a line another link writes at the current time must
        still find the simulation at that time."""
        runtime = getattr(self.drive, "runtime", None)
        if runtime is not None and hasattr(runtime, "run_events"):
            runtime.run_events(until_ns)

    def pop_ready(self, t_ns: int | None = None, max_bytes: int | None = None) -> bytes:
        """Bytes that have reached the host by ``t_ns`` (at most ``max_bytes``)."""
        now = self._now(t_ns)
        self._pump(now)
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            out = bytearray()
            q = self._to_host
            while q and q[0][0] <= now and (max_bytes is None or len(out) < max_bytes):
                out.append(q.popleft()[1])
            return bytes(out)

    def ready_count(self, t_ns: int | None = None) -> int:
        now = self._now(t_ns)
        self._pump(now)
        with self._lock:
            if not self.connected:
                raise LinkDisconnected("simulated drive disconnected (cable pulled)")
            n = 0
            for arrival, _ in self._to_host:
                if arrival > now:
                    break
                n += 1
            return n

    def last_queued_arrival_ns(self) -> int | None:
        """When the last byte now queued towards the host arrives (None: nothing queued)."""
        with self._lock:
            return self._to_host[-1][0] if self._to_host else None

    def next_arrival_ns(self) -> int | None:
        """When the next byte reaches the host, or (bytes still on their way to the drive) when the
        simulation must next be looked at; None when the line is idle."""
        if self.clock is not None:
            self._pump(self.clock.now_ns())
        with self._lock:
            head = self._to_host[0][0] if self._to_host else None
        runtime = getattr(self.drive, "runtime", None)
        nxt_event = runtime.next_event_ns() if runtime is not None and hasattr(runtime, "next_event_ns") else None
        if head is None:
            return nxt_event
        if nxt_event is None:
            return head
        return min(head, nxt_event)

    def arrival_of(self, n: int, horizon_ns: int) -> int | None:
        """When the ``n``-th byte not yet read reaches the host — simulating ahead as far as needed, but not
        past ``horizon_ns``. None if fewer than ``n`` bytes will have arrived by then.

        For a virtual clock: the host is blocked in a read, so nothing it does can come between now and
        then, and simulating ahead in one go (all links, in true-time order) gives the same result as
        waking up for every byte."""
        runtime = getattr(self.drive, "runtime", None)
        while True:
            with self._lock:
                if not self.connected:
                    raise LinkDisconnected("simulated drive disconnected (cable pulled)")
                if len(self._to_host) >= n:
                    t = self._to_host[n - 1][0]
                    return t if t <= horizon_ns else None
            nxt = runtime.next_event_ns() if runtime is not None and hasattr(runtime, "next_event_ns") else None
            if nxt is None or nxt > horizon_ns:
                return None
            runtime.run_events(nxt)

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
            self.stats.dropped += 1
            return b, True
        if cfg.corrupt_prob and self._rng.random() < cfg.corrupt_prob:
            self.stats.corrupted += 1
            b ^= 1 << self._rng.randrange(8)
        return b, False

    def _queue_from_drive(self, out: bytes, t_ns: int, garble: bool) -> None:
        """Schedule the drive's answer bytes, produced at ``t_ns``, on the drive->host line."""
        jitter = 0
        if self.config.jitter_us > 0 and len(out) > 1:
            jitter = int(self._rng.expovariate(1.0 / self.config.jitter_us) * 1000)
        for i, b in enumerate(out):
            ready = t_ns if i == 0 else t_ns + self._processing_ns + jitter
            ready = max(ready, self._stall_until)
            depart = max(ready, self._drive_tx_free)
            self._drive_tx_free = depart + self._byte_ns
            arrival = max(self._drive_tx_free + self._latency_ns, self._last_arrival)
            self._last_arrival = arrival
            self.stats.drive_bytes += 1
            if garble:
                b = _garble(b)
            else:
                b, lost = self._line_fault(b)
                if lost:
                    continue
            self._to_host.append((arrival, b))
