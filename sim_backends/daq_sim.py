"""The simulated DAQ: six load-cell voltages from the coupled plant's true wrench, block-wise with sample-clock
time stamps, in-process (:class:`SimDaqSource`, a ``drivers.fsm`` DaqSource) or over a loopback TCP socket
(:class:`DaqSocketServer`, read by ``drivers.fsm.SocketDaqSource``).

Per sample ``j`` at host time ``t_j = t0 + j / rate`` (the simulation's clock is the host clock)::

    W(t_j - delay)            true wrench, linearly interpolated between plant steps (4 kHz), averaged over
                              the sample period centred on t_j - delay (``average_over_period``), + setup weight
    V = S A^-1 W              the calibration's origin_to_volts (inverse of eq. 141)
    V = sensor effects(V)     gain errors, offsets, drift (sim_backends.effects)
    V += offsets + noise      per-channel amplifier offsets, white noise (rms noise_v)

``read_block(n)`` waits (on the shared clock: a virtual clock just jumps) until the block's last sample has been
acquired and the plant has been integrated past it, so in virtual-clock mode reading the DAQ advances the
simulation. ``available()`` / ``read_available()`` give what is ready now without waiting.

The rows -> volts conversion (a "pull") runs on the compiled kernel of :mod:`sim_backends.daq_kernel` where numba
is installed (the ``fast`` extra) and ``RIG_SIM_JIT`` is not ``0``, else on numpy (``_pull``); the two agree to
~1e-15 relative (pinned by tests/sim_core/test_daq_kernel.py and test_daq_mean_kernel.py), with the same noise
draws, for samples at their instants and averaged over their periods (the default; numpy: ``window_means``).
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from drivers.fsm.daq import DaqBlock, DaqError, DaqOverrun, DaqSourceBase, DaqTimeout, block_t0_ns
from drivers.fsm.daq_socket import encode_block
from sim_backends.jit import jit_wanted

MAX_RATE_HZ = 41667.0
NOISE_BLOCK = 512
"""Samples of noise drawn at a time (``SimDaqSource._noise``): a draw costs ~60 ns per sample (six normals), so
the pull that draws the next block takes ~30 us longer (on a wall clock it may be the read's own pull)."""
LAZY_PULL_MAX_ROWS = 4000
"""``available()`` on a virtual clock counts up to this many new plant rows (1 s at 4 kHz) without pulling them."""
READ_EARLY_S = 0.0004
"""A blocking read on a wall clock wakes this long before its block is due, converts the rows so far, then
polls the clock until the block is due (yielding the interpreter at each look), and converts the rest: a sleep
overshoots by ~0.1 ms, and code run right after one runs several times slower than warm (cold caches, a core
coming out of idle): a read that sleeps until the block is due returns a few tenths of a ms after it without
numba, most of it its own conversion."""


@dataclass
class DaqSimConfig:
    """Settings of the simulated DAQ and load-cell amplifiers (the simulator's own)."""

    rate_hz: float = 5000.0
    """Per-channel sample rate, 1..41667 S/s (PCI-6221: 250 kS/s aggregate over six channels)."""
    noise_v: float = 0.0
    """White noise rms per channel [V] (a load-cell amplifier: ~0.5 mV)."""
    offsets_v: tuple[float, ...] | None = None
    """Per-channel amplifier offsets [V] (6); None = zero."""
    setup_mass_kg: float = 0.35
    """Static mass of the set-up on the sensor (frame, motors, gearboxes) -- the tare removes its weight."""
    setup_com_m: tuple[float, float, float] = (0.0, 0.0, 0.05)
    """Its centre of mass in the FSM frame [m]."""
    seed: int = 0
    calibration: object | None = None
    """A ``drivers.fsm.Calibration``; None = ``default_calibration()``."""
    average_over_period: bool = True
    """Each sample is the mean of the interpolated wrench over its sample period (centred on its instant), as an
    integrating converter takes it, instead of its value at the instant. The wrench between plant steps is only
    the linear interpolation of the steps' values: sampled at instants, the images of the plant rate it carries
    (e.g. the drives' current ripple near 1 kHz: at 4 kHz steps and 5 kHz samples its image at 5 kHz) fold onto
    low frequencies; the mean over a period has zeros at the sample rate's multiples, where they fold to zero."""

    def validate(self) -> "DaqSimConfig":
        if not 1.0 <= float(self.rate_hz) <= MAX_RATE_HZ:
            raise ValueError(f"DAQ rate_hz must be within 1..{MAX_RATE_HZ:g} S/s, got {self.rate_hz}")
        if not 0.0 <= float(self.noise_v) <= 1.0:
            raise ValueError(f"DAQ noise_v must be within 0..1 V rms, got {self.noise_v}")
        if self.offsets_v is not None and len(self.offsets_v) != 6:
            raise ValueError(f"DAQ offsets_v must have 6 entries (one per load cell), got {len(self.offsets_v)}")
        if not 0.0 <= float(self.setup_mass_kg) <= 5.0:
            raise ValueError(f"DAQ setup_mass_kg must be within 0..5 kg, got {self.setup_mass_kg}")
        if len(self.setup_com_m) != 3:
            raise ValueError("DAQ setup_com_m must be (x, y, z) in m")
        return self


def realistic_offsets_v(seed: int, sigma_v: float = 0.01) -> tuple[float, ...]:
    """Six amplifier offsets drawn from the seed (rms ``sigma_v``)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xDA0])
    return tuple(float(x) for x in rng.normal(0.0, sigma_v, 6))


def window_means(tw: np.ndarray, UT: np.ndarray, s: np.ndarray, width: float) -> np.ndarray:
    """(6, n): the mean over ``[s - width / 2, s + width / 2]`` of the linear interpolant of the columns of
    ``UT`` (6, rows) at the times ``tw`` (increasing, at least two rows; the first column's value before
    ``tw[0]``; every window ends at or before ``tw[-1]``), ``s`` increasing; exact for a piecewise linear
    function.

    With ``ra``, ``rb`` the rows at or before the window's start ``a`` and end ``b`` (row 0 before the first
    row) and ``P(r, x) = (x - t_r) (U_r + U(x)) / 2`` the integral from row ``r`` to ``x`` within its interval,
    the window's integral is the whole row intervals ``ra .. rb - 1`` (their trapezoids, summed per window) plus
    ``P(rb, b)`` minus ``P(ra, a)`` (before the first row ``U(a) = U_0`` and ``a - t_0 < 0``: the constant part
    comes out of the same formula). Each window's sum uses only its own rows: the same value however the rows
    came in. Where no window spans more than one whole interval (windows no longer than a row period), that
    interval (the one after ``ra``) comes from the values already taken at the ends; else from a table of the
    intervals' trapezoids."""
    hw = 0.5 * width
    x = (s[:, None] + np.array((-hw, hw))).ravel()  # the windows' ends, interleaved: a0, b0, a1, b1, ...
    hi = tw.searchsorted(x, "right")  # the row after each end
    before = x[0] < tw[0]  # windows starting before the first row (the first pull, with a DAQ delay)
    if before:
        np.maximum(hi, 1, out=hi)
    if x[-1] >= tw[-1]:  # an end on the last row: the interval before it
        np.minimum(hi, tw.size - 1, out=hi)
    lo = hi - 1  # the row at or before each end
    t_lo = tw.take(lo)
    d = x - t_lo
    den = tw.take(hi)
    den -= t_lo
    frac = d / den
    if before:
        np.maximum(frac, 0.0, out=frac)  # before the first row: its value
    u_lo = UT.take(lo, axis=1)
    u = UT.take(hi, axis=1)
    ra, rb = lo[0::2], lo[1::2]
    n_in = rb - ra  # whole row intervals inside each window
    if n_in.max() <= 1:
        # twice the trapezoid of the interval after ra: the operations of its entry in the table below, so a
        # window gets the same value from either branch
        out = u_lo[:, 0::2] + u[:, 0::2]
        out *= den[0::2]
        out *= n_in
    else:
        seg = (tw[1:] - tw[:-1]) * (UT[:, 1:] + UT[:, :-1])  # twice each row interval's integral
        out = np.add.reduceat(seg, lo, axis=1)[:, 0::2]  # intervals ra .. rb - 1 (one too many where ra == rb)
        out *= n_in > 0
    u -= u_lo
    u *= frac
    u += u_lo  # the interpolant at each end
    u += u_lo
    u *= d  # 2 P(row at or before the end, the end)
    out += u[:, 1::2]
    out -= u[:, 0::2]
    out *= 0.5 / width
    return out


