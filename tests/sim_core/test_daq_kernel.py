"""The simulated DAQ's compiled pull (``sim_backends.daq_kernel``) against its numpy path (``RIG_SIM_JIT=0``,
the reference): the same blocks (indices, time stamps, counts) at every read of a whole ragged run, volts to
1e-12 relative, over the sweep's case (noise + offsets), a DAQ delay (samples before the first row), sensor
gain / offset / drift effects, external loads (the general wrench path) and several samples per row; the noise
equal to the generator's own stream; the kernel's pieces against hand computations and the tables; and the
fall-backs (numba missing, ``RIG_SIM_JIT=0``)."""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.model import RigModel
from sim_backends import daq_kernel
from sim_backends.coupled import CoupledPlant
from sim_backends.daq_sim import SimDaqSource
from tests.sim_core.daq_runs import assert_runs_agree, jogging_rig, ragged_pieces, ragged_run, source

needs_jit = pytest.mark.skipif(not daq_kernel.available(), reason="numba missing or RIG_SIM_JIT=0")

PLANT = CoupledPlant(RigModel())


def _rig(effects, noise_v, rate_hz, seed=7):
    return jogging_rig(effects, noise_v, rate_hz, seed=seed)


_source = source


def _run(effects, noise_v, rate_hz, jit, n_reads=200, seed=11):
    """A ragged run as the runner and the tare read (non-blocking reads after ragged plant steps, some blocking
    reads), from the first pull on; returns what each call gave."""
    rig, daq = _rig(effects, noise_v, rate_hz)
    return ragged_run(rig, daq, jit, n_reads=n_reads, seed=seed, p_count=0.2, p_available=0.8,
                      steps=(0, 1, 2, 3, 29, 30, 41, 400))


CASES = [
    ((), 0.0005, 5000.0),  # the sweep's: tables path, noise, offsets folded into the constant
    (("daq_delay:delay_ms=0.37", "sensor_gain:fraction=0.05,channel=2", "sensor_offset:volts=0.02,channel=4"),
     0.0005, 5000.0),  # delay (samples before row 0 on the first pull), sensor effects between weight and offsets
    (("aero_quadratic:drag_n_s2=0.01", "sensor_drift:volts_per_s=0.01", "daq_delay:delay_ms=1.3"), 0.0,
     3000.0),  # external loads: the general wrench path (the kernel interpolates only); fewer samples than rows
    (("daq_delay:delay_ms=2.1",), 0.0, 41667.0),  # several samples per row, a delay of several rows
]


@needs_jit
@pytest.mark.parametrize("effects,noise_v,rate_hz", CASES)
def test_compiled_pull_equals_the_numpy_path_over_a_whole_run(effects, noise_v, rate_hz):
    new = _run(effects, noise_v, rate_hz, jit=True)
    ref = _run(effects, noise_v, rate_hz, jit=False)
    n_samples, allv = assert_runs_agree(new, ref)
    assert n_samples > 2000
    assert np.ptp(allv[1]) > 0.01  # really dynamic


@needs_jit
def test_noise_is_the_generators_stream_on_the_compiled_path():
    """Volts with noise minus volts without (same run) = noise_v * the generator's standard normals, drawn in
    sample order (six per sample), whatever the pull sizes (several NOISE_BLOCK refills)."""
    noise_v = 0.003
    noisy = _run((), noise_v, 5000.0, jit=True, n_reads=400)
    clean = _run((), 0.0, 5000.0, jit=True, n_reads=400)
    d = np.concatenate([a.volts - b.volts for (_, a), (_, b) in zip(noisy, clean)
                        if a is not None and not isinstance(a, int)], axis=1)
    assert d.shape[1] > 4096 * 2
    rng = np.random.default_rng([7, 0x5DA0])  # DaqSimConfig.seed = 7 (see _rig), the source's stream
    z = noise_v * rng.standard_normal((d.shape[1], 6)).T
    assert np.max(np.abs(d - z)) <= 1e-13


