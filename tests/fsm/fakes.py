"""A fake NI-DAQmx task: just the attributes NidaqmxSource uses (no nidaqmx private hooks)."""

from __future__ import annotations

import numpy as np
import nidaqmx.errors


def sample_value(ch: int, index: int | np.ndarray):
    """Volts of channel ``ch`` at sample ``index``: unique per (channel, index) so gaps show."""
    return ch + index * 1e-6


class _Channels:
    def __init__(self) -> None:
        self.added: list[tuple[str, dict]] = []

    def add_ai_voltage_chan(self, physical_channel, **kw):
        self.added.append((physical_channel, kw))


class _Timing:
    def __init__(self, coerce) -> None:
        self.calls: list[tuple[float, dict]] = []
        self.samp_clk_rate = None
        self._coerce = coerce

    def cfg_samp_clk_timing(self, rate, **kw):
        self.calls.append((rate, kw))
        self.samp_clk_rate = self._coerce(rate)


class _InStream:
    def __init__(self, task: "FakeTask") -> None:
        self._t = task

    @property
    def total_samp_per_chan_acquired(self) -> int:
        return self._t.acquired


class FakeTask:
    """``acquired`` is set by the test (how many samples the hardware has taken)."""

    def __init__(self, coerce=lambda r: r, n_channels: int = 6) -> None:
        self.ai_channels = _Channels()
        self.timing = _Timing(coerce)
        self.in_stream = _InStream(self)
        self.number_of_channels = n_channels
        self.acquired = 0
        self.read_pos = 0
        self.events: list[str] = []

    def start(self):
        self.events.append("start")

    def stop(self):
        self.events.append("stop")

    def close(self):
        self.events.append("close")


class FakeReader:
    def __init__(self, in_stream: _InStream) -> None:
        self.task = in_stream._t

    def read_many_sample(self, data, number_of_samples_per_channel, timeout):
        t = self.task
        n = number_of_samples_per_channel
        avail = t.acquired - t.read_pos
        if avail < n:
            got = max(avail, 0)
            t.read_pos += got
            raise nidaqmx.errors.DaqReadError("Some or all of the samples requested have not yet been acquired.",
                                              -200284, got)
        idx = np.arange(t.read_pos, t.read_pos + n)
        for ch in range(data.shape[0]):
            data[ch, :n] = sample_value(ch, idx)
        t.read_pos += n
        return n
