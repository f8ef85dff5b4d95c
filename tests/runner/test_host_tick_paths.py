"""The host side's cheaper per-tick paths give the results of the plain computations they replace: the sample-phase search with its pieces computed once, the clock-map refit without all-true masks,
and a short in-process run whose recorded telemetry is exactly what the drives answered, tick by tick, and whose
force data (range-checked every tick, recorded in batches) is every sample the DAQ delivered, once, in order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.runner.clockmap import ClockMap, _line_fit, _median
from rig.runner.sampling import PieceCache, SamplePhase, chunk_rss

PERIOD_US = 250.0
GRID = np.arange(0.0, PERIOD_US, 2.5)


def _window_stream(seed: int, n: int = 1200):
    rng = np.random.default_rng(seed)
    tm = 1e6 + np.cumsum(rng.uniform(7000.0, 8000.0, n))
    px = np.floor(np.cumsum(rng.uniform(300.0, 2500.0, n))).astype(np.float64)
    return tm, px


@pytest.mark.parametrize("shift", [16, 100, 7])
def test_piece_cache_equals_chunk_rss_exactly(shift):
    """The cached pieces sum to the very numbers chunk_rss computes (bit for bit), whether the window moves on by
    whole pieces (reused) or not (computed afresh), and for a grid that changes between calls."""
    tm, px = _window_stream(shift)
    cache = PieceCache()
    for end in range(64, len(tm), shift):
        lo = max(0, end - 400)
        n = ((end - lo) // 16) * 16
        t, p = tm[end - n:end], px[end - n:end]
        grid = GRID if (end // shift) % 5 else np.mod(37.0 + np.linspace(-2.5, 2.5, 21), PERIOD_US)
        got = cache.chunk_rss(t, p, grid, PERIOD_US, 16)
        assert np.array_equal(got, chunk_rss(t, p, grid, PERIOD_US, 16))


class _PlainRss:
    """SamplePhase's scatter source without the cache: the plain chunk_rss every time."""

    @staticmethod
    def chunk_rss(tm, px, grid, period_us, chunk):
        return chunk_rss(tm, px, grid, period_us, chunk)


def test_sample_phase_with_cache_finds_what_the_plain_fit_finds():
    rng = np.random.default_rng(5)
    sp, plain = SamplePhase(PERIOD_US), SamplePhase(PERIOD_US)
    plain._coarse = plain._fine = _PlainRss()
    tq = 1e6 + np.cumsum(8300.0 + rng.uniform(-800, 800, 900))
    ts = tq - np.mod(tq - 91.3, PERIOD_US)
    px = np.floor(252000.0 * (ts - tq[0]) * 1e-6).astype(int)
    fits = 0
    for t, p in zip(tq, px):
        before = sp._since
        sp.add(float(t), int(p), 252000.0)
        plain.add(float(t), int(p), 252000.0)
        assert sp.contrast == plain.contrast and sp.phase_us == plain.phase_us
        fits += sp._since == 0 and before > 0
    assert fits > 20 and sp.phase_us is not None


def _plain_refit(tm: np.ndarray, host: np.ndarray, last_tm: float, last_host: float):
    """ClockMap._refit as it was (masks all the way), returning (offset_ns, ns_per_us, residual_ns, n)."""
    ref, h0 = float(last_tm), float(last_host)
    x, y = tm - ref, host - h0
    keep = np.ones(len(x), dtype=bool)
    for _ in range(2):
        b, a = _line_fit(x[keep], y[keep])
        r = y - (a + b * x)
        mad = _median(np.abs(r[keep] - _median(r[keep]))) * 1.4826
        new_keep = np.abs(r) <= 3.0 * max(mad, 1.0)
        if new_keep.sum() < max(2, len(x) // 2) or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    r = y[keep] - (a + b * x[keep])
    return h0 + a, b, float(np.sqrt(np.mean(r**2))), int(keep.sum())


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(8, 300), outliers=st.integers(0, 6),
       jitter_ns=st.sampled_from([0.0, 0.4, 30_000.0]))
