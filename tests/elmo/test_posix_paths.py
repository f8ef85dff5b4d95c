"""The POSIX write path (one os.write, stale input seen by a zero-timeout select) over real ptys, and two
drives read concurrently through it with a drive stand-in that answers in pieces."""

from __future__ import annotations

import os
import pty
import threading
import time

import pytest
import serial

import drivers.elmo.drive as drive_mod

from drivers.elmo import ElmoDrive
from drivers.elmo.drive import _posix_stale, _posix_write, transact_concurrently


def _pty_port():
    master, slave = pty.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=57600, timeout=0.05)
    return master, slave, port


def test_posix_write_and_stale_check_over_a_pty():
    master, slave, port = _pty_port()
    try:
        assert not _posix_stale(port.fd)
        _posix_write(port, port.fd, b"PX;VX;")
        assert os.read(master, 100) == b"PX;VX;"
        os.write(master, b"junk")
        time.sleep(0.01)
        assert _posix_stale(port.fd)
        assert _posix_stale(port.fd)  # seen, not taken: the bytes stay for reset_input_buffer
        assert port.in_waiting == 4
    finally:
        port.close()
        os.close(master)
        os.close(slave)


class _PieceDrive:
    """Echo-off answers to ``PX;VX;`` lines: PX = 100 + k, VX = -k for the k-th line, sent in two pieces 3 ms
    apart (as a slow line hands them over); a stale byte is left before the first answer."""

    def __init__(self, master: int) -> None:
        self.master, self.k = master, 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.stop = False
        self.thread.start()

    def _run(self):
        buf = b""
        while not self.stop:
            try:
                buf += os.read(self.master, 100)
            except OSError:
                return
            while b"PX;VX;" in buf:
                buf = buf.split(b"PX;VX;", 1)[1]
                reply = f"{100 + self.k};{-self.k};".encode()
                self.k += 1
                os.write(self.master, reply[:3])
                time.sleep(0.003)
                os.write(self.master, reply[3:])


@pytest.mark.parametrize("margin", [None, 2])  # paced reading after a partial reply: off (default) / on
def test_two_ptys_answering_in_pieces_give_every_value_in_order(monkeypatch, margin):
    monkeypatch.setattr(drive_mod, "PACE_MARGIN_BYTES", margin)
    m1, s1, p1 = _pty_port()
    m2, s2, p2 = _pty_port()
    d1, d2 = ElmoDrive(port=p1, name="a", timeout_s=0.5), ElmoDrive(port=p2, name="b", timeout_s=0.5)
    d1.echo = d2.echo = False
    os.write(m1, b"9;")  # stale bytes before the first line: discarded, not parsed as its reply
    time.sleep(0.01)
    f1, f2 = _PieceDrive(m1), _PieceDrive(m2)
    try:
        for k in range(8):
            res = transact_concurrently([(d1, ["PX", "VX"]), (d2, ["PX", "VX"])], quiet_s=0.05)
            for r in res:
                assert (r["PX"], r["VX"]) == (100 + k, -k)
        for d in (d1, d2):  # the reply length per line shape is learned (the paced wait after a piece uses it)
            assert list(d._reply_len.values()) == [len(f"{100 + 7};{-7};")]
    finally:
        f1.stop = f2.stop = True
        for p in (p1, p2):
            p.close()
        for fd in (m1, s1, m2, s2):
            os.close(fd)
