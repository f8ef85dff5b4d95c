"""The numba-compiled batch runner (``sim_backends.jit_runner`` on the generated ``sim_backends.fused_kernel``)
against the general per-step path (``Servo.step`` x 2 + ``CoupledPlant.step``) and the Python batch runner:
every servo attribute (value AND type), the plant's state and the history rows equal after every action of a
scenario with a ramp, jogs and JV changes, PTP trapezoids (braking, overshoot, SF drain), SF smoothing, current
limiting with the peak-current budget, a BT timer, a position-error fault in the middle of a batch and a
torque-mode drive, on a plant with Coulomb and viscous friction; the fall-backs; the history's trim limit; the
generated kernel is exactly what the generator renders now."""

from __future__ import annotations

import random
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("numba")

from drivers.clock import VirtualClock
from drivers.elmo import codes
from sim_backends import jit_runner, kernel_gen
from sim_backends.coupled import CoupledPlant, StateHistory
from sim_backends.effects import EffectSet, parse_effect
from sim_backends.runtime import SimRuntime
from sim_backends.whistle import servo as servo_mod
from sim_backends.whistle.config import WhistleConfig

PROGRAM = (b"mo=0;px=0;um=5;ac=10000000;dc=10000000;sf=50;mo=1;gs[2]=2;kp[2]=150;ki[2]=100;kp[3]=500;"
           b"ff[1]=10;ff[2]=1;")
EFFECTS = ["coulomb_friction:torque_nm=0.03", "viscous_friction:coefficient_nms_rad=0.004,axis=2",
           "coulomb_friction:torque_nm=0.01,smoothing_rad_s=0.2,axis=1"]
SERVO_ATTRS = sorted({a for _, a in servo_mod.STATE_RW + servo_mod.STATE_RO} | {"mf", "motor_on", "bt_k"})


@pytest.fixture(autouse=True)
def _jit_on(monkeypatch):
    monkeypatch.delenv(jit_runner.JIT_ENV, raising=False)


def build(path: str, effects=EFFECTS, max_rows: int | None = None):
    """``path``: "jit", "python" (the Python batch runner) or "general" (no batch runner)."""
    plant = CoupledPlant(effects=EffectSet([parse_effect(e) for e in effects]))
    if max_rows is not None:
        plant.history = StateHistory(max_rows=max_rows)
    rt = SimRuntime(plant, [WhistleConfig(name="drive1"), WhistleConfig(name="drive2")], VirtualClock())
    if path == "general":
        rt._batch_tried = True
    elif path == "python":
        rt._batch_tried = True
        rt._batch_runner = plant.batch_runner([d.servo for d in rt.drives], rt._currents).python_runner
    reader = plant.open_history()
    return rt, reader


def snapshot(rt: SimRuntime, reader) -> dict:
    out = {"t_ns": rt.t_ns, "steps": rt.steps, "currents": list(rt._currents)}
    p = rt.plant
    for name in ("phi", "omega", "acc", "current", "enc_offset", "k"):
        v = getattr(p, name)
        out["plant." + name] = list(v) if isinstance(v, list) else v
    first, rows = reader.take()
    out["rows"] = (first, rows.shape, rows.tobytes(), reader.lost)
    for i, d in enumerate(rt.drives):
        for a in SERVO_ATTRS:
            v = getattr(d.servo, a)
            out[f"servo{i}.{a}"] = list(v) if isinstance(v, list) else v
    return out


def assert_same(a: dict, b: dict, where: str) -> None:
    assert a.keys() == b.keys()
    for key in a:
        va, vb = a[key], b[key]
        types_a = [type(x) for x in va] if isinstance(va, list) else type(va)
        types_b = [type(x) for x in vb] if isinstance(vb, list) else type(vb)
        if va != vb or repr(va) != repr(vb) or types_a != types_b:  # repr: the sign of zeros too
            raise AssertionError(f"{where}: {key} differs: {va!r} vs {vb!r}")


def send(rt: SimRuntime, i: int, line: bytes) -> None:
    rt.drives[i].receive(line, rt.t_ns)


