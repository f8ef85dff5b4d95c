"""rig analyze on synthetic recordings with known aero loads (tests/analysis/synth.py)."""

from __future__ import annotations


import numpy as np
import pytest

from drivers.fsm.processing import harmonic_fit
from rig.analysis.loads import AnalysisOptions, analyze_run, cycle_stats
from rig.analysis.run_data import load_run
from rig.model import RigModel, transport_wrench, wing_centre_m, wing_kinematics
from tests.analysis.analyze_synth import write_run

AERO_MEAN = np.array([0.05, 0.30, 0.0, 0.0, 0.0, 0.02])   # thrust, lift, pitching moment (N, N, N·m)
AERO_H1 = np.array([0.20, 0.50, 0.0, 0.0, 0.0, 0.03])


def known_aero(thc, t):
    return AERO_MEAN[:, None] + AERO_H1[:, None] * np.sin(thc + 0.3)[None, :]


@pytest.fixture(scope="module")
def model():
    return RigModel()


@pytest.fixture(scope="module")
def aero_run(tmp_path_factory, model):
    p = tmp_path_factory.mktemp("an") / "aero.mcap"
    truth = write_run(p, [(3.0, 0.0, 6.0), (3.0, 7.5, 6.0)], aero=known_aero, noise=0.05, model=model)
    return p, truth, analyze_run(p, model=model)


def test_known_aero_mean_is_recovered_within_its_interval(aero_run, tmp_path, model):
    _, _, res = aero_run
    assert len(res.steps) == 2
    results = [res]
    for seed in (2, 3):
        p = tmp_path / f"aero{seed}.mcap"
        write_run(p, [(3.0, 0.0, 6.0), (3.0, 7.5, 6.0)], aero=known_aero, noise=0.05, model=model, seed=seed)
        results.append(analyze_run(p, model=model))
    err, ci = [], []
    for r in results:
        for s in r.steps:
            assert s.n_cycles >= 15
            assert np.all(np.isfinite(s.aero.ci95)) and np.all(s.aero.ci95 > 0)
            err.append(np.abs(s.aero.mean - AERO_MEAN))
            ci.append(s.aero.ci95)
    err, ci = np.array(err), np.array(ci)
    # 36 nominal 95 % intervals: nearly all cover the truth, none is off by more than twice its width
    assert np.mean(err <= ci) >= 0.85, (err, ci)
    assert np.all(err <= 2 * ci), (err, ci)
    assert np.all(ci[:, :3] < 0.003)  # 0.05 N white noise over ~16 revolutions of ~660 samples


def test_noise_free_recording_gives_the_aero_mean_without_bias(tmp_path, model):
    p = tmp_path / "clean.mcap"
    write_run(p, [(3.0, 0.0, 6.0), (3.0, 7.5, 6.0)], aero=known_aero, noise=0.0, model=model)
    for s in analyze_run(p, model=model).steps:
        assert np.max(np.abs(s.aero.mean - AERO_MEAN)) < 1e-4


def test_cycle_averaged_aero_waveform_matches_the_injected_first_harmonic(aero_run):
    _, _, res = aero_run
    s = res.steps[0]
    expect = AERO_MEAN[:, None] + AERO_H1[:, None] * np.sin(s.phase_bins_rad + 0.3)[None, :]
    # crank-locked to crank 1 measured from rest, which is the carrier angle in the synthetic run
    ax = [0, 1, 5]
    assert np.all(np.abs(s.aero.cycle[ax] - expect[ax]) <= 2 * s.aero.cycle_ci[ax] + 1e-4)
    fit = harmonic_fit(s.aero.cycle[ax], s.phase_bins_rad, n_harmonics=2)
    assert fit.amplitude[:, 0] == pytest.approx(AERO_H1[ax], rel=0.03)
    assert fit.phase_rad[:, 0] == pytest.approx(np.full(3, 0.3), abs=0.03)


def test_body_centre_transform_is_eq62_by_hand(aero_run):
    _, _, res = aero_run
    for s in res.steps:
        a, b = s.aero.mean, s.aero_body.mean
        # M_b = M_o - r x F with r = (0, 0, 0.13): Mx_b = Mx + 0.13 Fy, My_b = My - 0.13 Fx
        assert b[:3] == pytest.approx(a[:3], abs=1e-12)
        assert b[3] == pytest.approx(a[3] + 0.13 * a[1], abs=1e-9)
        assert b[4] == pytest.approx(a[4] - 0.13 * a[0], abs=1e-9)
        assert b[5] == pytest.approx(a[5], abs=1e-9)


