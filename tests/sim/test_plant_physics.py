"""The coupled plant's physics against the model's closed form, computed independently.

* The plant's forward dynamics (its tables, ``PlantTables``: periodic cubic splines of the one-crank-angle
  functions) against ``RigModel.accelerations``, and its reaction wrench against ``RigModel.reaction_wrench``.
* The plant's step against a hand-written Heun on the closed-form ``RigModel.accelerations``: one step, and whole
  trajectories -- 5 s of the report's program at 4 Hz in closed loop, against a reference plant written here.
* The state history, periodic step hooks and the wall-clock DAQ prefetch: same rows, same samples.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.clock import RealClock, VirtualClock
from rig.model import RigModel, default_params
from sim_backends.coupled import CoupledPlant, PlantTables, StateHistory
from sim_backends.daq_sim import READ_EARLY_S, DaqSimConfig
from sim_backends.runtime import SimRuntime
from sim_backends.simrig import DAQ_PREFETCH_GUARD_S, SimRigConfig, SimulatedRig
from sim_backends.whistle.config import WhistleConfig

DT = 2.5e-4
PROGRAM = (b"mo=0;px=0;um=5;ac=10000000;dc=10000000;sf=50;mo=1;gs[2]=2;kp[2]=150;ki[2]=100;kp[3]=500;"
           b"ff[1]=10;ff[2]=1;jv=144000;bg;")

MODEL_UP = RigModel()
MODEL_DOWN = RigModel(default_params().with_changes({"mounting": "upside_down"}))
TAB_UP = PlantTables(MODEL_UP)
PLANT_UP = CoupledPlant(MODEL_UP)

angle = st.floats(-200.0, 200.0)  # unwrapped crank angles, many turns either way
rate = st.floats(-60.0, 60.0)
current = st.floats(-10.0, 10.0)


def _scale(model, phi1, phi2, w1, w2, i1, i2, q1, q2):
    """Size of the terms that make up the acceleration (so a near-cancellation does not divide by ~0)."""
    M = model.mass_matrix_diag(np.array([[phi1, phi2]]))[0]
    tau = abs(model.torque_per_amp) * max(abs(i1), abs(i2)) + max(abs(q1), abs(q2)) + 1.0
    return tau / M.min() + max(w1 * w1, w2 * w2)


@settings(max_examples=300, deadline=None)
@given(angle, angle, rate, rate, current, current, st.floats(-0.1, 0.1), st.floats(-0.1, 0.1))
def test_tabulated_accelerations_match_the_closed_form(phi1, phi2, w1, w2, i1, i2, q1, q2):
    ref = MODEL_UP.accelerations(phi1, phi2, w1, w2, i1, i2, q1, q2)
    got = PLANT_UP.accelerations(phi1, phi2, w1, w2, i1, i2, q1, q2)
    tol = 1e-10 * _scale(MODEL_UP, phi1, phi2, w1, w2, i1, i2, q1, q2)
    assert abs(got[0] - ref[0]) <= tol and abs(got[1] - ref[1]) <= tol, (got, ref)


def test_tabulated_wrench_matches_the_model_both_mountings():
    rng = np.random.default_rng(7)
    phi = rng.uniform(-100.0, 100.0, (400, 2))
    dphi = rng.uniform(-60.0, 60.0, (400, 2))
    ddphi = rng.uniform(-3000.0, 3000.0, (400, 2))
    for model in (MODEL_UP, MODEL_DOWN):
        tab = PlantTables(model)
        ref = model.reaction_wrench(phi, dphi, ddphi)
        got = tab.reaction_wrench(phi, dphi, ddphi)
        scale = np.abs(ref).max(axis=0) + 1e-3
        assert np.all(np.abs(got - ref) <= 1e-10 * scale)
    # at rest at any angle: only the weight of the moving parts, straight down (wing up: -z)
    W = TAB_UP.reaction_wrench(phi, np.zeros_like(phi), np.zeros_like(phi))
    m = MODEL_UP.params.wing.mass_kg + MODEL_UP.params.mechanism.mass_kg
    assert np.allclose(W[:, 2], -m * MODEL_UP.params.gravity_m_s2, rtol=1e-9)
    assert np.allclose(W[:, [0, 1]], 0.0, atol=1e-12)


@pytest.mark.parametrize("effect", ["inertia_error:fraction=0.3", "mount_tilt:angle_deg=5",
                                    "stiffness_error:fraction=0.2"])
def test_each_plant_uses_the_tables_of_its_true_model(effect):
    """Tables are shared between models with equal parameters and gravity: a plant with a model effect must get
    its true model's, not the nominal model's (built first here, so a wrong cache key would hand it over)."""
    from sim_backends.effects import EffectSet, parse_effect

    nominal = CoupledPlant(MODEL_UP)
    plant = CoupledPlant(MODEL_UP, effects=EffectSet([parse_effect(effect)]))
    state = (plant.rest_phi + 0.4, plant.rest_phi - 0.3, 5.0, -3.0, 0.5, -0.2)
    true = plant.model.accelerations(*state)
    assert plant.accelerations(*state) == pytest.approx(true, rel=1e-9, abs=1e-9)
    assert abs(nominal.accelerations(*state)[0] - true[0]) > 1e-3 * abs(true[0])  # the effect does change it
    W = plant.wrench_of(np.array([state[:2]]), np.array([state[2:4]]), np.array([[30.0, -20.0]]))
    Wm = plant.model.reaction_wrench(np.array([state[:2]]), np.array([state[2:4]]), np.array([[30.0, -20.0]]))
    assert np.allclose(W, Wm, rtol=1e-9, atol=1e-12)


def test_tables_are_exact_at_the_grid_origin_so_rest_stays_rest():
    """The wing-up rest point is an unstable equilibrium: the plant must stay there exactly (as with the closed
    form), so the tables' grid starts at the rest angle, where the spline reproduces the model exactly."""
    model = RigModel(default_params().with_changes({"damping_nms_rad": 0.0}))
    plant = CoupledPlant(model)
    a = plant.accelerations(plant.rest_phi, plant.rest_phi, 0.0, 0.0, 0.0, 0.0)
    b = model.accelerations(plant.rest_phi, plant.rest_phi, 0.0, 0.0, 0.0, 0.0)
    assert a == pytest.approx(b, abs=1e-12)
    for _ in range(16000):  # 4 s
        plant.step(DT, (0.0, 0.0))
    assert plant.phi == [plant.rest_phi, plant.rest_phi]