SCENARIO = [
    (0.0, 0, PROGRAM + b"jv=144000;bg;"),   # ramp up (AC), SF window filling
    (0.0, 1, PROGRAM + b"sp=100000;pa=30000;bg;"),  # PTP trapezoid
    (0.30, 0, b"jv=150000;bg;"),          # JV changes while SF is still filling
    (0.31, 0, b"jv=149000;bg;"),
    (0.50, 1, b"pa=-5000;bg;"),           # PTP back: brake, reverse, finish, SF drain -> IDLE
    (0.62, 1, b"sp=400000;pa=400000;bg;"),
    (0.70, 1, b"__NEAR__"),               # a target inside the braking distance: overshoot and return
    (0.90, 0, b"st;"),                    # stop
    (1.10, 0, b"ac=9000000;dc=11000000;jv=-80000;bg;"),
    (1.20, 1, b"ac=8000000;dc=12000000;jv=60000;bg;"),
    (1.30, 1, b"jv=-90000;"),
    (1.30, 1, b"__BT__"),                 # BG by the BT timer
    (1.45, 1, b"cl[1]=0.2;pl[1]=0.3;pl[2]=0.01;"),  # current limit and the peak-current budget
    (1.60, 0, b"er[3]=1;"),               # position-error limit: faults while jogging, inside a batch
    (1.75, 0, b"mo=0;um=1;mo=1;tc=0.05;"),  # torque mode
    (1.90, 0, b"tc=-0.05;"),
    (2.00, 1, b"er[3]=2;"),               # the other drive faults too
    (2.10, 0, b"mo=0;um=5;er[3]=100000;mo=1;sp=300000;pa=-40000;bg;"),  # drive 1 in PTP too
    (2.18, 0, b"__NEAR__"),
    (2.40, 0, b""),
]


def run_scenario(path: str, seed: int, max_rows: int | None = None):
    rt, reader = build(path, max_rows=max_rows)
    rng = random.Random(seed)
    snaps = []
    for t_s, i, line in SCENARIO:
        t_ns = int(t_s * 1e9)
        while rt.t_ns + rt.period_ns <= t_ns:
            step = rng.choice((1, 2, 5, 7, 40, 333, 2000)) * rt.period_ns
            rt.advance_to(min(t_ns, rt.t_ns + step))
        if line == b"__BT__":
            tm = rt.drives[i].tm_us(rt.t_ns)
            line = b"bt=%d;" % ((tm + 12345) & 0xFFFFFFFF)
        snaps.append(snapshot(rt, reader))
        if line == b"__NEAR__":
            line = b"pa=%d;bg;" % (int(rt.drives[i].servo.p_trap) + 2000)
        if line:
            send(rt, i, line)
        snaps.append(snapshot(rt, reader))
    return rt, snaps


def test_checked_in_kernel_is_what_the_generator_renders():
    assert kernel_gen.KERNEL_PATH.read_text() == kernel_gen.render(), \
        "sim_backends/fused_kernel.py is stale: run `python -m sim_backends.kernel_gen`"
    from sim_backends import fused_kernel

    assert fused_kernel.SOURCE_DIGEST == kernel_gen.source_digest()


def test_layout_classifies_every_servo_state_name_by_its_type():
    sv = servo_mod.Servo(counts_per_rev=4096, loop_rate_hz=4000.0, skew_ppm=20.0, vx_window=16)
    sv.init_position(1.0)
    sv.set_smoothing(25)
    names = {loc: attr for loc, attr in servo_mod.STATE_RW + servo_mod.STATE_RO}
    block = kernel_gen.servo_layout()
    assert {loc for loc, _, _, _ in block} | set(kernel_gen.LIST_LOCALS) == set(names)
    for loc, attr, kind, _ in block:
        want = {"F": float, "I": int, "B": bool}[kind]
        assert type(getattr(sv, attr)) is want, (attr, kind, type(getattr(sv, attr)))
    for loc in kernel_gen.LIST_LOCALS:
        assert isinstance(getattr(sv, names[loc]), list)
    rw = {loc for loc, _ in servo_mod.STATE_RW}
    assert {loc for loc, _, _, w in block if w} == rw - set(kernel_gen.LIST_LOCALS)


