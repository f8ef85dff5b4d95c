"""The fused batch runner (``CoupledPlant.batch_runner``, used by ``SimRuntime._run_steps``) against the general
per-step path (``Servo.step`` x 2 + ``CoupledPlant.step``): bit-identical state after every phase of a scenario
with a jog, speed changes, a PTP move to its end (trapezoid, SF drain), a stop, a BT timer, a current limit, a
position-error fault and a torque-mode drive, with plant effects and a history reader open."""

from __future__ import annotations

import math
import random

import pytest

from drivers.clock import VirtualClock
from drivers.elmo import codes
from sim_backends.coupled import CoupledPlant
from sim_backends.effects import EffectSet, parse_effect
from sim_backends.runtime import SimRuntime
from sim_backends.whistle import servo as servo_mod
from sim_backends.whistle.config import WhistleConfig

PROGRAM = (b"mo=0;px=0;um=5;ac=10000000;dc=10000000;sf=50;mo=1;gs[2]=2;kp[2]=150;ki[2]=100;kp[3]=500;"
           b"ff[1]=10;ff[2]=1;")
EFFECTS = ["coulomb_friction:torque_nm=0.03", "viscous_friction:coefficient_nms_rad=0.004,axis=2",
           "cogging:amplitude_nm=0.005"]  # cogging: the generic (called) effect path

ATTRS = [a for _, a in servo_mod.STATE_RW] + ["mf", "motor_on", "vx_buf", "bt_k", "um", "tc"]


def build(fused: bool, effects=EFFECTS) -> tuple[SimRuntime, object]:
    plant = CoupledPlant(effects=EffectSet([parse_effect(e) for e in effects]))
    rt = SimRuntime(plant, [WhistleConfig(name="drive1"), WhistleConfig(name="drive2")], VirtualClock())
    if not fused:
        rt._batch_tried = True  # no batch runner: every step on the general path
    reader = plant.open_history()
    return rt, reader


def snapshot(rt: SimRuntime) -> dict:
    out = {"t_ns": rt.t_ns, "steps": rt.steps, "currents": list(rt._currents)}
    p = rt.plant
    for name in ("phi", "omega", "acc", "current", "enc_offset", "k"):
        v = getattr(p, name)
        out["plant." + name] = list(v) if isinstance(v, list) else v
    out["history"] = list(p.history.data)
    for i, d in enumerate(rt.drives):
        for a in ATTRS:
            v = getattr(d.servo, a)
            out[f"servo{i}.{a}"] = list(v) if isinstance(v, list) else v
    return out


def assert_same(a: dict, b: dict, where: str) -> None:
    for key in a:
        va, vb = a[key], b[key]
        if va != vb or repr(va) != repr(vb):  # repr: also the sign of zeros
            raise AssertionError(f"{where}: {key} differs: fused {va!r} vs general {vb!r}")


def send(rt: SimRuntime, i: int, line: bytes) -> None:
    rt.drives[i].receive(line, rt.t_ns)


def scenario():
    """(time s, drive, line) actions; between them the simulation advances in random-sized chunks."""
    return [
        (0.0, 0, PROGRAM + b"jv=144000;bg;"),
        (0.0, 1, PROGRAM + b"sp=100000;pa=30000;bg;"),
        (0.30, 0, b"jv=150000;bg;"),         # speed change while SF is still filling
        (0.31, 0, b"jv=149000;bg;"),
        (0.50, 1, b"pa=-5000;bg;"),           # PTP back: brake, reverse, finish, SF drain -> IDLE
        (0.62, 1, b"sp=400000;pa=400000;bg;"),
        (0.70, 1, b"__NEAR__"),               # a target inside the braking distance: overshoot and return
        (0.90, 0, b"st;"),                    # stop: ramps down, trap done, drain
        (1.10, 0, b"ac=9000000;dc=11000000;jv=-80000;bg;"),
        (1.20, 1, b"ac=8000000;dc=12000000;jv=60000;bg;"),  # acc != dec: which one applies matters
        (1.30, 1, b"jv=-90000;"),             # armed; BG by the BT timer below
        (1.30, 1, b"__BT__"),
        (1.45, 1, b"cl[1]=0.2;pl[1]=0.3;pl[2]=0.01;"),  # current limits (CL/PL, peak timer)
        (1.60, 0, b"er[3]=1;"),              # position error limit: faults while jogging
        (1.75, 0, b"mo=0;um=1;mo=1;tc=0.05;"),  # torque mode
        (1.90, 0, b"tc=-0.05;"),
        (2.10, 0, b""),
    ]