def _reference_heun(model):
    """Heun on the closed-form scalar model, written out independently of the plant."""
    acc = model.accelerations

    def heun(p1, p2, w1, w2, i1, i2, q1, q2, dt):
        a1, a2 = acc(p1, p2, w1, w2, i1, i2, q1, q2)
        v1, v2 = w1 + a1 * dt, w2 + a2 * dt
        b1, b2 = acc(p1 + w1 * dt, p2 + w2 * dt, v1, v2, i1, i2, q1, q2)
        return (a1, a2, p1 + 0.5 * dt * (w1 + v1), p2 + 0.5 * dt * (w2 + v2),
                w1 + 0.5 * dt * (a1 + b1), w2 + 0.5 * dt * (a2 + b2))

    return heun


class ReferencePlant:
    """The two cranks on the closed form (``_reference_heun``) with Coulomb friction ``-fc tanh(w / ws)``
    written out here: what the simulator's plant must reproduce (the runtime steps it on its per-step path)."""

    n_axes = 2

    def __init__(self, model, coulomb_nm: float = 0.0, smoothing_rad_s: float = 0.05) -> None:
        self.model = model
        self.heun = _reference_heun(model)
        self.fc, self.ws = coulomb_nm, smoothing_rad_s
        self.rest_phi = model.rest_phi
        self.phi = [model.rest_phi, model.rest_phi]
        self.omega = [0.0, 0.0]
        self.current = [0.0, 0.0]

    def crank_angle_rad(self, axis):
        return self.phi[axis]

    def crank_velocity_rad_s(self, axis):
        return self.omega[axis]

    def set_state(self, axis, angle_rad, velocity_rad_s=0.0):
        self.phi[axis], self.omega[axis] = angle_rad, velocity_rad_s

    def step(self, dt, currents):
        p1, p2 = self.phi
        w1, w2 = self.omega
        q1, q2 = -self.fc * math.tanh(w1 / self.ws), -self.fc * math.tanh(w2 / self.ws)
        _, _, p1, p2, w1, w2 = self.heun(p1, p2, w1, w2, currents[0], currents[1], q1, q2, dt)
        self.phi, self.omega, self.current = [p1, p2], [w1, w2], list(currents[:2])

    def energy_j(self):
        return float(self.model.energy(np.array([self.phi]), np.array([self.omega]))[0])


