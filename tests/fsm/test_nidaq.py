"""NidaqmxSource behind the DaqSource interface, with a fake task."""

from __future__ import annotations

import nidaqmx.errors
import pytest
from nidaqmx.constants import AcquisitionType, TerminalConfiguration

from drivers.clock import VirtualClock
from drivers.fsm.daq import DaqNotAvailable, DaqOverrun, DaqSource, DaqTimeout
from drivers.fsm.nidaq import NidaqmxSource, count_channels, physical_channel_string

from .fakes import FakeReader, FakeTask, sample_value


def make(task=None, clock=None, **kw):
    task = task or FakeTask()
    src = NidaqmxSource(task_factory=lambda: task, reader_factory=FakeReader, clock=clock or VirtualClock(), **kw)
    return src, task


def test_configures_six_differential_channels_continuous():
    src, task = make(device="Dev2", rate_hz=41667, buffer_s=2.0)
    assert isinstance(src, DaqSource)
    (chan, kw), = task.ai_channels.added
    assert chan == "Dev2/ai0:5"
    assert kw["terminal_config"] == TerminalConfiguration.DIFF
    assert (kw["min_val"], kw["max_val"]) == (-10.0, 10.0)
    (rate, tkw), = task.timing.calls
    assert rate == 41667
    assert tkw["sample_mode"] == AcquisitionType.CONTINUOUS
    assert tkw["samps_per_chan"] == 83334  # 2 s of buffer
    assert src.n_channels == 6


def test_uses_coerced_rate():
    # The driver coerces the rate to what its timebase can divide: 20 MHz / 480 = 41666.67 S/s
    task = FakeTask(coerce=lambda r: 20e6 / round(20e6 / r))
    src, _ = make(task=task, rate_hz=41667)
    assert src.rate_hz == pytest.approx(20e6 / 480)


def test_blocks_t0_and_indices():
    clock = VirtualClock(start_ns=5_000_000_000)
    src, task = make(clock=clock, rate_hz=1000)
    with src:
        src.start()
        assert task.events == ["start"]
        task.acquired = 250
        b1 = src.read_block(100)
        b2 = src.read_block(100)
        assert (b1.first_index, b2.first_index) == (0, 100)
        assert b1.t0_ns == 5_000_000_000
        assert b2.t0_ns == 5_000_000_000 + 100_000_000  # 100 samples at 1 kS/s = 0.1 s
        assert b2.volts.shape == (6, 100)
        assert b2.volts[3, 0] == sample_value(3, 100)
        assert b2.volts[5, 99] == sample_value(5, 199)
    assert task.events == ["start", "stop", "close"]


def test_overrun_detected_from_total_acquired():
    src, task = make(rate_hz=1000, buffer_s=1.0)  # buffer 1000 samples
    src.start()
    task.acquired = 100
    src.read_block(100)
    task.acquired = 100 + 1000 + 137  # 100 read -> 1137 unread, buffer holds 1000 -> 137 lost
    with pytest.raises(DaqOverrun) as ei:
        src.read_block(100)
    assert ei.value.lost_samples == 137
    assert ei.value.first_lost_index == 100
    assert "137 samples" in str(ei.value)
    assert src.samples_lost == 137


def test_timeout_maps_and_partial_read_leaves_a_visible_gap():
    src, task = make(rate_hz=1000)
    src.start()
    task.acquired = 30
    with pytest.raises(DaqTimeout, match="not available within 0.5 s"):
        src.read_block(100, timeout_s=0.5)
    task.acquired = 200
    b = src.read_block(50)
    assert b.first_index == 30  # the 30 samples consumed by the failed read are a gap, not silently re-numbered
    assert b.volts[0, 0] == sample_value(0, 30)


def test_not_installed_path_one_line():
    def factory():
        raise nidaqmx.errors.DaqNotFoundError(
            "Could not find an installation of NI-DAQmx. Please ensure that NI-DAQmx is installed on this machine "
            "or contact National Instruments for support.")

    with pytest.raises(DaqNotAvailable) as ei:
        NidaqmxSource(task_factory=factory)
    msg = str(ei.value)
    assert "\n" not in msg
    assert "NI-DAQmx is not installed" in msg
    assert "backend: sim" in msg and "rig demo" in msg


def test_real_nidaqmx_without_driver_is_not_available():
    # On this machine the NI driver is absent: the real nidaqmx.Task() path must give the same one line.
    try:
        t = nidaqmx.Task()
    except nidaqmx.errors.DaqNotFoundError:
        pass
    else:  # pragma: no cover - only on a machine with NI-DAQmx
        t.close()
        pytest.skip("NI-DAQmx is installed here")
    with pytest.raises(DaqNotAvailable, match="NI-DAQmx is not installed"):
        NidaqmxSource()


def test_close_is_idempotent_and_read_after_close_fails():
    src, task = make()
    src.close()
    src.close()
    assert task.events == ["close"]
    with pytest.raises(Exception, match="closed"):
        src.start()


def test_channel_strings():
    assert count_channels("ai0:5") == 6
    assert count_channels("ai0, ai2:3") == 3
    assert physical_channel_string("Dev1", "ai0, ai2:3") == "Dev1/ai0, Dev1/ai2:3"
    with pytest.raises(ValueError, match="cannot parse"):
        count_channels("zz")
