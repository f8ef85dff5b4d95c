"""TM → host clock mapping and the phase measurement / lock controller (pure parts of the runner)."""

import numpy as np
import pytest

from rig.runner.clockmap import TM_WRAP, ClockMap, TmUnwrapper
from rig.runner.phase import AxisSample, PhaseLock, measured_phase_deg, wrap_deg


def test_unwrap_across_the_32_bit_wrap():
    u = TmUnwrapper()
    seq = [TM_WRAP - 300, TM_WRAP - 100, 50, 400]
    assert [u(x) for x in seq] == [TM_WRAP - 300, TM_WRAP - 100, TM_WRAP + 50, TM_WRAP + 400]


def _feed(cm, skew_ppm, offset_us, rng, n=2000):
    host = np.arange(n) * 5_000_000 + 10**9  # 200 Hz for 10 s
    tm = (host * (1 + skew_ppm * 1e-6) / 1000.0 + offset_us).astype(np.int64)
    jitter = rng.exponential(100_000, size=host.size)  # the host learns of each sample up to ~0.5 ms late
    for t, h, j in zip(tm, host, jitter):
        cm.add(int(t % TM_WRAP), int(h + j))
    return host, tm


@pytest.mark.parametrize("skew_ppm", [-40.0, 0.0, 20.0])
def test_fit_recovers_skew_under_jitter(skew_ppm):
    cm = ClockMap()  # default window: 2000 pairs = 10 s at 200 Hz
    _feed(cm, skew_ppm, 123, np.random.default_rng(1))
    # host time runs 1/(1 + skew) as fast as TM
    assert cm.fit.skew_ppm == pytest.approx(-skew_ppm, abs=1.5)


def test_two_drives_map_the_same_instant_to_the_same_host_time():
    """What the phase needs: two drives' TM values of one true instant land within 10 µs of each other
    (the latency's common offset cancels), whatever their crystals' skew and offset."""
    rng = np.random.default_rng(7)
    a, b = ClockMap(), ClockMap()
    host, tm_a = _feed(a, 0.0, 5_000, rng)
    _, tm_b = _feed(b, 20.0, 4_290_000_000, rng)  # the TM of b wraps during the run
    t_true = host[-1]
    ta = a.to_host_ns(t_true * (1 + 0.0) / 1000.0 + 5_000)
    # b's unwrapped TM at t_true: its counter wrapped once
    tm_b_unwrapped = t_true * (1 + 20e-6) / 1000.0 + 4_290_000_000
    tb = b.to_host_ns(tm_b_unwrapped)
    assert abs(ta - tb) < 10_000


def test_clockmap_needs_pairs():
    with pytest.raises(RuntimeError, match="no fit yet"):
        ClockMap().to_host_ns(0)
    with pytest.raises(ValueError, match="window"):
        ClockMap(window=2)


def test_wrap_deg():
    assert wrap_deg(190.0) == -170.0
    assert wrap_deg(-180.0) == 180.0
    assert wrap_deg(7.0) == 7.0


def test_measured_phase_carries_the_second_axis_to_the_first_instant():
    cpr = 36000
    v = 252000.0  # 7 Hz
    # crank 2 lags by 7° = 700 counts; its sample is 1 ms later than crank 1's
    a = AxisSample(t_ns=1_000_000_000, px_counts=100_000, vx_counts_s=v)
    b = AxisSample(t_ns=1_001_000_000, px_counts=int(100_000 - 700 + v * 0.001), vx_counts_s=v)
    assert measured_phase_deg(a, b, cpr) == pytest.approx(7.0, abs=0.01)


def test_phase_lock_slows_crank2_when_phase_is_short_and_is_clamped():
    lock = PhaseLock(36000)
    trim = lock.trim_counts_s(error_deg=1.0, t_ns=0, jog_counts_s=144000)
    assert trim < 0 and trim == pytest.approx(-100 / lock.g.tau_s)
    big = lock.trim_counts_s(error_deg=100.0, t_ns=1e7, jog_counts_s=144000)
    assert big == pytest.approx(-(144000 * 0.05 + 50))


def test_phase_lock_closed_loop_on_a_toy_plant_settles_a_step_within_half_a_second():
    # crank 2 follows its jog speed exactly; skew gives it a 20 ppm speed error; measurement every 5 ms
    cpr, v, dt = 36000, 252000.0, 0.005
    lock = PhaseLock(cpr)
    phase = 7.0
    target = 7.0
    errs = []
    for k in range(400):
        if k == 100:
            target = 9.5  # online 2.5° step
        err = target - phase
        trim = lock.trim_counts_s(err, k * dt * 1e9, v)
        v2 = (v + trim) * (1 + 20e-6)
        phase += (v - v2) * dt * 360.0 / cpr
        errs.append(target - phase)
    errs = np.array(errs)
    after = np.abs(errs[100 + int(0.5 / dt):])
    assert after.max() < 0.05
    assert np.abs(errs[50:100]).max() < 0.05  # skew alone is held