def run(fused: bool, seed: int):
    rt, reader = build(fused)
    rng = random.Random(seed)
    snaps = []
    for t_s, i, line in scenario():
        t_ns = int(t_s * 1e9)
        while rt.t_ns + rt.period_ns <= t_ns:
            step = rng.choice((1, 2, 7, 40, 333, 2000)) * rt.period_ns
            rt.advance_to(min(t_ns, rt.t_ns + step))
        if line == b"__BT__":
            tm = rt.drives[i].tm_us(rt.t_ns)
            line = b"bt=%d;" % ((tm + 12345) & 0xFFFFFFFF)
        snaps.append(snapshot(rt))  # before the action: what the steps did
        if line == b"__NEAR__":
            line = b"pa=%d;bg;" % (int(rt.drives[i].servo.p_trap) + 2000)
        if line:
            send(rt, i, line)
        snaps.append(snapshot(rt))
        if len(rt.plant.history.data) > 80000:
            reader.take()
    return rt, snaps


@pytest.mark.parametrize("seed", [1, 2])
def test_batch_runner_is_bit_identical_to_the_general_path(seed):
    rt_f, fused = run(True, seed)
    rt_g, general = run(False, seed)
    assert rt_f._batch_runner is not None and rt_g._batch_runner is None
    assert len(fused) == len(general)
    for k, (a, b) in enumerate(zip(fused, general)):
        assert_same(a, b, f"around action {k // 2} ({scenario()[k // 2][2][:30]!r})")
    # the scenario did reach the branches it is meant to cover
    s0, s1 = rt_g.drives[0].servo, rt_g.drives[1].servo
    assert any(s["servo0.mf"] & codes.MF_POSITION_ERROR for s in general)  # the fault happened (both paths)
    assert any(s["servo1.current_limited"] for s in general) and any(s["servo1.trap_done"] for s in general)
    assert s0.um == 1 and s0.motor_on
    assert s1.mode == servo_mod.JOG and s1.v_trap == -90000.0  # BT began the armed jog


def test_batch_runner_takes_most_steps(monkeypatch):
    """The fused path really runs: the general ``Servo.step`` is called only on BT-due steps and batches the
    runner does not cover."""
    calls = [0]
    orig = servo_mod.Servo.step

    def counted(self, angle):
        calls[0] += 1
        return orig(self, angle)

    monkeypatch.setattr(servo_mod.Servo, "step", counted)
    rt, _ = run(True, 3)
    assert rt.steps > 8000
    assert calls[0] <= 10, calls[0]


def test_recorder_running_falls_back_to_the_general_path():
    rt, _ = build(True)
    send(rt, 0, PROGRAM + b"jv=100000;bg;")
    rt.advance_to(int(0.01e9))
    rt.drives[0].servo.rec_on = True  # what RR does; the runner must not skip the recorder's ticks
    assert rt._batch()(100, rt.dt_s) == -1


def test_no_effects_and_backlash_paths_match():
    for effects in ([], ["backlash:width_deg=0.4"]):
        res = []
        for fused in (True, False):
            rt, _ = build(fused, effects)
            send(rt, 0, PROGRAM + b"jv=144000;bg;")
            send(rt, 1, PROGRAM + b"jv=-100000;bg;")
            rt.advance_to(int(0.4e9))
            res.append(snapshot(rt))
        assert_same(res[0], res[1], f"effects {effects}")
        assert math.isfinite(res[0]["plant.phi"][0]) and res[0]["plant.phi"][0] != res[0]["plant.phi"][1]