def test_clock_map_refit_equals_the_masked_fit(seed, n, outliers, jitter_ns):
    """With and without outliers (the second pass), and with jitter below one ns (every pair kept, the first
    pass's all-true case): the same fit, bit for bit."""
    rng = np.random.default_rng(seed)
    m = ClockMap(window=max(4, n), refit_every=10**9)
    host = np.cumsum(rng.uniform(6e6, 8e6, n)).astype(np.int64) + 10**9
    tm = np.round(host / 1000.0 * (1 + 25e-6) + rng.normal(0, jitter_ns / 1000.0 + 1e-12, n)).astype(np.int64)
    for k in rng.choice(n, size=min(outliers, n // 4), replace=False):
        host[k] += 5_000_000
    for a, b in zip(tm, host):
        m.add(int(a), int(b))
    m._refit()
    want = _plain_refit(m._tm_buf[:m._n], m._host_buf[:m._n], m._last_tm, m._last_host)
    f = m.fit
    assert (f.offset_ns, f.ns_per_us, f.residual_ns, f.n) == want


def test_short_run_records_exactly_what_the_drives_answered(tmp_path: Path, monkeypatch):
    """Every loop tick's drive-state message holds the values of that tick's replies (TM, PX, VX, IQ, the
    write/done times); the tick topics have one message per tick, in time order; the force data runs without a
    gap to the end of the run."""
    import rig.runner.runner as runner_mod
    from rig.recorder import read_topics
    from tests.runner.test_runner_sim import make

    seen: list[list] = [[], []]
    real = runner_mod.transact_concurrently

    def spy(jobs, **kw):
        res = real(jobs, **kw)
        if len(res) == 2:
            for i, r in enumerate(res):
                if not isinstance(r, Exception) and "TM" in r.values:
                    seen[i].append((r["TM"], r["PX"], r["VX"], r["IQ"], r.t_write_ns, r.t_done_ns))
        return res

    monkeypatch.setattr(runner_mod, "transact_concurrently", spy)
    delivered = []
    real_poll = runner_mod.FsmPump.poll

    def poll_spy(self):
        blocks = real_poll(self)
        delivered.extend(blocks)
        return blocks

    monkeypatch.setattr(runner_mod.FsmPump, "poll", poll_spy)
    camp = {"name": "t", "steps": [{"f_hz": 2, "phs_deg": 0, "dwell_s": 0.6}, {"f_hz": 2, "phs_deg": 5, "dwell_s": 0.6}],
            "ramp_hz_per_s": 8, "settle_s": 0.2}
    runner, session = make(tmp_path, camp)
    result = runner.run()
    session.close()
    assert result.exit_reason == "finished"
    topics = read_topics(result.run_file)
    n = runner.n_ticks
    assert n > 100
    for i in range(2):
        st_ = topics[f"/drive{i + 1}/state"]
        assert len(st_["t_ns"]) == n == len(seen[i])
        rec = list(zip(st_["tm_us"].tolist(), st_["px_counts"].tolist(), st_["vx_counts_s"].tolist(),
                       st_["iq_a"].tolist(), st_["t_write_ns"].tolist(), st_["t_done_ns"].tolist()))
        assert rec == [(int(a), int(b), float(c), float(d), e, f) for a, b, c, d, e, f in seen[i]]
        assert np.all(np.diff(st_["t_ns"]) > 0) and np.all(np.diff(st_["t_host_ns"]) > 0)
    for t in ("/phase", "/phase/raw"):
        assert len(topics[t]["t_ns"]) == n and np.all(np.diff(topics[t]["t_ns"]) > 0)
    assert np.array_equal(topics["/phase"]["t_ns"], topics["/drive1/state"]["t_ns"])  # one per tick, its time
    w = topics["/fsm/wrench"]
    dt = np.diff(w["t_ns"])
    assert np.all(dt > 0) and dt.max() < 1.5 * np.median(dt)  # no gap (5 kS/s: 200 us apart)
    assert w["t_ns"][-1] >= topics["/drive1/state"]["t_ns"][-1]  # recorded to the end, the ramp-down included
    # the loop's blocks (the start-up check's block is recorded by nobody: it precedes the recorder)
    t_all = np.concatenate([b.times_ns() for b in delivered])
    fx_all = np.concatenate([b.wrench[0] for b in delivered])
    v3_all = np.concatenate([b.volts[3] for b in delivered])
    assert np.array_equal(w["t_ns"].astype(np.int64), t_all)
    from rig.recorder.schemas import PROTO_TOPICS

    assert np.array_equal(w["fx"], fx_all.astype(np.float32))  # recorded as protobuf float
    v3 = PROTO_TOPICS["/fsm/volts"].field_names[3]
    assert np.array_equal(topics["/fsm/volts"][v3], v3_all.astype(np.float32))
