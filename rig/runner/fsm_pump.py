"""The force-sensor stream of a run: DAQ blocks -> wrench (tared, range-checked) -> recorder.

On the wall clock a thread reads the DAQ (its reads block on the hardware sample clock) and queues the
converted blocks; the runner's loop drains the queue each tick. On a virtual clock there is no thread: the
loop polls the simulated source for what the simulation has produced so far (``read_available``), so the
run stays deterministic; each tick's samples are range-checked at once (``FsmReader.in_range``: the
interlock's latency stays one tick) and converted in blocks of ``block_s`` (one conversion per block, as the
thread does, not one per tick); a sample out of range has its block converted (and reported) at once, and
``poll_all`` converts whatever is left (the end of a run). Either way the runner sees the same ``poll()``.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import dataclasses

import numpy as np

from drivers.fsm import DaqError, FsmReader, Ranges, load_calibration
from drivers.fsm.daq import DaqBlock


class FsmPump:
    def __init__(self, source: Any, *, calibration_file=None, tare=None, block_s: float = 0.05,
                 virtual: bool = False, force_range_n: float | None = None,
                 torque_range_nm: float | None = None, fallback_rate_hz: float = 5000.0) -> None:
        self.source = source
        cal = load_calibration(calibration_file)
        if force_range_n is not None or torque_range_nm is not None:
            r = cal.ranges
            cal = dataclasses.replace(cal, ranges=Ranges(
                force_n=force_range_n if force_range_n is not None else r.force_n,
                moment_nm=torque_range_nm if torque_range_nm is not None else r.moment_nm,
                voltage_min_v=r.voltage_min_v, voltage_max_v=r.voltage_max_v))
        self.calibration = cal
        self.over_range: str | None = None
        self.reader = FsmReader(source, self.calibration, tare=tare, on_over_range=self._on_over_range)
        rate = getattr(source, "rate_hz", None)
        if rate is None or not rate > 0:  # a socket source learns its rate from the first frame
            rate = fallback_rate_hz
        self.rate_hz = float(rate)
        self.block = max(1, int(round(rate * block_s)))
        self.virtual = virtual and hasattr(source, "read_available")
        self._raw: list = []  # virtual clock: blocks read and range-checked, not yet converted
        self._raw_n = 0
        self._read_all = False
        self._q: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.samples = 0

    def _on_over_range(self, block, summary) -> None:
        if self.over_range is None:
            self.over_range = f"FSM over range: {summary.describe()}"

    def check_at_rest(self, seconds: float = 0.1) -> str | None:
        """Before anything moves: read one block of the sensor (synchronously) and say if it is over range
        (a load on the set-up, a loose cable on an input). Starts the acquisition; ``start`` continues it."""
        self._start_source()
        n = max(1, int(round(self.rate_hz * seconds)))
        blk = self.reader.read_block(n, timeout_s=max(1.0, 4 * seconds))
        self.samples += blk.n
        return self.over_range

    def _start_source(self) -> None:
        if not getattr(self, "_source_started", False):
            self.source.start()
            self._source_started = True

    def start(self) -> None:
        self._start_source()
        if not self.virtual:
            self._thread = threading.Thread(target=self._run, name="fsm", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                blk = self.source.read_block(self.block, timeout_s=1.0)
                self._q.put(self.reader.convert(blk))
        except BaseException as exc:  # noqa: BLE001 - handed to the runner's loop
            if not self._stop.is_set():
                self.error = exc

    def poll(self) -> list:
        """Converted blocks ready now. Raises the reader thread's error, if any."""
        if self.error is not None:
            err, self.error = self.error, None
            raise err
        out = []
        if self.virtual:
            blk = self.source.read_available()
            if blk is not None and blk.n:
                if not self.reader.in_range(blk.volts):  # converted (and reported) now, on its own as before
                    out += self.take_pending()
                    out.append(self.reader.convert(blk))
                else:
                    self._raw.append(blk)
                    self._raw_n += blk.n
                    if self._raw_n >= self.block:
                        out += self.take_pending()
            if self._read_all:
                out += self.take_pending()
        else:
            while True:
                try:
                    out.append(self._q.get_nowait())
                except queue.Empty:
                    break
        for b in out:
            self.samples += b.n
        return out

    def poll_all(self) -> list:
        """``poll``, and on a virtual clock every sample read converted now (not only whole blocks): the end of
        a run."""
        self._read_all = True
        try:
            return self.poll()
        finally:
            self._read_all = False

    def take_pending(self) -> list:
        """The samples read but not yet converted (virtual clock), converted now: one block where they follow
        each other on a whole-nanosecond sample period (the same sample times), else one per block read.
        After a DAQ error the runner takes these so that no sample already read is lost."""
        raw, self._raw, self._raw_n = self._raw, [], 0
        if not raw:
            return []
        period_ns = 1e9 / raw[0].rate_hz
        if len(raw) > 1 and period_ns.is_integer() and all(
                b.rate_hz == raw[0].rate_hz and b.first_index == a.end_index
                and b.t0_ns == a.t0_ns + a.n * int(period_ns) for a, b in zip(raw, raw[1:])):
            a = raw[0]
            raw = [DaqBlock(t0_ns=a.t0_ns, rate_hz=a.rate_hz, volts=np.concatenate([b.volts for b in raw], axis=1),
                            first_index=a.first_index)]
        return [self.reader.convert(b) for b in raw]

    def stop(self) -> None:
        self._stop.set()
        try:
            self.source.stop()
        except DaqError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
