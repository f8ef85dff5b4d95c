"""The simulated DAQ's compiled pull of samples averaged over their periods (``daq_kernel.mean_samples``, the
default ``average_over_period=True``) against its numpy path (``window_means``, ``RIG_SIM_JIT=0``, the
reference): the same blocks (indices, time stamps, counts) at every read of whole ragged runs, volts to 1e-12
relative, over pulls of many sizes, with and without a DAQ delay, with noise, at sample periods shorter and
longer than the plant's row period (a window over many rows: the kernel's state keeps them); and the kernel
against hand computations and against ``window_means`` on the same rows, split over pulls or in one."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backends import daq_kernel
from sim_backends.daq_sim import window_means
from tests.sim_core.daq_runs import assert_runs_agree, jogging_rig, ragged_pieces, ragged_run

needs_jit = pytest.mark.skipif(not daq_kernel.available(), reason="numba missing or RIG_SIM_JIT=0")



def _run(effects, noise_v, rate_hz, jit, n_reads=220, seed=13):
    """A ragged run from the first pull on: non-blocking reads after the plant moved on by 0..400 steps (pulls
    of as many rows), counts, and blocking reads; returns what each call gave."""
    rig, daq = jogging_rig(effects, noise_v, rate_hz, seed=5, average_over_period=True)
    return ragged_run(rig, daq, jit, n_reads=n_reads, seed=seed, p_count=0.15, p_available=0.85,
                      steps=(0, 1, 2, 3, 5, 29, 30, 41, 400))


CASES = [
    ((), 0.0005, 5000.0),  # the sweep's: a window (200 us) shorter than a row period (250 us), noise
    (("daq_delay:delay_ms=0.37",), 0.0005, 5000.0),  # a delay: windows before the first row on the first pull
    (("daq_delay:delay_ms=2.1", "sensor_gain:fraction=0.05,channel=2"), 0.0, 41667.0),  # many windows per row
    (("daq_delay:delay_ms=1.3", "aero_quadratic:drag_n_s2=0.01"), 0.0005, 3000.0),  # the general wrench path
    ((), 0.0, 900.0),  # a window over 4..6 rows
    (("daq_delay:delay_ms=0.37", "sensor_drift:volts_per_s=0.01"), 0.0005, 97.0),  # over ~41 rows: a state of 44
]


@needs_jit
@pytest.mark.parametrize("effects,noise_v,rate_hz", CASES)
def test_compiled_averaged_pull_equals_the_numpy_path_over_a_whole_run(effects, noise_v, rate_hz):
    new = _run(effects, noise_v, rate_hz, jit=True)
    ref = _run(effects, noise_v, rate_hz, jit=False)
    n_samples, allv = assert_runs_agree(new, ref)
    assert n_samples > min(2000, 60 * rate_hz)
    assert np.ptp(allv[1]) > 0.01  # really dynamic


# ---------------------------------------------------------------------------------------------- the kernel
def _mean(u, n0, period, j0, n, dts, delay, const, state, noise=None, pos=0):
    noise = np.zeros((6, 0)) if noise is None else noise
    return daq_kernel.mean_samples(np.ascontiguousarray(u), n0, period, j0, n, dts, delay, const, noise, pos, state)


@needs_jit
def test_mean_samples_by_hand():
    """Rows at 0, 250, 500 us with loads 0, 10, 30 (channel c: times c + 1), windows of 200 us centred every
    200 us from -200 us (a delay of 200 us): [-300, -100] and [-100, 100] reach before row 0 (its value there),
    [100, 300] spans row 1, [300, 500] ends on the last row; means by hand, plus the constant."""
    u = np.outer([0.0, 10.0, 30.0], np.arange(1.0, 7.0))
    const = np.full(6, 0.5)
    state = daq_kernel.new_state(daq_kernel.state_rows(200_000.0, 250_000.0))
    out = _mean(u, 0, 250_000.0, 0, 4, 200_000.0, 200_000.0, const, state)
    # [100, 300] us: 100..250 from 4 to 10 (mean 7, 150 us), 250..300 from 10 to 14 (mean 12, 50 us) -> 8.25;
    # [300, 500]: from 14 to 30, linear -> 22; [-100, 100]: 0 then 0..4 -> 100 us at 2 / 200 -> 1
    base = np.array([0.0, 1.0, 8.25, 22.0])
    assert np.allclose(out, np.outer(np.arange(1.0, 7.0), base) + 0.5, rtol=0, atol=1e-12)
    # kept: from the row at or before the next window's start (500 us): the last row
    cap = (state.size - 1) // 7
    assert state[0] == 1.0 and state[1] == 500_000.0 and np.array_equal(state[1 + cap:1 + cap + 6], u[2])
    # a row at 750 us (40): the next window [500, 700] from 30 to 38 -> 34; then [700, 900] waits for a later row
    out = _mean(40.0 * np.arange(1.0, 7.0)[None, :], 3, 250_000.0, 4, 1, 200_000.0, 200_000.0, const, state)
    assert np.allclose(out[:, 0], 34.0 * np.arange(1.0, 7.0) + 0.5, rtol=0, atol=1e-12)
    assert state[0] == 2.0 and np.array_equal(state[1:3], [500_000.0, 750_000.0])


@needs_jit
@settings(max_examples=80, deadline=None)
@given(st.integers(2, 120), st.integers(0, 2**31), st.integers(0, 3_000_000),
       st.sampled_from([23_999.0, 80_000.0, 200_000.0, 250_000.0, 333_333.3, 1_000_000.0, 2_600_000.0]))
def test_mean_samples_split_over_pulls_equals_window_means(m, seed, delay_ns, dts):
    """Rows given in ragged pieces (the samples each piece covers: windows ending on or before its last row)
    give the same samples as all rows at once, and both equal ``window_means`` on the rows (+ the constant),
    at sample periods from a tenth of a row period to ten: the state carries the rows a window reaches back to.
    (A delay in whole ns, as the rig's.)"""
    delay = float(delay_ns)
    rng = np.random.default_rng(seed)
    period = 250_000.0
    u = rng.normal(size=(m, 6))
    const = rng.normal(size=6)
    rows_cap = daq_kernel.state_rows(dts, period)

    def n_cover(last_row):  # samples whose window ends on or before the last row (as the DAQ counts them)
        return int(np.floor((last_row * period + delay - 0.5 * dts) / dts + 1e-9)) + 1

    n_all = max(0, n_cover(m - 1))
    whole = _mean(u, 0, period, 0, n_all, dts, delay, const, daq_kernel.new_state(rows_cap))
    state, parts = daq_kernel.new_state(rows_cap), []
    for r0, r1, j0, j_end in ragged_pieces(rng, m, n_cover):
        parts.append(_mean(u[r0:r1], r0, period, j0, j_end - j0, dts, delay, const, state))
        assert 1 <= state[0] <= rows_cap
    split = np.concatenate(parts, axis=1)
    assert split.shape == whole.shape == (6, n_all)
    if not n_all:
        return
    s = np.arange(n_all) * dts - delay
    tw = np.arange(m + 1) * period  # the numpy path's rows: a pad row (a copy of the last) one step later
    UT = np.concatenate((u.T, u.T[:, -1:]), axis=1)
    ref = window_means(tw, UT, s, dts) + const[:, None]
    scale = 1.0 + np.max(np.abs(ref))
    assert np.max(np.abs(whole - ref)) <= 1e-12 * scale
    assert np.max(np.abs(split - ref)) <= 1e-12 * scale


@needs_jit
def test_mean_samples_adds_the_noise_columns_from_the_position():
    u = np.zeros((4, 6))
    noise = np.arange(60.0).reshape(6, 10)
    state = daq_kernel.new_state(daq_kernel.state_rows(100_000.0, 250_000.0))
    out = _mean(u, 0, 250_000.0, 1, 3, 100_000.0, 0.0, np.zeros(6), state, noise=noise, pos=4)
    assert np.array_equal(out, noise[:, 4:7])


@needs_jit
def test_mean_samples_refuses_a_state_too_small_for_the_window():
    """A window of 10 row periods needs 11 rows kept; a one-row state is refused, not silently wrong."""
    u = np.ones((30, 6))
    with pytest.raises(ValueError, match="too few rows"):
        _mean(u, 0, 250_000.0, 0, 1, 2_500_000.0, 0.0, np.zeros(6), daq_kernel.new_state(1))