# ---------------------------------------------------------------------------------------------- the kernel's pieces
def _tables_args():
    tab = PLANT.tables
    return np.ascontiguousarray(tab.wrench_t), int(tab.n), float(tab.phi0), float(tab.inv_h)


@needs_jit
@settings(max_examples=60, deadline=None)
@given(st.integers(1, 200), st.integers(0, 2**31), st.sampled_from([1.0, 50.0, 1e5]))
def test_rows_to_u_equals_the_tables_side_loads_and_the_folded_map(m, seed, angle_range):
    rng = np.random.default_rng(seed)
    rows = np.empty((m, 8))
    rows[:, 0:2] = rng.uniform(-angle_range, angle_range, (m, 2))
    rows[:, 2:4] = rng.uniform(-60.0, 60.0, (m, 2))
    rows[:, 4:6] = rng.uniform(-3000.0, 3000.0, (m, 2))
    rows[:, 6:8] = rng.uniform(-10.0, 10.0, (m, 2))
    s2u = rng.normal(size=(6, 6))
    wt, n_tab, phi0, inv_h = _tables_args()
    u = daq_kernel.rows_to_u(rows, wt, n_tab, phi0, inv_h, s2u)
    f = PLANT.tables.side_loads(rows[:, 0:2], rows[:, 2:4], rows[:, 4:6])  # (m, 6): side 1, side 2
    ref = f @ s2u.T
    assert u.shape == (m, 6)
    assert np.max(np.abs(u - ref)) <= 1e-12 * (1.0 + np.max(np.abs(ref)))


def _interp(u, n0, period, j0, n, dts, delay, const, noise=None, pos=0, state=None):
    state = daq_kernel.new_state() if state is None else state
    noise = np.zeros((6, 0)) if noise is None else noise
    return daq_kernel.interp_samples(np.ascontiguousarray(u), n0, period, j0, n, dts, delay, const, noise, pos,
                                     state), state


@needs_jit
def test_interp_samples_by_hand():
    """Rows at 0, 250, 500 us (period 250000 ns) with loads 0, 10, 30 (channel c: times c + 1), samples every
    100 us from -200 us (a delay of 200 us): before row 0 -> row 0; between -> the chord; the last row exactly
    -> its value; plus the constant."""
    u = np.outer([0.0, 10.0, 30.0], np.arange(1.0, 7.0))
    const = np.full(6, 0.5)
    out, state = _interp(u, 0, 250_000.0, 0, 8, 100_000.0, 200_000.0, const)
    s_us = np.arange(8) * 100.0 - 200.0  # -200 .. 500 us
    base = np.interp(s_us, [0.0, 250.0, 500.0], [0.0, 10.0, 30.0])  # hand: 0 0 0 4 8 14 22 30
    assert np.allclose(base, [0, 0, 0, 4, 8, 14, 22, 30])
    assert np.allclose(out, np.outer(np.arange(1.0, 7.0), base) + 0.5, rtol=0, atol=1e-12)
    assert state[0] == 1.0 and state[1] == 500_000.0 and np.array_equal(state[2:], u[2])


@needs_jit
@settings(max_examples=60, deadline=None)
@given(st.integers(2, 80), st.integers(0, 2**31), st.integers(0, 3_000_000), st.sampled_from([80_000.0, 200_000.0,
                                                                                                 333_333.3]))
