"""Serve a simulated drive on a pseudo-terminal, on the wall clock (hardware-in-the-loop mode).

The client opens the pty's slave path like any serial port. The server thread reads what the client
writes from the master side, passes it through the ``WireLink`` (wire time, faults), and writes each answer
byte when the emulated line delivers it. A slave fd stays open in the server so that reads on the master
never fail with EIO when the client closes and reopens the port. Ptys ignore the baud rate, so the server
reads the rate the client configured (the termios settings are shared by both ends) and garbles the line
when it differs from the drive's, as a real RS232 link would.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import tty

from sim_backends.wire import LinkDisconnected, WireLink

_BAUD_CONSTANTS = {
    getattr(termios, f"B{b}"): b
    for b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
    if hasattr(termios, f"B{b}")
}


class PtyDriveServer:
    """One simulated drive on one pty. ``start()``, then give ``path`` to the client; ``stop()`` to end."""

    def __init__(self, link: WireLink, *, poll_s: float = 0.0005, usb_frame_s: float = 0.001) -> None:
        if link.clock is None or getattr(link.clock, "virtual", False):
            raise ValueError("a pty server runs on the wall clock: build its link with drivers.clock.RealClock()")
        self.link = link
        self._poll_s = poll_s
        # USB-serial adapters hand received bytes to the host in frames (latency timer, typically 1 ms): the
        # server writes what has arrived at most once per frame, so the client wakes per frame, not per byte
        self._frame_ns = int(usb_frame_s * 1e9)
        self._last_write_ns = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> "PtyDriveServer":
        self._thread = threading.Thread(target=self._run, name=f"pty-{self.path}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def host_baud(self) -> int | None:
        """The baud rate the client set on its end (None if unknown)."""
        try:
            attrs = termios.tcgetattr(self._slave)
        except termios.error:
            return None
        return _BAUD_CONSTANTS.get(attrs[5])

    def _run(self) -> None:
        clock = self.link.clock
        master = self._master
        try:
            while not self._stop.is_set():
                now = clock.now_ns()
                nxt = self.link.next_arrival_ns()
                last = self.link.last_queued_arrival_ns()
                if nxt is not None and last is not None:
                    # wait for the frame to end, but not past the end of what is queued (the adapter's buffer
                    # also goes out when the line falls quiet)
                    nxt = max(nxt, min(self._last_write_ns + self._frame_ns, last))
                if nxt is not None and nxt <= now:
                    timeout = 0.0
                elif nxt is not None:
                    timeout = min(self._poll_s * 20, (nxt - now) * 1e-9)
                else:
                    timeout = self._poll_s * 20
                r, _, _ = select.select([master], [], [], timeout)
                if r:
                    try:
                        data = os.read(master, 4096)
                    except OSError:
                        data = b""
                    if data and self.link.connected:
                        self.link.host_write(data, clock.now_ns(), self.host_baud())
                if not self.link.connected:
                    continue
                now = clock.now_ns()
                last = self.link.last_queued_arrival_ns()
                if now < self._last_write_ns + self._frame_ns and (last is None or now < last):
                    continue
                try:
                    out = self.link.pop_ready(now)
                except LinkDisconnected:
                    continue
                if out:
                    os.write(master, out)
                    self._last_write_ns = now
        except BaseException as exc:  # pragma: no cover - reported to the owner
            self.error = exc
