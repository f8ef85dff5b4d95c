"""Ragged runs of the simulated DAQ for the compiled-against-numpy pull tests: a rig with both drives jogging,
a source on it with the compiled pull on or off, a run of ragged reads, and the comparison of two runs; and the
ragged pieces of plant rows a kernel test hands to one pull after another."""

from __future__ import annotations

import random

import numpy as np

from rig.model import RigModel
from sim_backends.daq_sim import DaqSimConfig, SimDaqSource, realistic_offsets_v
from sim_backends.simrig import SimRigConfig, SimulatedRig

PROGRAM = b"mo=0;px=0;um=5;ac=10000000;dc=10000000;sf=50;mo=1;gs[2]=2;kp[2]=150;ki[2]=100;kp[3]=500;ff[1]=10;ff[2]=1;"


def jogging_rig(effects, noise_v, rate_hz, seed=7, **daq_kw):
    """(rig, its DaqSimConfig): the coupled plant, both drives jogging in opposite directions."""
    daq = DaqSimConfig(rate_hz=rate_hz, noise_v=noise_v, offsets_v=realistic_offsets_v(3), setup_mass_kg=0.4,
                       seed=seed, **daq_kw)
    rig = SimulatedRig.in_process(SimRigConfig(plant="coupled", model=RigModel(), daq=daq, effects=list(effects),
                                               seed=4))
    for i, d in enumerate(rig.runtime.drives):
        d.receive(PROGRAM + (b"jv=144000;bg;" if i == 0 else b"jv=-120000;bg;"), 0)
    return rig, daq


def source(rig, daq, jit):
    """A started source on ``rig`` with the compiled pull (``jit``) or the numpy path."""
    src = SimDaqSource(rig.runtime, rig.plant, daq, rig.effects)
    src._use_jit = jit
    src.start()
    assert (src._kernel is not None) == jit
    return src


def ragged_run(rig, daq, jit, *, n_reads, seed, p_count, p_available, steps):
    """Ragged reads from the first pull on: with probability ``p_count`` a count (``available()`` after 1, 29 or
    30 plant steps), up to ``p_available`` a non-blocking read after one of ``steps`` plant steps, else a
    blocking read; returns ``(now, what the call gave)`` per call. Closes the source and the rig."""
    src = source(rig, daq, jit)
    rng = random.Random(seed)
    rt = rig.runtime
    out = []
    for _ in range(n_reads):
        x = rng.random()
        if x < p_count:  # the runner's FSM pump: how much is ready (a count; the block follows later)
            rig.clock.sleep_until_ns(rt.t_ns + rng.choice((1, 29, 30)) * rt.period_ns)
            out.append((rig.clock.now_ns(), src.available()))
            continue
        if x < p_available:
            rig.clock.sleep_until_ns(rt.t_ns + rng.choice(steps) * rt.period_ns + rng.choice((0, 1, 77_777)))
            b = src.read_available(max_n=rng.choice((None, None, None, 1, 13)))
        else:
            b = src.read_block(rng.choice((1, 7, 250)))
        out.append((rig.clock.now_ns(), b))
    src.close()
    rig.close()
    return out


def ragged_pieces(rng, m: int, n_cover):
    """Rows ``0 .. m-1`` in pieces of 1..8 (drawn from ``rng``), each with the samples it covers:
    ``(first row, end row, first sample, end sample)``, ``n_cover(last row)`` the samples covered by the rows up to
    it (never fewer than the pieces before covered)."""
    j0, r0 = 0, 0
    while r0 < m:
        r1 = min(m, r0 + int(rng.integers(1, 9)))
        j_end = max(j0, n_cover(r1 - 1))
        yield r0, r1, j0, j_end
        j0, r0 = j_end, r1


def assert_runs_agree(new, ref) -> tuple[int, np.ndarray]:
    """Two runs' calls give the same counts and blocks (indices, counts, time stamps), volts to 1e-12 relative;
    returns the samples compared and the reference's volts (6, n)."""
    n_samples = 0
    for k, ((now_a, a), (now_b, b)) in enumerate(zip(new, ref)):
        assert now_a == now_b, f"read {k}: the simulations diverged"
        if isinstance(b, int):
            assert a == b, f"call {k}: available() differs"
            continue
        assert (a is None) == (b is None), f"read {k}: one path had samples, the other not"
        if a is None:
            continue
        assert (a.first_index, a.n, a.t0_ns, a.rate_hz) == (b.first_index, b.n, b.t0_ns, b.rate_hz), f"read {k}"
        assert a.volts.shape == (6, a.n) and a.volts.dtype == np.float64
        scale = 1.0 + np.max(np.abs(b.volts))
        assert np.max(np.abs(a.volts - b.volts)) <= 1e-12 * scale, f"read {k}"
        n_samples += a.n
    allv = np.concatenate([b.volts for _, b in ref if b is not None and not isinstance(b, int)], axis=1)
    return n_samples, allv