@settings(max_examples=200, deadline=None)
@given(angle, angle, rate, rate, current, current)
def test_plant_step_matches_heun_on_the_closed_form(phi1, phi2, w1, w2, i1, i2):
    plant = CoupledPlant(MODEL_UP)
    plant.set_state(0, phi1, w1)
    plant.set_state(1, phi2, w2)
    plant.load_torque_nm[0] = 0.01
    plant.load_torque_nm[1] = -0.01
    plant.step(DT, (i1, i2))
    got = (*plant.acc, *plant.phi, *plant.omega)
    ref = _reference_heun(MODEL_UP)(phi1, phi2, w1, w2, i1, i2, 0.01, -0.01, DT)
    s = _scale(MODEL_UP, phi1, phi2, w1, w2, i1, i2, 0.01, 0.01)
    for k, (g, r) in enumerate(zip(got, ref)):
        tol = 1e-10 * s * (1.0 if k < 2 else DT)
        assert abs(g - r) <= tol + 1e-15 * abs(r), (k, g, r)


def _closed_loop(plant, seconds=5.0):
    rt = SimRuntime(plant, [WhistleConfig(name="d1"), WhistleConfig(name="d2")], VirtualClock())
    for d in rt.drives:
        d.receive(PROGRAM, 0)
    out = []
    rt.add_step_hook(lambda r: out.append((*r.plant.phi, *r.plant.omega, *r.plant.current)), every_steps=40)
    rt.advance_to(int(seconds * 1e9))
    return np.array(out), rt


def test_closed_loop_trajectory_over_5_s_at_4_hz_matches_the_reference_plant():
    """The report's program (jog 4 Hz, SF=50, both drives) on the coupled plant with coulomb friction: the
    simulator's plant (its batch loop, its tables) against the reference plant (Heun on the closed form), every
    10 ms over 5 s. Tolerance: 1e-8 rad on the crank angles (an encoder count is 1.7e-4 rad), 1e-6 rad/s,
    1e-6 A."""
    from sim_backends.effects import EffectSet, parse_effect

    fast = CoupledPlant(MODEL_UP, effects=EffectSet([parse_effect("coulomb_friction:torque_nm=0.02")]))
    ref = ReferencePlant(MODEL_UP, coulomb_nm=0.02)
    a, rt = _closed_loop(fast)
    b, _ = _closed_loop(ref)
    assert rt.plant.omega[0] == pytest.approx(8 * math.pi, rel=0.02)  # it really runs at 4 Hz
    assert a.shape == b.shape == (500, 6)
    assert np.max(np.abs(a[:, 0:2] - b[:, 0:2])) < 1e-8
    assert np.max(np.abs(a[:, 2:4] - b[:, 2:4])) < 1e-6
    assert np.max(np.abs(a[:, 4:6] - b[:, 4:6])) < 1e-6