@pytest.mark.parametrize("seed", [11, 12])
def test_jit_runner_is_bit_identical_to_the_general_path_and_the_python_runner(seed, monkeypatch):
    faults_in_kernel = []
    orig_fault = servo_mod.Servo.fault

    def fault(self, bits):
        import sys

        faults_in_kernel.append("jit_runner" in sys._getframe(1).f_code.co_filename)  # the runner, mid-batch
        return orig_fault(self, bits)

    monkeypatch.setattr(servo_mod.Servo, "fault", fault)
    rt_j, jit = run_scenario("jit", seed)
    assert rt_j._batch_runner.jit is True
    n_jit_faults = sum(faults_in_kernel)
    rt_g, general = run_scenario("general", seed)
    rt_p, python = run_scenario("python", seed)
    assert rt_p._batch_runner.jit is False
    assert len(jit) == len(general) == len(python)
    for k, (a, b, c) in enumerate(zip(jit, general, python)):
        where = f"around action {k // 2} ({SCENARIO[k // 2][2][:30]!r})"
        assert_same(a, b, where + " jit vs general")
        assert_same(c, b, where + " python vs general")
    # the scenario reached what it is meant to cover, and the kernel handled a fault mid-batch
    assert n_jit_faults >= 2
    assert any(s["servo0.mf"] & codes.MF_POSITION_ERROR for s in general)
    assert any(s["servo1.mf"] & codes.MF_POSITION_ERROR for s in general)
    assert any(s["servo1.current_limited"] for s in general) and any(s["servo1.trap_done"] for s in general)
    assert any(s["servo1.i_lim"] == 0.2 and s["servo1.peak_used"] > 0 for s in general)  # the budget ran out
    assert any(s["servo0.um"] == 1 for s in general) and rt_g.drives[0].servo.mode == servo_mod.IDLE
    assert rt_g.drives[0].servo.p_trap == rt_g.drives[0].servo.target != 0.0  # its PTP finished
    assert sum(s["rows"][1][0] for s in general) == rt_g.steps  # every step's row, once


def test_jit_runner_takes_most_steps(monkeypatch):
    calls = [0]
    orig = servo_mod.Servo.step

    def counted(self, angle):
        calls[0] += 1
        return orig(self, angle)

    monkeypatch.setattr(servo_mod.Servo, "step", counted)
    rt, _ = run_scenario("jit", 5)
    assert rt._batch_runner.jit and rt.steps > 6000
    assert calls[0] <= 12, calls[0]  # BT-due steps and the faulted steps' other servo only


def test_history_trim_limit_and_lost_rows_as_the_general_path():
    """A small history (max_rows 50): the kernel stops at the row that crosses the trim limit, as the Python
    paths trim there, so readers lose the same rows."""
    res = {}
    for path in ("jit", "general"):
        rt, reader = build(path, max_rows=50)
        send(rt, 0, PROGRAM + b"jv=144000;bg;")
        send(rt, 1, PROGRAM + b"jv=-100000;bg;")
        out = []
        for t_ms in (1500, 1501, 1502, 1503, 3000, 3003, 4400):
            rt.advance_to(int(t_ms * 1e6))
            first, rows = reader.take()
            out.append((first, rows.tobytes(), reader.lost, rt.plant.history.n_rows, rt.plant.history.base))
        res[path] = out
    assert res["jit"] == res["general"]
    assert res["general"][0][2] > 0  # rows were lost (the reader fell more than max_rows + 4096 behind)


def test_fallbacks():
    # an effect the kernel does not know: the Python runner
    rt, _ = build("jit", effects=EFFECTS + ["cogging:amplitude_nm=0.005"])
    assert rt._batch().jit is False
    # too many effects for the kernel's slots
    rt, _ = build("jit", effects=["viscous_friction:coefficient_nms_rad=0.001"] * (kernel_gen.NFX_MAX + 1))
    assert rt._batch().jit is False
    # the recorder running, backlash, the plant's heun replaced: -1 (nothing run)
    rt, _ = build("jit")
    run = rt._batch()
    assert run.jit
    send(rt, 0, PROGRAM + b"jv=100000;bg;")
    rt.advance_to(int(0.01e9))
    rt.drives[0].servo.rec_on = True
    assert run(100, rt.dt_s) == -1
    rt.drives[0].servo.rec_on = False
    k = rt.plant.k
    assert run(3, rt.dt_s) == 3 and rt.plant.k == k + 3
    rt.plant._heun = lambda *a: a
    assert run(3, rt.dt_s) == -1
    rt, _ = build("jit", effects=["backlash:width_deg=0.4"])
    assert rt._batch()(5, rt.dt_s) == -1