class _SampleBuffer:
    """The source's FIFO of generated samples: ``drivers.fsm.daq_socket.BlockRechunker``'s ``push`` / ``pop`` / ``_contiguous``
    for the simulator's stream, which is contiguous by construction (so the count is kept, not recomputed),
    and a block popped whole is handed out as it is (no copy)."""

    def __init__(self, t0_ns: int, rate_hz: float) -> None:
        self._blocks: deque[DaqBlock] = deque()
        self._offset = 0  # samples of _blocks[0] already consumed
        self._n = 0  # samples buffered
        self._t0_ns = t0_ns
        self._rate_hz = rate_hz

    def push(self, block: DaqBlock) -> None:
        n = block.volts.shape[1]
        if n:
            if self._blocks:
                last = self._blocks[-1]
                if block.first_index != last.first_index + last.volts.shape[1]:
                    raise DaqError("simulated DAQ: internal error, a generated block does not follow the last one")
            self._blocks.append(block)
            self._n += n

    def _contiguous(self) -> int:
        return self._n

    def pop(self, n: int, partial: bool = False) -> DaqBlock | None:
        if self._n < n:
            if not (partial and self._n):
                return None
            n = self._n
        blocks = self._blocks
        b = blocks[0]
        off = self._offset
        bn = b.volts.shape[1]
        self._n -= n
        if off == 0 and bn == n:
            blocks.popleft()
            return b
        first_index = b.first_index + off
        if bn - off > n:
            volts = b.volts[:, off:off + n]
            self._offset = off + n
        else:
            parts, need = [], n
            while need:
                b = blocks[0]
                bn = b.volts.shape[1]
                take = min(need, bn - self._offset)
                parts.append(b.volts[:, self._offset:self._offset + take])
                need -= take
                self._offset += take
                if self._offset == bn:
                    blocks.popleft()
                    self._offset = 0
            volts = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        return DaqBlock(t0_ns=block_t0_ns(self._t0_ns, first_index, self._rate_hz), rate_hz=self._rate_hz,
                        volts=volts, first_index=first_index)