def test_undamped_swing_matches_the_reference_plant_and_conserves_energy_as_well():
    """A large undamped swing (upside down) is chaotic -- any difference grows ~100x per 0.5 s -- so the two
    plants are compared where that growth is still small (0.5 s: within 1e-9 rad), and over 5 s on what
    must hold for both: the energy stays within 0.1 % of the swing's energy (Heun's own error, same size)."""
    model = RigModel(default_params().with_changes({"mounting": "upside_down", "damping_nms_rad": 0.0}))
    fast, ref = CoupledPlant(model), ReferencePlant(model)
    for p in (fast, ref):
        p.set_state(0, p.rest_phi + 0.3, 2.0)
        p.set_state(1, p.rest_phi - 0.2, -1.0)
    e0 = fast.energy_j()
    swing = e0 - float(model.energy(np.array([[fast.rest_phi] * 2]), np.zeros((1, 2)))[0])
    worst = {id(fast): 0.0, id(ref): 0.0}
    for k in range(20000):
        for p in (fast, ref):
            p.step(DT, (0.0, 0.0))
            if k % 500 == 0:
                worst[id(p)] = max(worst[id(p)], abs(p.energy_j() - e0))
        if k == 1999:
            assert fast.phi == pytest.approx(ref.phi, abs=1e-9)
            assert fast.omega == pytest.approx(ref.omega, abs=1e-7)
    assert swing > 1e-3
    assert worst[id(fast)] < 1e-3 * swing
    assert worst[id(ref)] < 1e-3 * swing


# ----------------------------------------------------------------------------------------- state history
def test_state_history_readers_get_each_row_once_and_lose_only_beyond_max_rows():
    h = StateHistory(max_rows=50)
    r1 = h.open_reader(10)
    rows = [tuple(float(10 * k + c) for c in range(8)) for k in range(30)]
    for row in rows:
        h.append(row)
    first, got = r1.take(upto=25)  # steps 10..24
    assert first == 10 and got.shape == (15, 8)
    assert np.array_equal(got, np.array(rows[:15]))
    r2 = h.open_reader(h.end)  # a second reader from now on
    for k in range(30, 5000):
        h.append(tuple(float(10 * k + c) for c in range(8)))
    first2, got2 = r2.take()
    assert r2.lost == first2 - 40 > 0  # both fell more than max_rows (+ trim slack) behind: oldest rows lost
    assert 50 <= got2.shape[0] <= 50 + 4096
    first1, got1 = r1.take()
    assert r1.lost == first1 - 25 > 0  # and counted per reader
    for first, got in ((first1, got1), (first2, got2)):
        assert np.array_equal(got[:, 0], 10.0 * (first - 10 + np.arange(got.shape[0])))  # row k is step k's
        assert got[-1, 0] == 10.0 * 4999
    assert r1.take()[1].shape == (0, 8)  # nothing new


# ----------------------------------------------------------------------------------------- periodic hooks
def test_periodic_step_hooks_fire_every_n_steps_without_changing_the_motion():
    def run(with_hooks):
        plant = CoupledPlant(MODEL_UP)
        rt = SimRuntime(plant, [WhistleConfig(name="d1"), WhistleConfig(name="d2")], VirtualClock())
        for d in rt.drives:
            d.receive(PROGRAM, 0)
        calls = []
        if with_hooks:
            rt.add_step_hook(lambda r: calls.append(("p", r.steps, r.t_ns)), every_steps=7)
            rt.add_step_hook(lambda r: calls.append(("q", r.steps, r.t_ns)), every_steps=1000)
        for t_ms in (1, 2, 50, 51, 333, 600):  # uneven advances
            rt.advance_to(int(t_ms * 1e6))
        return plant, rt, calls

    a, rt, calls = run(True)
    b, _, _ = run(False)
    assert a.phi == b.phi and a.omega == b.omega  # bit-identical motion
    p = [c for c in calls if c[0] == "p"]
    q = [c for c in calls if c[0] == "q"]
    assert [c[1] for c in p] == list(range(7, rt.steps + 1, 7))
    assert [c[1] for c in q] == [1000, 2000]
    assert all(t == s * rt.period_ns for _, s, t in calls)  # t_ns is the end of that step
    hook = lambda r: None  # noqa: E731
    rt.add_step_hook(hook, every_steps=3)
    rt.remove_step_hook(hook)
    with pytest.raises(ValueError, match="not registered"):
        rt.remove_step_hook(hook)
    with pytest.raises(ValueError, match="every_steps"):
        rt.add_step_hook(hook, every_steps=0)


