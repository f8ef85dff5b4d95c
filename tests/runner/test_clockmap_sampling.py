"""When a drive sampled the PX it reports (rig/runner/sampling.py): the sample phase found from synthetic
telemetry, during a frequency ramp too; the piecewise-quadratic scatter against numpy's polyfit."""

from __future__ import annotations

import numpy as np
import pytest

from rig.runner.sampling import SamplePhase, chunk_rss

PERIOD_US = 250.0


def _telemetry(phase_us, v0, acc, n=300, seed=0, tick_us=8300.0):
    """Queries at irregular ticks; each reports floor(position) at the drive's latest loop sample
    (TM ≡ phase mod 250 µs); position = v0·t + acc·t²/2 counts (t in s)."""
    rng = np.random.default_rng(seed)
    tq = 1e6 + np.cumsum(tick_us + rng.uniform(-800, 800, n))  # TM of each query, µs
    ts = tq - np.mod(tq - phase_us, PERIOD_US)  # the sample it reports
    t = (ts - tq[0]) * 1e-6
    px = np.floor(v0 * t + 0.5 * acc * t * t).astype(int)
    v = v0 + acc * (tq - tq[0]) * 1e-6
    return tq, px, v


def _found(phase_us, v0, acc, **kw):
    sp = SamplePhase(PERIOD_US)
    for tq, px, v in zip(*_telemetry(phase_us, v0, acc, **kw)):
        sp.add(float(tq), int(px), float(v))
    return sp


def _circ_err(a, b):
    d = (a - b) % PERIOD_US
    return min(d, PERIOD_US - d)


@pytest.mark.parametrize("phase_us", [3.0, 91.3, 137.7, 248.9])
def test_finds_the_sample_phase_at_constant_speed(phase_us):
    sp = _found(phase_us, 252000.0, 0.0)  # 7 Hz
    assert sp.phase_us is not None and _circ_err(sp.phase_us, phase_us) < 1.3


def test_finds_it_during_the_frequency_ramp():
    """8 Hz/s = 288000 counts/s² from 1 Hz: over a 16-sample piece (0.13 s) the parabola's bow is ~600 counts,
    ten times the one-period effect (63 counts at 7 Hz) that tells the phase."""
    sp = _found(137.7, 36000.0, 288000.0, n=100)
    assert sp.phase_us is not None and _circ_err(sp.phase_us, 137.7) < 1.3


def _paced_telemetry(phase_us, v0, n, seed):
    """Queries from a host that ticks at a steady 120 Hz on its own clock (20 ppm off the drive's), a longer tick
    now and then (status reads): the queries' residues fall in a few slowly drifting bands, leaving gaps of tens
    of µs around the sample phase in any one window. The drive's TM counts whole µs."""
    rng = np.random.default_rng(seed)
    dt = np.full(n, 1e6 / 120.0)
    u = rng.uniform(size=n)
    dt[u < 0.05] += 374.0
    dt[u < 0.01] += 530.0
    tq = 1e6 + np.floor(np.cumsum(dt) * (1 + 20e-6)) + 0.17  # TM of each query, µs
    ts = tq - np.mod(tq - phase_us, PERIOD_US)
    px = np.floor(v0 * (ts - tq[0]) * 1e-6).astype(int)
    return tq, px


@pytest.mark.parametrize("seed", range(6))
def test_a_steadily_paced_host_still_pins_the_phase_within_a_microsecond(seed):
    """A window's best phases form a plateau as wide as the gap between the residues around the true phase (any
    common time shift fits a quadratic piece equally well). The estimate is the middle of what every full window
    so far allows: within a µs once the bands have moved past it (1000 queries, 8 s at 120 Hz)."""
    phi = float(np.random.default_rng(100 + seed).uniform(0.0, PERIOD_US))
    sp = SamplePhase(PERIOD_US)
    errs = []
    for i, (tq, px) in enumerate(zip(*_paced_telemetry(phi, 144000.0, 3000, seed))):  # 4 Hz
        sp.add(float(tq), int(px), 144000.0)
        if i >= 1000:
            errs.append(_circ_err(sp.phase_us, phi))
    assert max(errs) < 1.0


def test_no_phase_from_a_crank_too_slow_to_tell():
    sp = _found(100.0, 4000.0, 0.0)  # 1 count per loop period: below min_counts_per_period
    assert sp.phase_us is None
    assert sp.sample_tm(1_000_100.0) == pytest.approx(1_000_100.0 - 125.0)  # the mid-period guess


def test_chunk_rss_is_the_residual_of_numpy_quadratic_fits():
    tq, px, _ = _telemetry(60.0, 200000.0, 100000.0, n=64, seed=2)
    grid = np.array([10.0, 60.0, 200.0])
    got = chunk_rss(tq, px.astype(float), grid, PERIOD_US, 16)
    for g, r in zip(grid, got):
        s = tq - np.mod(tq - g, PERIOD_US)
        want = 0.0
        for k in range(0, 64, 16):
            x, y = s[k:k + 16] - s[k], px[k:k + 16].astype(float)
            c = np.polyfit(x, y, 2)
            want += float(((y - np.polyval(c, x)) ** 2).sum())
        assert r == pytest.approx(want, rel=1e-6, abs=1e-6)
    assert np.argmin(got) == 1  # the true phase scatters least


def test_a_new_sample_phase_replaces_the_remembered_one():
    """A drive whose loop phase moves (reset, TM written) gives windows that no longer meet the remembered
    interval: the newest window wins, and the estimate follows within a window's refits."""
    sp = SamplePhase(PERIOD_US)
    tq, px = _paced_telemetry(91.3, 144000.0, 3000, 7)
    tq2, px2 = _paced_telemetry(180.0, 144000.0, 3000, 8)
    for t, p in zip(tq[:1500], px[:1500]):
        sp.add(float(t), int(p), 144000.0)
    assert _circ_err(sp.phase_us, 91.3) < 1.0
    shift = tq[1499] + 1e6 / 120.0 - tq2[1500]  # the second stream goes on where the first stops
    for t, p in zip(tq2[1500:] + shift, px2[1500:] - px2[1500] + px[1499]):
        sp.add(float(t), int(p), 144000.0)
    assert _circ_err(sp.phase_us, (180.0 + shift) % PERIOD_US) < 1.0
