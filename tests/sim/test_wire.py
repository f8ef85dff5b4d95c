"""The simulated RS232 line: wire time at 10 bit times per byte, the drive's transmitter, faults, baud mismatch,
and the elmosim:// pyserial handler on top of it."""

import pytest
import serial

import sim_backends  # noqa: F401  (registers elmosim://)
from drivers.clock import VirtualClock
from sim_backends import registry
from sim_backends.wire import LinkDisconnected, WireConfig, WireLink


class EchoDrive:
    """Echoes each byte; answers '7;' after every ';'. Records what it received and when."""

    def __init__(self):
        self.received: list[tuple[int, int, bool]] = []

    def receive_byte(self, b, t_ns, framing_error=False):
        self.received.append((b, t_ns, framing_error))
        if framing_error:
            return b""
        out = bytes([b])
        if b == ord(";"):
            out += b"7;"
        return out


def link_for(**cfg):
    drive = EchoDrive()
    clock = VirtualClock()
    return WireLink(drive, WireConfig(**cfg), clock), drive, clock


def test_bytes_reach_the_drive_one_byte_time_apart():
    link, drive, clock = link_for(baud=10000)  # 1 ms per byte
    link.host_write(b"PX;", 0, 10000)
    assert [t for _, t, _ in drive.received] == [1_000_000, 2_000_000, 3_000_000]


def test_answer_arrival_times_serialise_on_the_drive_transmitter():
    link, drive, clock = link_for(baud=10000)
    link.host_write(b"PX;", 0, 10000)
    # echo of P leaves at 1 ms, arrives 2 ms; X: 3 ms; ';' 4 ms; then '7' 5 ms, ';' 6 ms
    got = []
    for t_ms in range(0, 8):
        got.append(link.pop_ready(t_ms * 1_000_000))
    assert b"".join(got) == b"PX;7;"
    assert got[2] == b"P" and got[6] == b";"
    assert link.next_arrival_ns() is None


def test_latency_is_added_towards_the_host():
    link, _, _ = link_for(baud=10000, latency_us=500)
    link.host_write(b";", 0, 10000)
    assert link.pop_ready(2_400_000) == b""
    assert link.pop_ready(2_500_000) == b";"


def test_no_wire_time_when_disabled():
    link, drive, _ = link_for(emulate_wire_time=False)
    link.host_write(b"PX;", 5, 57600)
    assert link.pop_ready(5) == b"PX;7;"


def test_baud_mismatch_garbles_both_ways():
    link, drive, _ = link_for(baud=57600)
    link.host_write(b";", 0, 19200)
    assert all(fe for _, _, fe in drive.received)
    assert link.pop_ready(10**9) == b""  # the drive echoes nothing it could not frame


def test_drop_and_corrupt_are_counted():
    link, drive, _ = link_for(drop_prob=0.5, corrupt_prob=0.2, seed=3)
    link.host_write(b"X" * 1000, 0, 57600)
    assert 400 < link.stats.dropped < 800
    assert link.stats.corrupted > 50


def test_stall_holds_answers():
    link, _, _ = link_for(baud=10000)
    link.stall(0.05, t_ns=0)
    link.host_write(b";", 0, 10000)
    assert link.pop_ready(49_000_000) == b""
    assert link.pop_ready(60_000_000) == b";7;"


def test_disconnect():
    link, _, _ = link_for()
    link.disconnect()
    with pytest.raises(LinkDisconnected):
        link.host_write(b"PX;", 0, 57600)


def test_invalid_config_named():
    with pytest.raises(ValueError, match="drop_prob"):
        WireConfig(drop_prob=2).validate()


# --- the pyserial handler ----------------------------------------------------------------------------------
def test_serial_for_url_reads_on_the_virtual_clock():
    link, drive, clock = link_for(baud=10000)
    url = registry.register(link, "wiretest/a")
    try:
        port = serial.serial_for_url(url, baudrate=10000, timeout=0.1)
        port.write(b"PX;")
        assert port.read(5) == b"PX;7;"
        # the last byte arrived at 3 ms (command) + 3 ms (echo, '7', ';' after the drive got ';')
        assert clock.now_ns() == 6_000_000
        t0 = clock.now_ns()
        assert port.read(1) == b""  # timeout: 0.1 s of virtual time, no wall time
        assert clock.now_ns() - t0 == 100_000_000
        port.close()
    finally:
        registry.unregister(url)


def test_unknown_simulated_drive_name():
    with pytest.raises(serial.SerialException, match="no simulated drive named"):
        serial.serial_for_url("elmosim://nope/none")


def test_handler_disconnect_raises_serial_exception():
    link, _, _ = link_for()
    url = registry.register(link, "wiretest/b")
    try:
        port = serial.serial_for_url(url, timeout=0.01)
        link.disconnect()
        with pytest.raises(serial.SerialException, match="disconnected"):
            port.write(b"PX;")
        with pytest.raises(serial.SerialException):
            port.read(1)
    finally:
        registry.unregister(url)
