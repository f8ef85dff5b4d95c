"""``NidaqmxSource``: the FSM's six load-cell voltages from an NI DAQ (PCI-6221) through NI-DAQmx.

Six differential channels, hardware sample clock, continuous acquisition into a driver buffer of
``buffer_s`` seconds; ``read_block(n)`` reads exactly ``n`` samples per channel with
``AnalogMultiChannelReader.read_many_sample`` into a freshly allocated (6, n) array (a fresh array per block
because blocks outlive the call — the recorder queues them; ``np.empty`` costs microseconds).

Time stamps: the host clock is read right after ``task.start()``; block k starts at
``t0 + first_index / rate`` (the driver's coerced sample rate is used). Overruns: before each read the
backlog ``in_stream.total_samp_per_chan_acquired - samples_read`` is compared with the buffer size; a
backlog larger than the buffer means samples were overwritten or the driver stopped the task, and
:class:`DaqOverrun` says how many. NI's own overrun/timeout error codes are mapped to the same types.

The task is injected (``task_factory``, and ``reader_factory`` for the stream reader) so tests can use a
fake task; nothing here touches nidaqmx's private hooks. Without the NI driver ``nidaqmx.Task()`` raises
``nidaqmx.errors.DaqNotFoundError``, mapped to :class:`DaqNotAvailable` with a one-line hint.
"""

from __future__ import annotations

import re
from typing import Any, Callable

import numpy as np

from drivers.clock import RealClock
from drivers.fsm.daq import (
    SIM_HINT,
    DaqBlock,
    DaqError,
    DaqNotAvailable,
    DaqOverrun,
    DaqSourceBase,
    DaqTimeout,
    block_t0_ns,
)

NOT_INSTALLED_MESSAGE = "NI-DAQmx is not installed on this machine (nidaqmx.Task() failed); " + SIM_HINT

# NI-DAQmx error codes (nidaqmx.error_codes.DAQmxErrors) that mean "samples lost" / "not yet there".
_OVERRUN_CODES = {
    -200279,  # SAMPLES_NO_LONGER_AVAILABLE
    -200222,  # ACQ_STOPPED_TO_PREVENT_INPUT_BUFFER_OVERWRITE
    -200613,  # ACQ_STOPPED_TO_PREVENT_INPUT_BUFFER_OVERWRITE_ONE_DATA_XFER_MECH
    -200283,  # ACQ_STOPPED_TO_PREVENT_INTERMEDIATE_BUFFER_OVERFLOW
    -200010,  # INPUT_FIFO_OVERFLOW
    -200361,  # INPUT_FIFO_OVERFLOW_2
    -209829,  # INPUT_FIFO_OVERFLOW_3
}
_TIMEOUT_CODES = {-200284}  # SAMPLES_NOT_YET_AVAILABLE
_NO_DEVICE_CODES = {-200220, -201003, -200088}  # device not found / not present / cannot be accessed


def count_channels(channels: str) -> int:
    """Number of physical channels in an NI channel spec like ``ai0:5`` or ``ai0, ai2:3``."""
    total = 0
    for part in (p.strip() for p in channels.split(",")):
        name = part.rsplit("/", 1)[-1]
        m = re.fullmatch(r"[A-Za-z_]+(\d+)(?::(\d+))?", name)
        if not m:
            raise ValueError(f"channels: cannot parse {part!r}; expected e.g. 'ai0:5' or 'ai0,ai1'")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        total += abs(hi - lo) + 1
    return total


def physical_channel_string(device: str, channels: str) -> str:
    """``Dev1`` + ``ai0:5`` -> ``Dev1/ai0:5``; each comma-separated part gets the device prefix."""
    parts = [p.strip() for p in channels.split(",")]
    return ", ".join(p if "/" in p else f"{device}/{p}" for p in parts)


def _default_task_factory() -> Any:
    try:
        import nidaqmx
    except ImportError:  # pragma: no cover - nidaqmx is a dependency
        raise DaqNotAvailable("the nidaqmx Python package is not installed; " + SIM_HINT) from None
    return nidaqmx.Task()


def _default_reader_factory(in_stream: Any) -> Any:
    from nidaqmx.stream_readers import AnalogMultiChannelReader

    return AnalogMultiChannelReader(in_stream)