def test_interp_samples_split_over_pulls_equals_one_pull_and_np_interp(m, seed, delay_ns, dts):
    """The state carries the last row: rows given in ragged pieces (with the samples each piece covers) give the
    same samples as all rows at once, and both equal np.interp per channel (clamped at the ends). To rounding:
    a sample within the count's 1e-9 tolerance after a piece's last row takes that row's value in the split
    (as the numpy path), the chord's at a fraction ~1e-15 in one pull. (A delay in whole ns, as the rig's.)"""
    delay = float(delay_ns)
    rng = np.random.default_rng(seed)
    period = 250_000.0
    u = rng.normal(size=(m, 6))
    const = rng.normal(size=6)
    t_rows = np.arange(m) * period

    def n_cover(last_row):  # samples j with j dts - delay <= the last row's time (as the DAQ)
        return int(np.floor((last_row * period + delay) / dts + 1e-9)) + 1

    whole, _ = _interp(u, 0, period, 0, n_cover(m - 1), dts, delay, const)
    state, parts = daq_kernel.new_state(), []
    for r0, r1, j0, j_end in ragged_pieces(rng, m, n_cover):
        out, state = _interp(u[r0:r1], r0, period, j0, j_end - j0, dts, delay, const, state=state)
        parts.append(out)
    split = np.concatenate(parts, axis=1)
    assert split.shape == whole.shape
    s = np.arange(whole.shape[1]) * dts - delay
    ref = np.stack([np.interp(s, t_rows, u[:, c]) for c in range(6)]) + const[:, None]
    scale = 1.0 + np.max(np.abs(ref))
    assert np.max(np.abs(split - whole)) <= 1e-12 * scale
    assert np.max(np.abs(whole - ref)) <= 1e-12 * scale


@needs_jit
def test_interp_samples_adds_the_noise_columns_from_the_position():
    u = np.zeros((2, 6))
    noise = np.arange(60.0).reshape(6, 10)
    out, _ = _interp(u, 0, 250_000.0, 0, 3, 100_000.0, 0.0, np.zeros(6), noise=noise, pos=4)
    assert np.array_equal(out, noise[:, 4:7])


@pytest.mark.parametrize("jit", [True, False] if daq_kernel.available() else [False])
def test_available_counts_without_pulling_as_a_pull_would(jit):
    """available() on a virtual clock counts the samples the plant's rows cover without pulling them (the FSM
    pump's pattern: a count every tick, a read once a block is ready): the same counts, blocks and volts as a
    source whose available() pulls; past LAZY_PULL_MAX_ROWS waiting rows it pulls."""
    from sim_backends.daq_sim import LAZY_PULL_MAX_ROWS

    runs = []
    for lazy in (True, False):
        rig, daq = _rig(("daq_delay:delay_ms=0.37",), 0.0005, 5000.0)
        src = _source(rig, daq, jit)
        assert src._lazy_available
        src._lazy_available = lazy
        rt, rng, got = rig.runtime, random.Random(3), []
        for _ in range(600):
            rig.clock.sleep_until_ns(rt.t_ns + rng.choice((0, 29, 30, 31)) * rt.period_ns)
            n = src.available()
            got.append(n)
            if n >= 250 or rng.random() < 0.05:
                b = src.read_available()
                got.append(b)
                assert b is None or b.n == n
        pos_before = src._reader.pos
        rig.clock.sleep_until_ns(rt.t_ns + (LAZY_PULL_MAX_ROWS + 10) * rt.period_ns)
        n_big = src.available()
        got.append(n_big)
        pulled = src._reader.pos > pos_before
        rig.close()
        runs.append((got, pulled))
    (lazy_got, lazy_pulled), (ref_got, _) = runs
    assert lazy_pulled  # a long wait: the rows were pulled into samples
    n_blocks = 0
    for a, b in zip(lazy_got, ref_got):
        if isinstance(b, int) or b is None:
            assert a == b
            continue
        assert (a.first_index, a.n, a.t0_ns) == (b.first_index, b.n, b.t0_ns)
        assert np.max(np.abs(a.volts - b.volts)) <= 1e-15 * 8 * (1.0 + np.max(np.abs(b.volts)))
        n_blocks += 1
    assert n_blocks > 50


# ---------------------------------------------------------------------------------------------- fall-backs
def test_rig_sim_jit_0_takes_the_numpy_path(monkeypatch):
    monkeypatch.setenv("RIG_SIM_JIT", "0")
    assert not daq_kernel.available()
    rig, daq = _rig((), 0.0005, 5000.0)
    src = SimDaqSource(rig.runtime, rig.plant, daq, rig.effects)
    src.start()
    assert src._kernel is None
    rig.clock.sleep_until_ns(rig.runtime.t_ns + 40 * rig.runtime.period_ns)
    b = src.read_available()
    assert b is not None and b.n > 0
    rig.close()