def test_environment_switch_and_stale_kernel(monkeypatch):
    monkeypatch.setenv(jit_runner.JIT_ENV, "0")
    rt, _ = build("jit")
    assert rt._batch().jit is False
    monkeypatch.delenv(jit_runner.JIT_ENV)
    from sim_backends import fused_kernel

    monkeypatch.setattr(fused_kernel, "SOURCE_DIGEST", "0" * 64)
    monkeypatch.setattr(jit_runner, "_kernel_mod", None)
    monkeypatch.setattr(jit_runner, "_kernel_error", None)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        rt, _ = build("jit")
        assert rt._batch().jit is False
    assert any("stale" in str(x.message) for x in w)


def test_an_int_where_the_state_holds_floats_keeps_its_type():
    """``tc`` set to an int (not what the interpreter does, but possible): torque mode copies it into
    ``i_cmd``/``current``; the runner hands such a batch to the Python runner, which keeps the int."""
    res = []
    for path in ("jit", "general"):
        rt, reader = build(path)
        send(rt, 0, PROGRAM + b"mo=0;um=1;mo=1;")
        send(rt, 1, PROGRAM + b"jv=50000;bg;")
        rt.advance_to(int(0.05e9))
        rt.drives[0].servo.tc = 0  # an int
        rt.drives[0].servo.touch()  # a direct write: the jit runner's contract (Servo's doc)
        rt.advance_to(int(0.06e9))
        res.append(snapshot(rt, reader))
    assert_same(res[0], res[1], "int tc")
    assert type(res[0]["servo0.current"]) is int


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 40), data=st.data())
def test_ring_write_back_copies_exactly_the_entries_written(n, data):
    start = data.draw(st.integers(0, n - 1))
    w = data.draw(st.integers(0, 3 * n))
    lst = [-1] * n
    row = np.zeros(n + 5, dtype=np.int64)
    ref = list(lst)
    j = start
    for v in range(w):  # what the kernel does: consecutive ring writes from ``start`` on
        row[j] = v
        ref[j] = v
        j = 0 if j + 1 == n else j + 1
    if w:
        jit_runner._ring_back(lst, row, start, w, n)
    assert lst == ref and all(type(x) is int for x in lst)


def test_history_rows_from_both_writers_stay_in_step_order():
    """Rows appended by Python (``_pend``: ``CoupledPlant.step``) and written by the kernel into ``buf``
    interleave in step order: the same rows as the general path's."""
    out = []
    for path in ("jit", "general"):
        rt, reader = build(path)
        send(rt, 0, PROGRAM + b"jv=100000;bg;")
        send(rt, 1, PROGRAM + b"jv=-100000;bg;")
        rt.advance_to(int(0.02e9))
        rt._run_steps_general(3)  # rows via CoupledPlant.step -> _pend
        rt.advance_to(rt.t_ns + 10 * rt.period_ns)  # kernel rows after them (jit)
        rt._run_steps_general(2)
        first, rows = reader.take()
        assert rows.shape == (rt.plant.k - first, 8) and rows.flags.c_contiguous and rows.flags.writeable
        out.append((first, rows.tobytes()))
    assert out[0] == out[1]


# ---------------------------------------------------------------------------------------------- the skip
# Between two calls the runner re-reads the servos' attributes only when Servo.gen or Servo.k moved (the contract
# in Servo's doc); RIG_SIM_JIT_VERIFY=1 checks every skipped re-read.


@pytest.mark.parametrize("seed", [13])
def test_jit_runner_with_the_skip_verified_on_every_call(seed, monkeypatch):
    """The whole scenario again with RIG_SIM_JIT_VERIFY=1: every call that skipped re-reading the servos finds
    their attributes exactly as the runner holds them (else StaleServoState), and the results are the general
    path's."""
    monkeypatch.setenv(jit_runner.VERIFY_ENV, "1")
    rt_j, jit = run_scenario("jit", seed)
    assert rt_j._batch_runner.jit is True and rt_j._batch_runner.verify is True
    monkeypatch.delenv(jit_runner.VERIFY_ENV)
    _, general = run_scenario("general", seed)
    for k, (a, b) in enumerate(zip(jit, general)):
        assert_same(a, b, f"around action {k // 2} (verified)")


def _jogging(path: str):
    rt, reader = build(path)
    send(rt, 0, PROGRAM + b"jv=100000;bg;")
    send(rt, 1, PROGRAM + b"jv=-80000;bg;")
    rt.advance_to(int(0.05e9))
    return rt, reader