def _is_not_found(exc: BaseException) -> bool:
    try:
        from nidaqmx.errors import DaqNotFoundError
    except ImportError:  # pragma: no cover
        return False
    return isinstance(exc, DaqNotFoundError)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class NidaqmxSource(DaqSourceBase):
    """Continuous acquisition of the FSM voltages from an NI DAQ (see the module docstring)."""

    def __init__(
        self,
        device: str = "Dev1",
        channels: str = "ai0:5",
        rate_hz: float = 5000,
        min_v: float = -10.0,
        max_v: float = 10.0,
        buffer_s: float = 2.0,
        task_factory: Callable[[], Any] | None = None,
        reader_factory: Callable[[Any], Any] | None = None,
        clock=None,
    ) -> None:
        super().__init__()
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise ValueError(f"NidaqmxSource: rate_hz must be > 0 S/s, got {rate_hz!r}")
        if not min_v < max_v:
            raise ValueError(f"NidaqmxSource: min_v ({min_v}) must be below max_v ({max_v})")
        if not buffer_s > 0:
            raise ValueError(f"NidaqmxSource: buffer_s must be > 0 s, got {buffer_s!r}")
        self.device = device
        self.channels = channels
        self.n_channels = count_channels(channels)
        self.rate_hz = float(rate_hz)
        self.min_v, self.max_v = float(min_v), float(max_v)
        self.buffer_samples = max(int(round(buffer_s * rate_hz)), 2)
        self._clock = clock if clock is not None else RealClock()
        self._reader_factory = reader_factory or _default_reader_factory
        self._t0_ns = 0
        self._read_count = 0
        self.samples_lost = 0
        factory = task_factory or _default_task_factory
        try:
            self._task = factory()
        except DaqNotAvailable:
            raise
        except Exception as exc:  # noqa: BLE001 - map the driver's errors to ours
            if _is_not_found(exc):
                raise DaqNotAvailable(NOT_INSTALLED_MESSAGE) from None
            raise DaqNotAvailable(f"cannot create an NI-DAQmx task: {_first_line(exc)}; " + SIM_HINT) from None
        try:
            self._configure()
        except Exception as exc:  # noqa: BLE001
            self._safe_close_task()
            code = getattr(exc, "error_code", None)
            if code in _NO_DEVICE_CODES:
                raise DaqNotAvailable(f"NI device {device!r} not found ({_first_line(exc)}); check the device "
                                      f"name in NI MAX or {SIM_HINT}") from None
            raise DaqError(f"configuring NI-DAQmx channels {physical_channel_string(device, channels)} failed: "
                           f"{_first_line(exc)}") from None

    # -- setup -------------------------------------------------------------------------------------------
    def _configure(self) -> None:
        from nidaqmx.constants import AcquisitionType, TerminalConfiguration

        task = self._task
        task.ai_channels.add_ai_voltage_chan(
            physical_channel_string(self.device, self.channels),
            terminal_config=TerminalConfiguration.DIFF,
            min_val=self.min_v,
            max_val=self.max_v,
        )
        task.timing.cfg_samp_clk_timing(
            self.rate_hz, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=self.buffer_samples
        )
        actual = getattr(task.timing, "samp_clk_rate", None)  # the driver may coerce the rate
        if isinstance(actual, (int, float)) and actual > 0:
            self.rate_hz = float(actual)
        n = getattr(task, "number_of_channels", None)
        if isinstance(n, int) and n != self.n_channels:
            raise DaqError(f"task has {n} channels but {self.channels!r} names {self.n_channels}")
        self._reader = self._reader_factory(task.in_stream)

    # -- template hooks ----------------------------------------------------------------------------------
    def _start(self) -> None:
        try:
            self._task.start()
        except Exception as exc:  # noqa: BLE001
            raise DaqError(f"starting the NI-DAQmx task failed: {_first_line(exc)}") from None
        self._t0_ns = int(self._clock.now_ns())
        self._read_count = 0
        self.samples_lost = 0

    def _read(self, n: int, timeout_s: float) -> DaqBlock:
        acquired = int(self._task.in_stream.total_samp_per_chan_acquired)
        backlog = acquired - self._read_count
        if backlog > self.buffer_samples:
            lost = backlog - self.buffer_samples
            first_lost = self._read_count
            self.samples_lost += lost
            raise DaqOverrun(
                lost,
                f"DAQ overrun: {lost} samples per channel lost ({backlog} acquired but unread, buffer holds "
                f"{self.buffer_samples}); read more often or raise buffer_s, then restart the acquisition",
                first_lost_index=first_lost,
            )
        buf = np.empty((self.n_channels, n), dtype=np.float64)
        first = self._read_count
        try:
            got = self._reader.read_many_sample(buf, number_of_samples_per_channel=n, timeout=timeout_s)
        except Exception as exc:  # noqa: BLE001
            code = getattr(exc, "error_code", None)
            partial = getattr(exc, "samps_per_chan_read", 0) or 0
            self._read_count += int(partial)  # those samples left the driver buffer: a visible gap
            if code in _TIMEOUT_CODES:
                raise DaqTimeout(f"DAQ timeout: {n} samples per channel not available within {timeout_s} s "
                                 f"(got {partial}); is the sample clock running?") from None
            if code in _OVERRUN_CODES:
                lost = max(int(self._task.in_stream.total_samp_per_chan_acquired) - self._read_count
                           - self.buffer_samples, 0)
                self.samples_lost += lost
                raise DaqOverrun(lost, f"DAQ overrun reported by NI-DAQmx ({_first_line(exc)}); "
                                 f"at least {lost} samples per channel lost; restart the acquisition",
                                 first_lost_index=self._read_count) from None
            raise DaqError(f"NI-DAQmx read failed: {_first_line(exc)}") from None
        got = n if got is None else int(got)
        self._read_count += got
        volts = buf if got == n else buf[:, :got]
        return DaqBlock(t0_ns=block_t0_ns(self._t0_ns, first, self.rate_hz), rate_hz=self.rate_hz,
                        volts=volts, first_index=first)

    def _stop(self) -> None:
        try:
            self._task.stop()
        except Exception as exc:  # noqa: BLE001
            raise DaqError(f"stopping the NI-DAQmx task failed: {_first_line(exc)}") from None

    def _close(self) -> None:
        self._safe_close_task()

    def _safe_close_task(self) -> None:
        task, self._task = getattr(self, "_task", None), None
        if task is not None:
            try:
                task.close()
            except Exception:  # noqa: BLE001 - closing must not hide the original error
                pass