def test_wing_centre_transform_matches_the_model_on_the_true_motion(aero_run, model):
    _, truth, res = aero_run
    s = res.steps[1]
    t_ns = truth["t0_ns"] + np.round(truth["t_fsm"] * 1e9).astype(np.int64)
    sel = (t_ns >= s.step.t0_ns) & (t_ns <= s.step.t1_ns)
    phi = truth["phi"][sel]
    flap = wing_kinematics(phi, model.geometry).flap_rad
    w = transport_wrench(truth["aero"][:, sel].T, wing_centre_m(flap)).T
    ref, _ = cycle_stats(w, phi[:, 0] - model.rest_phi, 72, 0.95)
    assert np.allclose(s.aero_wing.mean, ref.mean, atol=3e-3)
    # the wing centre moves: its moments differ from the origin's by r x F, several mN·m here
    assert abs(s.aero_wing.mean[3] - s.aero.mean[3]) > 0.01


def test_zero_aero_gives_zero_with_speed_ripple(tmp_path, model):
    # a strong speed ripple makes the inertial wrench depend on the crank acceleration, so this checks the
    # zero-phase differentiation of the measured PX too
    p = tmp_path / "zero.mcap"
    write_run(p, [(2.0, 5.0, 8.0)], aero=None, noise=0.02, ripple_rad=0.05, model=model)
    res = analyze_run(p, model=model)
    s = res.steps[0]
    span = np.ptp(s.sim.cycle, axis=-1)
    assert np.all(np.abs(s.aero.mean[:3]) < 0.01)
    assert np.all(np.abs(s.aero.mean[3:]) < 0.002)
    # the cycle-averaged aero stays within a few % of the inertial/gravity wrench's swing
    big = span > 0.05
    assert np.all(np.max(np.abs(s.aero.cycle[big]), axis=-1) < 0.03 * span[big])
    # model currents from the measured motion agree with the (synthetic) drive currents
    for c in s.currents_a:
        assert c["model_rms"] == pytest.approx(c["rms"], rel=0.02)


def test_untared_recording_is_flagged_and_sim_keeps_the_weight(tmp_path, model):
    p = tmp_path / "untared.mcap"
    write_run(p, [(2.0, 0.0, 5.0)], tared=False, noise=0.01, model=model)
    res = analyze_run(p, model=model)
    assert not res.tare_applied
    assert any("no tare" in w for w in res.warnings)
    s = res.steps[0]
    # the mean vertical force is the weight of the moving parts: m g (0.07 + 0.0183 kg), wing_up: -z
    assert s.sim.mean[2] == pytest.approx(-(0.07 + 0.0183) * model.params.gravity_m_s2, rel=0.05)
    assert abs(s.aero.mean[2]) < 0.01


def test_step_split_follows_step_topic(tmp_path, model):
    p = tmp_path / "split.mcap"
    steps = [(1.0, 0.0, 5.0), (1.0, 5.0, 5.0), (2.0, 5.0, 6.0)]
    write_run(p, steps, noise=0.01, model=model, lead_s=0.75)
    run = load_run(p, skip_s=0.5)
    t0 = 1_000_000_000 + 0.75e9
    assert [s.index for s in run.steps] == [0, 1, 2]
    assert [(s.f_hz, s.phs_deg) for s in run.steps] == [(f, ph) for f, ph, _ in steps]
    starts = [t0, t0 + 5e9, t0 + 10e9]
    # step 0: no phase move (phs 0 from the start) -> from its start; step 1: 0.5 s after the online phase
    # step; step 2: the frequency changed -> from "settled" (1 s after its start in the synthetic run)
    assert run.steps[0].t0_ns == pytest.approx(starts[0], abs=1e3)
    assert run.steps[1].t0_ns == pytest.approx(starts[1] + 0.5e9, abs=5e6)
    assert run.steps[2].t0_ns == pytest.approx(starts[2] + 1.0e9, abs=1e3)
    assert run.steps[2].t1_ns == pytest.approx(starts[2] + 6e9, abs=1e3)
    res = analyze_run(p, model=model)
    assert [s.step.index for s in res.steps] == [0, 1, 2]
    # complete revolutions by hand: crank angle/2π = f·t (t from the recording start); step 0 spans 0.75..5.75
    # -> revolutions 1..4; step 1 6.25..10.75 -> 7..9; step 2 (2 Hz from 10.75 s) 12.75..22.75 -> 13..21
    assert [s.n_cycles for s in res.steps] == [4, 3, 9]
    for s in res.steps:
        assert s.f_measured_hz == pytest.approx(s.step.f_hz, rel=0.01)


def test_options_are_checked():
    from rig.analysis.loads import AnalysisError

    for bad in (dict(skip_s=-1), dict(n_bins=3), dict(confidence=1.0), dict(tare="maybe")):
        with pytest.raises(AnalysisError):
            AnalysisOptions(**bad).check()
