"""FsmReader: conversion, over-range detection and callback; tare measurement, subtraction and files."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.fsm.array_source import ArrayDaqSource
from drivers.fsm.calibration import default_calibration
from drivers.fsm.reader import FsmReader, over_range_mask, volts_over_range_mask
from drivers.fsm.tare import Tare, TareError, TareMismatch, load_tare, measure_tare, save_tare

RATE = 1000.0


def volts_for(wrench: np.ndarray) -> np.ndarray:
    return default_calibration().wrench_to_volts(wrench)


def test_conversion_matches_calibration_and_iterates_to_the_end():
    cal = default_calibration()
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (6, 2500)) * np.array([10, 10, 10, 1, 1, 1])[:, None]  # inside ±50 N, ±8 N·m
    reader = FsmReader(ArrayDaqSource(volts_for(w), RATE), cal, block_size=1000)
    blocks = list(reader)
    assert [b.n for b in blocks] == [1000, 1000, 500]
    assert [b.first_index for b in blocks] == [0, 1000, 2000]
    np.testing.assert_allclose(np.concatenate([b.wrench for b in blocks], 1), w, atol=1e-9)
    assert not any(b.any_over_range for b in blocks)
    assert reader.samples_read == 2500


def test_over_range_mask_per_sample_and_channel():
    cal = default_calibration()
    w = np.zeros((6, 8))
    w[2, 3] = 50.5      # Fz just over ±50 N
    w[0, 4] = -50.0     # exactly at the limit: inside
    w[5, 6] = -8.2      # Mz over ±8 N·m
    m = over_range_mask(w, cal.ranges)
    assert m.shape == (6, 8)
    assert set(zip(*np.nonzero(m))) == {(2, 3), (5, 6)}
    v = np.zeros((6, 4))
    v[1, 2] = 10.0
    v[4, 0] = -10.3
    vm = volts_over_range_mask(v, cal.ranges)
    assert set(zip(*np.nonzero(vm))) == {(1, 2), (4, 0)}


def test_over_range_callback_summary():
    cal = default_calibration()
    w = np.zeros((6, 300))
    w[2, 120:125] = [51, 55, 60, 55, 51]  # Fz over range, peak 60 N at sample 122
    v = volts_for(w)
    v[1, 250] = 10.2                     # V2 saturated at sample 250 (Fz alone stays well below 10 V)
    calls = []
    reader = FsmReader(ArrayDaqSource(v, RATE, t0_ns=7_000_000_000), cal, block_size=100,
                       on_over_range=lambda b, s: calls.append((b, s)))
    blocks = list(reader)
    assert len(calls) == 2
    b, s = calls[0]
    assert b.first_index == 100
    (ch,) = s.channels
    assert (ch.kind, ch.channel, ch.n_samples, ch.first_index) == ("wrench", "fz", 5, 120)
    assert ch.peak == pytest.approx(60.0)
    assert ch.limit == 50.0
    assert ch.peak_t_ns == 7_000_000_000 + 122_000_000  # sample 122 at 1 kS/s
    kinds = {(c.kind, c.channel) for c in calls[1][1].channels}
    assert ("volts", "V2") in kinds
    assert blocks[1].over_range[2].sum() == 5


def test_over_range_is_judged_on_the_untared_load():
    # A 45 N setup weight tared away plus a 10 N swing: the sensor carries 55 N, which is over its range.
    cal = default_calibration()
    w = np.zeros((6, 200))
    w[2] = 45.0
    w[2, 150] = 55.0
    tare = Tare(mean=[0, 0, 45, 0, 0, 0], std=np.zeros(6), n_samples=100, t_ns=0, calibration_id=cal.calibration_id)
    reader = FsmReader(ArrayDaqSource(volts_for(w), RATE), cal, tare=tare, block_size=200)
    (b,) = list(reader)
    assert b.tared
    assert b.wrench[2, 150] == pytest.approx(10.0)
    assert np.flatnonzero(b.over_range[2]).tolist() == [150]


def test_tare_measure_subtract_and_noise_floor():
    cal = default_calibration()
    rng = np.random.default_rng(5)
    n = 5000
    weight = np.array([0.0, 0.0, -6.0, 0.02, 0.5, 0.0])  # setup weight 6 N, CG offset gives My
    noise = 0.01
    w = weight[:, None] + rng.normal(0, noise, (6, n))
    t = np.arange(n) / RATE
    w[1, 2000:] += 2.0 * np.sin(2 * np.pi * 3 * t[2000:])  # the experiment starts after 2 s
    reader = FsmReader(ArrayDaqSource(volts_for(w), RATE, t0_ns=42), cal, block_size=300)
    tare = measure_tare(reader, seconds=1.5)
    assert tare.n_samples == 1500 and tare.t_ns == 42 and tare.rate_hz == RATE
    # mean of 1500 samples: standard error 0.01/sqrt(1500) = 2.6e-4
    np.testing.assert_allclose(tare.mean, weight, atol=1.5e-3)
    np.testing.assert_allclose(tare.std, noise, rtol=0.1)
    assert tare.calibration_id == cal.calibration_id
    reader.set_tare(tare)
    rest = np.concatenate([b.wrench for b in reader], axis=1)
    # the reader continues at sample 1500 (5 blocks of 300 were read for the 1.5 s tare)
    expect = w[:, 1500:] - weight[:, None]
    np.testing.assert_allclose(rest, expect, atol=2e-3)


def test_tare_from_blocks_needs_enough_samples():
    cal = default_calibration()
    src = ArrayDaqSource(volts_for(np.zeros((6, 500))), RATE)
    with pytest.raises(TareError, match="needs 1000 samples"):
        measure_tare(FsmReader(src, cal, block_size=100), seconds=1.0)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_tare_file_round_trip_and_mismatch(tmp_path, suffix):
    cal = default_calibration()
    tare = Tare(mean=np.arange(6.0), std=np.full(6, 0.01), n_samples=1000, t_ns=123, calibration_id=cal.calibration_id,
                rate_hz=5000.0)
    p = tmp_path / f"tare{suffix}"
    save_tare(tare, p)
    back = load_tare(p)
    np.testing.assert_array_equal(back.mean, tare.mean)
    np.testing.assert_array_equal(back.std, tare.std)
    assert (back.n_samples, back.t_ns, back.calibration_id, back.rate_hz) == (1000, 123, cal.calibration_id, 5000.0)
    other = Tare(mean=np.zeros(6), std=np.zeros(6), n_samples=1, t_ns=0, calibration_id="other@0")
    with pytest.raises(TareMismatch, match="take a new tare"):
        FsmReader(ArrayDaqSource(np.zeros((6, 10)), RATE), cal, tare=other)


def test_tare_file_validation(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("format: robird-fsm-tare\nversion: 1\ncalibration_id: x\nt_ns: 0\nn_samples: 3\n"
                 "mean: {fx: 0, fy: 0, fz: 0, mx: 0, my: 0}\nstd: {fx: 0, fy: 0, fz: 0, mx: 0, my: 0, mz: 0}\n")
    with pytest.raises(TareError, match="field 'mean' must map each of fx, fy, fz, mx, my, mz"):
        load_tare(p)


def test_tare_from_recorded_daq_blocks_and_convert_blocks():
    from drivers.fsm.daq import DaqBlock
    from drivers.fsm.reader import convert_blocks

    cal = default_calibration()
    w = np.zeros((6, 400))
    w[2] = -3.0
    w[4, 200:] = 0.25
    v = volts_for(w)
    blocks = [DaqBlock(t0_ns=i * 100_000_000, rate_hz=RATE, volts=v[:, i * 100:(i + 1) * 100], first_index=i * 100)
              for i in range(4)]
    with pytest.raises(TareError, match="need a calibration"):
        measure_tare(blocks, 0.1)
    tare = measure_tare(blocks, 0.15, calibration=cal)  # the first 150 samples: Fz = -3 N only
    np.testing.assert_allclose(tare.mean, [0, 0, -3, 0, 0, 0], atol=1e-12)
    out = list(convert_blocks(blocks, cal, tare=tare))
    np.testing.assert_allclose(out[3].wrench[4], 0.25, atol=1e-12)
    np.testing.assert_allclose(out[0].wrench[2], 0.0, atol=1e-12)