class SimDaqSource(DaqSourceBase):
    """In-process DAQ source over a simulated rig's coupled plant (see the module docstring).

    ``runtime``: the :class:`~sim_backends.runtime.SimRuntime`; ``plant``: its
    :class:`~sim_backends.coupled.CoupledPlant`; ``effects``: the rig's :class:`EffectSet`.
    """

    n_channels = 6

    def __init__(self, runtime, plant, config: DaqSimConfig | None = None, effects=None,
                 block_size: int | None = None) -> None:
        super().__init__()
        from drivers.fsm import default_calibration
        from sim_backends.effects import EffectSet

        if not hasattr(plant, "open_history"):
            raise DaqError("the simulated DAQ needs the coupled plant (SimRigConfig(plant='coupled')); "
                           "the rigid plant has no forces")
        self.config = (config or DaqSimConfig()).validate()
        self.rt = runtime
        self.plant = plant
        self.clock = runtime.clock
        self.rate_hz = float(self.config.rate_hz)
        self.block_size = int(block_size) if block_size else max(1, int(round(self.rate_hz * 0.05)))
        self.effects = effects if effects is not None else EffectSet()
        cal = self.config.calibration or default_calibration()
        self.calibration = cal
        self._to_volts = np.asarray(cal.origin_to_volts, dtype=float)
        self._delay_ns = self.effects.delay_s * 1e9
        self._average = bool(self.config.average_over_period)
        # a sample needs the rows up to its window's end: half a period after its instant when averaged
        self._cover_delay_ns = self._delay_ns - (0.5e9 / self.rate_hz if self._average else 0.0)
        self._offsets = np.asarray(self.config.offsets_v or (0.0,) * 6, dtype=float)[:, None]
        g = plant.model.g_vec
        m = float(self.config.setup_mass_kg)
        F = np.array([m * g[0], m * g[1], m * g[2]])
        r = np.asarray(self.config.setup_com_m, dtype=float)
        self.setup_wrench = np.concatenate([F, np.cross(r, F)])
        self._reader = None
        self.samples_lost = 0
        self._injected_overrun = 0
        self._use_jit = jit_wanted()
        """Take the compiled pull (``sim_backends.daq_kernel``) where it applies; set before ``start()``."""
        self._kernel = None
        self._direct_max = 0  # see read_available
        self._direct: DaqBlock | None = None
        self.wake_ns: int | None = None
        """On a wall clock, the host time a blocking read waits for, until it has its block (None when no read
        waits): the rig's ticker does not convert rows for the sources then (``SimulatedRig._prefetch_daq``)."""

    # ------------------------------------------------------------------ fault injection
    def inject_overrun(self, lost_samples: int = 1000) -> None:
        """Make the next read fail as NI-DAQmx does when its buffer was overwritten (error -200279,
        ``SAMPLES_NO_LONGER_AVAILABLE``): :class:`DaqOverrun` with ``lost_samples`` per channel lost."""
        if isinstance(lost_samples, bool) or int(lost_samples) < 1:
            raise ValueError(f"inject_overrun: lost_samples must be an integer >= 1, got {lost_samples!r}")
        self._injected_overrun = int(lost_samples)

    # ------------------------------------------------------------------ life cycle
    def _start(self) -> None:
        with self.rt.lock:
            self.rt.run_events(self.clock.now_ns())
            self.rt.advance_to(self.clock.now_ns())
            self._reader = self.plant.open_history()
            self._k0 = self._reader.pos  # step index of the first row
            self._t_k0 = int(self.rt.t_ns)  # its time
            self.t0_ns = self._t_k0
        self._period = float(self.rt.period_ns)
        self._dt_sample_ns = 1e9 / self.rate_hz
        self._rng = np.random.default_rng([int(self.config.seed) & 0xFFFFFFFF, 0x5DA0])
        self._noise_buf = np.zeros((6, 0))
        self._noise_pos = 0
        self._next = 0  # next sample index to generate
        # the buffered plant rows: their times (ns since t0) and their load in volts space, (6, rows)
        self._tw = np.zeros(0)
        self._UT = np.zeros((6, 0))
        self._setup_rows_to_volts()
        self._chunks = _SampleBuffer(self.t0_ns, self.rate_hz)
        self._lazy_available = bool(self.clock.virtual) and hasattr(self.plant, "k")
        self._last_end = 0
        self._pending_lost = 0

    def _setup_rows_to_volts(self) -> None:
        """The linear maps of a pull (see :meth:`_pull`): rows -> per-side loads -> volts, folded."""
        from sim_backends.coupled import CoupledPlant
        from sim_backends.effects import PlantEffect

        plant = self.plant
        A = self._to_volts
        extra = any(type(e).wrench_extra is not PlantEffect.wrench_extra for e in plant.effects.plant)
        self._fast_rows = (isinstance(plant, CoupledPlant) and not extra and "wrench_of" not in vars(plant)
                           and type(plant).wrench_of is CoupledPlant.wrench_of)
        # U = W A^T per row; on the tables W = side_loads @ mix, so U^T = (mix A^T)^T side_loads^T
        self._side_to_u_t = np.ascontiguousarray((plant.tables.mix @ A.T).T) if self._fast_rows else None
        # the same with its columns in the order of ``side_loads_t``'s rows taken six at a time ((Fy, Fz, Mx) x
        # (side 1, side 2) interleaved: row 2 q + side), so the numpy pull multiplies them as they come
        self._qside_to_u = (np.ascontiguousarray(self._side_to_u_t[:, [3 * (j % 2) + j // 2 for j in range(6)]])
                            if self._fast_rows else None)
        self._row_to_u = np.ascontiguousarray(A.T)
        c = A @ self.setup_wrench  # the setup weight in volts
        self._sensor_fx = list(self.effects.sensor)
        if not self._sensor_fx:
            c = c + self._offsets[:, 0]  # nothing between the weight and the offsets: one addition
        self._const_v = np.ascontiguousarray(c[:, None])
        self._kernel = None
        if self._use_jit:
            from sim_backends import daq_kernel

            if daq_kernel.available():
                self._kernel = daq_kernel
                # averaged, the window reaches back about a sample period: the state keeps the rows it needs
                self._kstate = daq_kernel.new_state(
                    daq_kernel.state_rows(1e9 / self.rate_hz, float(self.rt.period_ns)) if self._average else 1)
                self._kconst = np.ascontiguousarray(c)
                self._no_noise = np.zeros((6, 0))
                self._noise_on = self.config.noise_v > 0
                tab = plant.tables
                self._ktab = (np.ascontiguousarray(tab.wrench_t), int(tab.n), float(tab.phi0),
                              float(tab.inv_h), self._side_to_u_t) if self._fast_rows else None

    def _stop(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    # ------------------------------------------------------------------ generation
    def _pull(self) -> None:
        """Turn new plant rows into samples (all samples whose physics time is covered by the rows).

        One pull is a few dozen rows and samples, so it is written for few numpy calls (each costs ~1 us
        whatever its size): the rows go to volts space at once (``U = W A^T``; on the plant's tables the
        wrench's own mixing matrix is folded in), and the samples are interpolated between rows in that space
        (all six channels with one index look-up) -- linear maps commute with the linear interpolation, so
        the volts equal ``A (interp(W) + setup) + offsets`` to rounding (~1e-15 relative; pinned against the
        per-component ``np.interp`` reference in tests/sim_core). With the compiled kernel the rest is
        :meth:`_pull_compiled`."""
        first, rows = self._reader.take()
        if self._reader.lost:
            self._pending_lost += self._reader.lost
            self._reader.lost = 0
        if self._kernel is not None:
            return self._pull_compiled(first, rows)
        m = rows.shape[0]
        if m:
            n0 = first - self._k0
            # the rows' times, and one more: a pad row (a copy of the last) one step later, so every sample up
            # to the last row has a row after it (no index clamping) and one exactly on the last row gets its
            # value exactly, whichever pull it comes in (as with np.interp)
            tw = np.arange(n0, n0 + m + 1) * self._period
            if self._fast_rows:  # (Fy, Fz, Mx) per side, side-major (3, 2m) -> (6, m) -> volts space
                f = self.plant.tables.side_loads_t(np.ascontiguousarray(rows.T))
                UT = self._qside_to_u @ f.reshape(6, m)
            else:
                UT = (self.plant.wrench_of(rows[:, 0:2], rows[:, 2:4], rows[:, 4:6]) @ self._row_to_u).T
            if self._tw.size:
                self._tw = np.concatenate((self._tw[:-1], tw))
                self._UT = np.concatenate((self._UT[:, :-1], UT, UT[:, -1:]), axis=1)
            else:
                self._tw = tw
                self._UT = np.concatenate((UT, UT[:, -1:]), axis=1)
        tw = self._tw
        r = tw.size - 1  # real rows
        if r <= 0:
            return
        t_cover = tw[r - 1]
        # samples j with j*dts - delay <= t_cover
        j_end = int(math.floor((t_cover + self._cover_delay_ns) / self._dt_sample_ns + 1e-9)) + 1
        j0 = self._next
        if j_end <= j0:
            return
        t_rel = np.arange(j0, j_end) * self._dt_sample_ns
        s = t_rel - self._delay_ns
        UT = self._UT
        if self._average:
            V = self._period_means(tw, UT, s)
        else:
            V = self._instants(tw, UT, s)
        V += self._const_v
        if self._sensor_fx:
            t_s = t_rel * 1e-9
            for e in self._sensor_fx:
                V = e.apply_volts(V, t_s)
            V = V + self._offsets
        if self.config.noise_v > 0:
            V += self._noise(j_end - j0)
        block = DaqBlock(block_t0_ns(self.t0_ns, j0, self.rate_hz), self.rate_hz, V, j0)
        if j0 == self._last_end and j_end - j0 <= self._direct_max:
            self._direct = block  # read_available hands it out as it is (as the compiled pull's)
        else:
            self._chunks.push(block)
        self._next = j_end
        # keep the rows still needed for interpolation (the next sample's window start minus one row)
        s_next = j_end * self._dt_sample_ns - self._delay_ns - (self._dt_sample_ns / 2 if self._average else 0.0)
        keep = min(int(tw.searchsorted(s_next, "right")) - 2, r - 1)
        if keep > 0:
            self._tw = tw[keep:]
            self._UT = UT[:, keep:]

    def _period_means(self, tw: np.ndarray, UT: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(6, n): the mean of the rows' linear interpolant (the first row's value before it) over the sample
        period centred on each physics time ``s`` (:func:`window_means`)."""
        return window_means(tw, UT, s, self._dt_sample_ns)

    def _instants(self, tw: np.ndarray, UT: np.ndarray, s: np.ndarray) -> np.ndarray:
        # linear interpolation between rows, all channels at once: V = lo + (hi - lo) frac, frac in [0, 1)
        # (a numpy call costs ~1 us whatever its size, np.clip ~10 us: the clamps only where needed)
        hi = tw.searchsorted(s, "right")  # the row after each sample (the pad row after the last)
        before = s[0] < tw[0]  # samples before the first row (the first pull, with a DAQ delay): row 0's value
        if before:
            np.maximum(hi, 1, out=hi)
        lo_i = hi - 1
        t_lo = tw.take(lo_i)
        frac = s - t_lo
        frac /= tw.take(hi) - t_lo
        if before:
            np.maximum(frac, 0.0, out=frac)
        V = UT.take(hi, axis=1)
        lo = UT.take(lo_i, axis=1)
        V -= lo
        V *= frac
        V += lo
        return V

    def _pull_compiled(self, first: int, rows: np.ndarray) -> None:
        """:meth:`_pull` on the compiled kernel (``sim_backends.daq_kernel``): the same samples (the same
        count and time stamps, volts to ~1e-15 relative, the same noise draws). The kernel's state keeps the
        rows still needed between pulls (the last one; averaged, those from the next window's start on); no new
        row means no new sample (the rows cover what they did).
        Written for few Python operations (a pull is 30..200 rows; the kernel's call costs ~5..25 us)."""
        m = rows.shape[0]
        if not m:
            return
        if not rows.flags.c_contiguous:
            rows = np.ascontiguousarray(rows)
        n0 = first - self._k0
        period = self._period
        dts = self._dt_sample_ns
        delay = self._delay_ns
        j0 = self._next
        # samples j with j*dts - delay (+ dts/2 averaged) <= the last row's time (the numpy path's count, the same
        # float operations)
        j_end = int(math.floor(((n0 + m - 1) * period + self._cover_delay_ns) / dts + 1e-9)) + 1
        n = j_end - j0 if j_end > j0 else 0
        sensor_fx = self._sensor_fx
        if n and self._noise_on and not sensor_fx:
            pos = self._noise_pos
            if pos + n <= self._noise_buf.shape[1]:
                self._noise_pos = pos + n
                noise = self._noise_buf
            else:
                noise, pos = np.ascontiguousarray(self._noise(n)), 0
        else:
            noise, pos = self._no_noise, 0
        ktab = self._ktab
        if ktab is not None:
            V = self._kernel.pull_tables(rows, n0, period, ktab[0], ktab[1], ktab[2], ktab[3], ktab[4], j0, n, dts,
                                         delay, self._kconst, noise, pos, self._kstate, self._average)
        else:
            U = np.ascontiguousarray(self.plant.wrench_of(rows[:, 0:2], rows[:, 2:4], rows[:, 4:6]) @ self._row_to_u)
            pull = self._kernel.mean_samples if self._average else self._kernel.interp_samples
            V = pull(U, n0, period, j0, n, dts, delay, self._kconst, noise, pos, self._kstate)
        if not n:
            return
        if sensor_fx:
            t_s = np.arange(j0, j_end) * dts * 1e-9
            for e in sensor_fx:
                V = e.apply_volts(V, t_s)
            V = V + self._offsets
            if self._noise_on:
                V += self._noise(n)
        block = DaqBlock(block_t0_ns(self.t0_ns, j0, self.rate_hz), self.rate_hz, V, j0)
        self._next = j_end
        if j0 == self._last_end and n <= self._direct_max:
            self._direct = block  # read_available hands it out as it is: it is all there is (the buffer is empty)
        else:
            self._chunks.push(block)

    def _noise(self, m: int) -> np.ndarray:
        """The next ``m`` samples' noise (6, m) [V]: ``noise_v * standard_normal``, drawn ``NOISE_BLOCK`` samples
        at a time (the noise does not depend on the plant, so it can be drawn ahead; the generator's stream is
        the same whether drawn in one call or in many, so the values equal per-pull draws exactly)."""
        buf, pos = self._noise_buf, self._noise_pos  # buf: (6, block), channels contiguous like the volts
        if pos + m <= buf.shape[1]:
            self._noise_pos = pos + m
            return buf[:, pos:pos + m]
        rest = buf[:, pos:]
        need = m - rest.shape[1]
        z = self._rng.standard_normal((max(NOISE_BLOCK, need), 6))
        self._noise_buf = np.ascontiguousarray((self.config.noise_v * z).T)
        self._noise_pos = need
        fresh = self._noise_buf[:, :need]
        return np.concatenate((rest, fresh), axis=1) if rest.shape[1] else fresh

    def _time_needed_ns(self, last_index: int) -> int:
        """Runtime time at which sample ``last_index`` can be generated."""
        s = last_index * self._dt_sample_ns - self._cover_delay_ns
        k = max(0, math.ceil(s / self._period - 1e-9))
        return int(self._t_k0 + (k + 1) * self._period)

    def _catch_up(self, t_ns: int) -> None:
        with self.rt.lock:
            self.rt.run_events(t_ns)
            self.rt.advance_to(t_ns)
            self._pull()

    def _check_lost(self) -> None:
        if self._injected_overrun:
            lost, self._injected_overrun = self._injected_overrun, 0
            self.samples_lost += lost
            raise DaqOverrun(lost, "DAQ overrun reported by NI-DAQmx (error -200279: the requested samples are no "
                             f"longer available, they were overwritten); at least {lost} samples per channel lost; "
                             "restart the acquisition", first_lost_index=self._last_end)
        if self._pending_lost:
            lost, self._pending_lost = self._pending_lost, 0
            self.samples_lost += lost
            raise DaqOverrun(lost, f"simulated DAQ: {lost} plant steps of force data were dropped because the "
                             "DAQ was not read for too long; read it at least every minute")

    def _read(self, n: int, timeout_s: float) -> DaqBlock:
        last = self._last_end + n - 1
        t_need = max(self._time_needed_ns(last), block_t0_ns(self.t0_ns, last, self.rate_hz))
        now = self.clock.now_ns()
        if not self.clock.virtual and t_need - now > timeout_s * 1e9:
            self.clock.sleep(timeout_s)
            self._catch_up(self.clock.now_ns())
            raise DaqTimeout(f"simulated DAQ: {n} samples not acquired within {timeout_s} s")
        wall = not self.clock.virtual
        if wall:
            self.wake_ns = t_need
        try:
            early = t_need - int(READ_EARLY_S * 1e9)
            if wall and READ_EARLY_S > 0 and now < early:  # see READ_EARLY_S
                self.clock.sleep_until_ns(early)
                self._catch_up(self.clock.now_ns())
                while self.clock.now_ns() < t_need:
                    time.sleep(0)
            self.clock.sleep_until_ns(t_need)
            self._catch_up(t_need)
            self._check_lost()
            block = self._chunks.pop(n)
        finally:
            self.wake_ns = None
        if block is None:  # cannot happen unless the plant was not advanced (e.g. closed rig)
            raise DaqTimeout(f"simulated DAQ: {n} samples not available (simulation not advancing)")
        self._last_end = block.end_index
        return self._stamped(block)

    def _stamped(self, block: DaqBlock) -> DaqBlock:
        """The block with t0 from the sample clock (the rechunker's t0 can be 1 ns off by rounding twice)."""
        t0 = block_t0_ns(self.t0_ns, block.first_index, self.rate_hz)
        if t0 == block.t0_ns:
            return block
        return DaqBlock(t0_ns=t0, rate_hz=block.rate_hz, volts=block.volts, first_index=block.first_index)

    # ------------------------------------------------------------------ non-blocking
    def available(self) -> int:
        """Samples per channel ready now (the simulation is brought up to the clock's now first).

        On a virtual clock the count is computed from the plant's step count, without turning the new rows into
        samples (the next read does, in one pull: the runner's FSM pump asks every tick and reads once a block
        is ready), unless more than ``LAZY_PULL_MAX_ROWS`` rows wait (so a source only polled keeps its rows
        out of the plant history's overrun, as before). The wall-clock ticker's prefetch relies on this call
        pulling, so there it always does."""
        if self._closed or not self._started:
            self._require_started()
        now = self.clock.now_ns()
        rt = self.rt
        with rt.lock:
            rt.run_events(now)
            rt.advance_to(now)
            if self._lazy_available:
                k = self.plant.k  # rows recorded: steps k0 .. k-1
                if k - self._reader.pos <= LAZY_PULL_MAX_ROWS:
                    return self._samples_covered(k - self._k0) - self._last_end
            self._pull()
        return self._chunks._contiguous()

    def _samples_covered(self, n_rows: int) -> int:
        """How many samples (from index 0) ``n_rows`` plant rows since the start cover: those ``j`` with
        ``j * dts - delay <= (n_rows - 1) * period`` (the pull's count, the same float operations)."""
        if n_rows <= 0:
            return self._next
        return max(self._next, int(math.floor(((n_rows - 1) * self._period + self._cover_delay_ns) / self._dt_sample_ns
                                              + 1e-9)) + 1)

    def read_available(self, max_n: int | None = None) -> DaqBlock | None:
        """Whatever samples are ready now (at most ``max_n``), or None; never waits."""
        if self._closed or not self._started:
            self._require_started()
        now = self.clock.now_ns()
        rt = self.rt
        with rt.lock:  # _catch_up, inlined (the runner's FSM pump calls this every tick)
            rt.run_events(now)
            rt.advance_to(now)
            # the compiled pull may hand its block back instead of pushing it when the buffer is empty and the
            # block fits in max_n (then it is what the pop below would return: no push/pop round trip)
            self._direct_max = max_n if max_n else 1 << 62
            try:
                self._pull()
            finally:
                self._direct_max = 0
            block, self._direct = self._direct, None
        if self._injected_overrun or self._pending_lost:
            if block is not None:
                self._chunks.push(block)  # kept for the read after the overrun, as any buffered sample
            self._check_lost()
        if block is not None:
            self._last_end = block.end_index
            return block
        # a partial pop takes what is there (at most max_n), None when nothing is: one buffer round trip
        block = self._chunks.pop(max_n if max_n else 1 << 62, partial=True)
        if block is None:
            return None
        self._last_end = block.end_index
        return self._stamped(block)

    def _require_started(self) -> None:
        if self._closed:
            raise DaqError("DAQ source is closed; create a new one to acquire again")
        if not self._started:
            raise DaqError("DAQ source not started: call start() before reading")


class DaqSocketServer:
    """Serve DAQ blocks over loopback TCP (``drivers.fsm.daq_socket`` wire format), one client at a time.

    ``make_source()`` builds a fresh DaqSource per connection (so each client's stream starts at index 0); the
    server thread reads ``block_size`` samples at a time and sends each block as one frame.
    """

    def __init__(self, make_source: Callable[[], object], host: str = "127.0.0.1", port: int = 0,
                 block_size: int = 250, dtype: str = "float64") -> None:
        self._make = make_source
        self.block_size = int(block_size)
        self.dtype = dtype
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, int(port)))
        self._sock.listen(1)
        self._sock.settimeout(0.2)
        self.host, self.port = self._sock.getsockname()[:2]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.blocks_sent = 0

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def start(self) -> "DaqSocketServer":
        self._thread = threading.Thread(target=self._serve, name="sim-daq-server", daemon=True)
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                self._stream(conn)
            except Exception as exc:  # noqa: BLE001 - reported through .error
                self.error = exc
            finally:
                try:
                    conn.close()
                except OSError:
                    pass

    def _stream(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        src = self._make()
        try:
            src.start()
            while not self._stop.is_set():
                try:
                    block = src.read_block(self.block_size, timeout_s=0.5)
                except DaqTimeout:
                    continue
                try:
                    conn.sendall(encode_block(block, self.dtype))
                except OSError:
                    return  # client went away
                self.blocks_sent += 1
        finally:
            src.close()

    def stop(self) -> None:
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