# ----------------------------------------------------------------------------------------- DAQ prefetch
def test_daq_prefetch_by_the_ticker_gives_the_same_samples():
    """The wall-clock ticker converts plant rows to DAQ samples ahead of the read (``_prefetch_daq``); the
    samples must be those of reading without it (same interpolation, same noise sequence) -- to rounding: the
    matrix products over blocks of another size may round differently in the last bit."""

    def run(prefetch_every_ms):
        cfg = SimRigConfig(plant="coupled", model=MODEL_UP, effects=["coulomb_friction:torque_nm=0.02"],
                           daq=DaqSimConfig(rate_hz=5000, noise_v=0.0005), seed=3)
        rig = SimulatedRig.in_process(cfg, clock=VirtualClock())
        for d in rig.runtime.drives:
            d.receive(PROGRAM, rig.runtime.t_ns)
        src = rig.daq_source()
        src.start()
        assert src.prefetchable  # its buffer was made atomic, so the ticker may fill it
        blocks = []
        for k in range(20):
            if prefetch_every_ms:
                for _ in range(50 // prefetch_every_ms):
                    rig.clock.sleep(prefetch_every_ms * 1e-3)
                    rig.runtime.advance_to_now()
                    rig._prefetch_daq()
            blocks.append(src.read_block(250))
        rig.close()
        return blocks

    plain, pre = run(0), run(5)
    for a, b in zip(plain, pre):
        assert a.first_index == b.first_index and a.t0_ns == b.t0_ns
        assert a.volts.shape == b.volts.shape == (6, 250)
        assert np.max(np.abs(a.volts - b.volts)) < 1e-12  # volts of O(1): last-bit differences only


def test_no_daq_prefetch_while_a_blocking_read_wakes_or_reads():
    """A blocking read on a wall clock publishes the time its block is due (``wake_ns``) until it has it; the
    ticker's prefetch converts nothing from ``DAQ_PREFETCH_GUARD_S`` before that time until the read is done
    (it would hold the interpreter just when the read needs it), and converts again afterwards."""

    class SpyClock(RealClock):
        src = None
        seen: list = []

        def sleep_until_ns(self, t_ns):
            if self.src is not None:
                self.seen.append((self.src.wake_ns, t_ns))
            super().sleep_until_ns(t_ns)

    cfg = SimRigConfig(plant="coupled", model=MODEL_UP, daq=DaqSimConfig(rate_hz=5000))
    clock = SpyClock()
    rig = SimulatedRig.in_process(cfg, clock=clock)
    try:
        src = rig.daq_source()
        src.start()
        clock.src = src
        block = src.read_block(250, timeout_s=1.0)
        # published while it waited: it woke READ_EARLY_S before the block was due (converted the rows so far),
        # then waited for the block's time
        (w1, t1), (w2, t2) = clock.seen
        assert w1 == w2 == t2 and t1 == t2 - int(READ_EARLY_S * 1e9)
        assert src.wake_ns is None and block.n == 250  # and withdrawn once it had its block
    finally:
        rig.close()

    rig = SimulatedRig.in_process(cfg, clock=VirtualClock())
    src = rig.daq_source()
    src.start()
    src.read_block(50)
    assert src.wake_ns is None  # a virtual clock has no ticker: nothing to publish
    calls = []
    src.available = lambda: calls.append(1) or 0

    def prefetches(wake_in_ns):
        src.wake_ns = None if wake_in_ns is None else rig.clock.now_ns() + wake_in_ns
        n = len(calls)
        rig._prefetch_daq()
        src.wake_ns = None
        return len(calls) > n

    guard_ns = int(DAQ_PREFETCH_GUARD_S * 1e9)
    assert prefetches(None)
    assert prefetches(2 * guard_ns)
    assert not prefetches(guard_ns // 2)
    assert not prefetches(-1)  # woken, still reading
    assert prefetches(None)
    rig.close()