def test_a_direct_write_without_touch_is_skipped_and_verify_names_it(monkeypatch):
    """The skip is real: a gain written straight into the attribute (no touch) is not seen by the runner's next
    calls (the state then differs from the general path's); with touch() it is (the same state); with
    RIG_SIM_JIT_VERIFY=1 the untouched write raises StaleServoState naming the attribute."""
    monkeypatch.delenv(jit_runner.VERIFY_ENV, raising=False)  # (the suite may run with it on)
    res = {}
    for path, touch in (("general", False), ("jit", True), ("jit", False)):
        rt, reader = _jogging(path)
        sv = rt.drives[0].servo
        sv.kvp *= 3.0
        if touch:
            sv.touch()
        rt.advance_to(int(0.08e9))
        res[(path, touch)] = snapshot(rt, reader)
    assert_same(res[("jit", True)], res[("general", False)], "touched")
    with pytest.raises(AssertionError):
        assert_same(res[("jit", False)], res[("general", False)], "not touched")
    monkeypatch.setenv(jit_runner.VERIFY_ENV, "1")
    rt, _ = _jogging("jit")
    assert rt._batch_runner.verify
    rt.drives[1].servo.ff2 = 0.5
    with pytest.raises(jit_runner.StaleServoState, match=r"sv1\.ff2.*touch\(\)"):
        rt.advance_to(int(0.06e9))
    rt, _ = _jogging("jit")
    rt.drives[0].servo.tc = 0  # same bits as 0.0, but an int: the type check names it
    with pytest.raises(jit_runner.StaleServoState, match=r"sv0\.tc is int"):
        rt.advance_to(int(0.06e9))
    rt, _ = _jogging("jit")
    rt.drives[0].servo.vx_buf = list(rt.drives[0].servo.vx_buf)  # a new list (same values)
    with pytest.raises(jit_runner.StaleServoState, match=r"sv0\.vx_buf"):
        rt.advance_to(int(0.06e9))


def _servo():
    sv = servo_mod.Servo(counts_per_rev=4096, loop_rate_hz=4000.0, skew_ppm=20.0, vx_window=16)
    sv.init_position(0.3)
    return sv


STATE_METHODS = [
    ("set_true_period", (1 / 4000.0,)), ("init_position", (0.7,)), ("set_gains", (1.0, 2.0, 3.0, 4.0, 1.0)),
    ("set_current_limits", (1.0, 2.0, 0.5)), ("set_smoothing", (20,)), ("enable", ()), ("disable", ()),
    ("fault", (codes.MF_SPEED_ERROR,)), ("_reset_loop", ()), ("start_ptp", (5000, 1e5, 1e6, 1e6)),
    ("start_jog", (1e4, 1e6, 1e6)), ("set_position", (123,)), ("touch", ()),
]


@pytest.mark.parametrize("name,args", STATE_METHODS, ids=[m for m, _ in STATE_METHODS])
def test_every_servo_method_that_changes_state_bumps_gen(name, args):
    sv = _servo()
    sv.start_jog(1e4, 1e6, 1e6)  # (so that stop has something to stop)
    g = sv.gen
    getattr(sv, name)(*args)
    assert sv.gen > g
    g = sv.gen
    sv.stop(1e6)  # (also when there is nothing to stop: cheap, and never wrong)
    assert sv.gen > g


def test_every_servo_method_is_classified():
    """A new Servo method must be listed here: in STATE_METHODS (it bumps gen) or as one that leaves the state
    to the loop or only reads it."""
    not_state = {"step", "_profile", "_trap_finished", "moving", "stop"}  # stop: tested above
    methods = {n for n, v in vars(servo_mod.Servo).items() if callable(v) or isinstance(v, property)}
    assert methods - not_state - {m for m, _ in STATE_METHODS} == {"__init__"}


def test_the_interpreter_touches_for_commands_but_not_for_queries():
    rt, _ = build("jit")
    d = rt.drives[0]
    for line, bumps in ((b"px;", False), (b"kp[2];", False), (b"mo;", False), (b"jv=1000;", True),
                        (b"mo=1;", True), (b"bg;", True), (b"st;", True), (b"sf=10;", True), (b"vx;", False)):
        g = d.servo.gen
        d.receive(line, rt.t_ns)
        assert (d.servo.gen > g) is bumps, line
    g = d.servo.gen
    d.trip(codes.MF_SPEED_ERROR)
    assert d.servo.gen > g and d.servo.bt_k == servo_mod.NEVER
