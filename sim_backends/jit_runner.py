"""The fused batch runner compiled with numba: :func:`make_jit_runner` wraps :func:`sim_backends.fused_kernel.kernel`
(generated from the servo and plant templates by :mod:`sim_backends.kernel_gen`) in the Python batch runner's
contract ``run(n, dt_s) -> m`` (:func:`sim_backends.coupled.make_batch_runner`): the same steps, the same
return values, the same fall-back conditions, bit-identical results (tests/sim_core/test_jit_runner.py).

Optional: without numba, with ``RIG_SIM_JIT=0`` in the environment, with a stale generated kernel (its
``SOURCE_DIGEST`` differs from the templates': a warning), or with a plant effect the kernel does not know
(anything but Coulomb and viscous friction, more than ``NFX_MAX`` of them), :func:`make_jit_runner` returns the
Python runner it was given.

Per call (generated Python, :data:`_RUN_TEMPLATE`, from the kernel's slot layout): both servos' state and the
plant's go into one float64 array of 8-byte slots with one ``struct.pack_into`` (attribute loads as its
arguments) -- or, when neither servo's ``gen`` nor ``k`` moved since the runner's last call, only the plant's
inputs (the servo slots still hold what the kernel left, which the runner itself stored into the attributes),
the kernel runs (its compiled entry point, past the dispatcher's argument typing), and one ``unpack_from`` stores
the changed state back by tuple-unpacking into the attributes (Python floats, ints and bools: the types the
Python runner leaves); the "cold" slots (``kernel_gen.COLD_RW``: limits, profiler mode, ...) only when the kernel
says one of them changed. The ring buffers ``vx_buf``/``sf_buf`` are mirrored in numpy rows (rebuilt only when
the list was replaced or the servo stepped elsewhere, i.e. its ``k`` moved); the entries the kernel wrote are
copied back into the lists (the SF ring's only when a write changed an entry's bits). A loop fault
in the middle of a step stops the kernel there; Python stores the state, calls ``Servo.fault``, finishes that
step on the general path (the other servo's ``Servo.step``, ``CoupledPlant.step``) and goes on.

The skip's contract (:class:`sim_backends.whistle.servo.Servo`): between two calls, servo state changes only
through ``Servo`` methods (which bump ``gen``), the interpreter (which calls ``Servo.touch`` for every command
that is not a pure query), ``Servo.step`` (which moves ``k``) or the recorder's ``rec_on`` (checked on every
call). Anything else that assigns a servo attribute must call ``touch()``. With ``RIG_SIM_JIT_VERIFY=1`` in the
environment (read when a runner is built) every skipped pack is checked against the attributes (slot bytes, the
guarded floats' types, the ring lists) and a difference raises :class:`StaleServoState`.
"""

from __future__ import annotations

import os
import struct
import sys
import textwrap
import warnings

import numpy as np

JIT_ENV = "RIG_SIM_JIT"
VERIFY_ENV = "RIG_SIM_JIT_VERIFY"


class StaleServoState(RuntimeError):
    """The numba runner skipped re-reading servo state that had changed (``RIG_SIM_JIT_VERIFY=1`` found it)."""


def verify_enabled() -> bool:
    """True when ``RIG_SIM_JIT_VERIFY=1`` (or ``true``/``yes``/``on``) is set."""
    return os.environ.get(VERIFY_ENV, "0").strip().lower() in ("1", "true", "yes", "on")

_kernel_mod = None
_kernel_error: str | None = None


def jit_enabled() -> bool:
    """False when ``RIG_SIM_JIT=0`` (or ``false``/``no``/``off``) is set."""
    return os.environ.get(JIT_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


def kernel_module():
    """:mod:`sim_backends.fused_kernel` when usable (numba importable, kernel up to date), else None (the reason:
    :func:`unavailable_reason`)."""
    global _kernel_mod, _kernel_error
    if _kernel_mod is None and _kernel_error is None:
        try:
            from sim_backends import fused_kernel as fk
        except ImportError as e:  # numba not installed
            _kernel_error = f"numba not importable ({e})"
            return None
        from sim_backends.kernel_gen import source_digest

        if fk.SOURCE_DIGEST != source_digest():
            _kernel_error = ("sim_backends/fused_kernel.py is stale (the servo/plant templates changed): "
                             "run `python -m sim_backends.kernel_gen`; using the Python batch runner")
            warnings.warn(_kernel_error, RuntimeWarning, stacklevel=3)
            return None
        _kernel_mod = fk
    return _kernel_mod


def unavailable_reason() -> str | None:
    return _kernel_error


def _ring_back(lst: list, row: np.ndarray, start: int, w: int, n: int) -> None:
    """Copy the ``w`` ring entries the kernel wrote from ``start`` on (cyclic, length ``n``) into ``lst``."""
    if w >= n:
        lst[:] = row[:n].tolist()
        return
    end = start + w
    if end <= n:
        lst[start:end] = row[start:end].tolist()
    else:
        lst[start:n] = row[start:n].tolist()
        lst[:end - n] = row[:end - n].tolist()


def make_jit_runner(plant, servos, currents: list, py_run):
    """``run(n, dt_s) -> m`` on the numba kernel for ``plant`` (a :class:`CoupledPlant`) and ``servos`` (axes 0
    and 1), or ``py_run`` (the Python batch runner) where the kernel does not apply (see the module doc)."""
    from sim_backends.effects import CoulombFriction, Effect, ViscousFriction

    if not jit_enabled():
        return py_run
    fk = kernel_module()
    if fk is None:
        return py_run
    fx_list = plant._plant_fx
    if len(fx_list) > fk.NFX_MAX:
        return py_run
    kinds = []
    for f in fx_list:
        func = getattr(f, "__func__", None)
        if func is CoulombFriction.torques:
            kinds.append("coulomb")
        elif func is ViscousFriction.torques:
            kinds.append("viscous")
        else:
            return py_run
    if sys.byteorder != "little":  # the bools' struct code ?7x reads the low byte of an int64 slot
        return py_run
    S = fk.SLOTS
    block = fk.SERVO_BLOCK
    nbk = len(block)
    R = np.zeros(fk.N_SLOTS)
    I = R.view(np.int64)
    tab = plant.tables
    m_ = plant.model
    consts = dict(phi0=tab.phi0, inv_h=tab.inv_h, kti=float(m_.torque_per_amp), kt=float(m_.kt),
                  dtp=float(m_.dt), dd=float(m_.d), poff=float(m_.geometry.pin_offset))
    for k, v in consts.items():
        R[S[k]] = v
    I[S["n"]] = tab.n
    rows = np.ascontiguousarray(np.array(tab.side_rows, dtype=np.float64))
    fx_params = []  # per effect: (effect, kind); parameters read per call (as the Python runner does)
    for j, (f, kind) in enumerate(zip(fx_list, kinds)):
        e = f.__self__
        I[S[f"fxk{j}"]] = fk.FX_KIND[kind]
        if getattr(type(e), "_axes", None) is Effect.__dict__["_axes"].__func__:
            a1, a2 = e.axis in (0, 1), e.axis in (0, 2)
        else:
            a1, a2 = e._axes(e.axis)
        I[S[f"ax1_{j}"]] = 1 if a1 else 0
        I[S[f"ax2_{j}"]] = 1 if a2 else 0
        fx_params.append((e, kind))
    n_fx = len(fx_list)
    fx_struct = struct.Struct("<" + "d" * (3 * n_fx))
    fx_off = 8 * S["fc0"]

    def fx_tuple() -> tuple:
        """The effects' parameters as the kernel's slots take them (read per call, as the Python runner does)."""
        out: list = []
        for e, kind in fx_params:
            if kind == "coulomb":
                out += (e.torque_nm, e.smoothing_rad_s, 0.0)
            else:
                out += (0.0, 0.0, e.coefficient_nms_rad)
        return tuple(out)

    # the same as generated arguments (fx_tuple's order): attribute loads, no call and no list per call
    fx_args = ", ".join(f"fxe{j}.torque_nm, fxe{j}.smoothing_rad_s, 0.0" if kind == "coulomb"
                        else f"0.0, 0.0, fxe{j}.coefficient_nms_rad" for j, (_, kind) in enumerate(fx_params))
    fx_line = f"fx_pack(R, fx_off, {fx_args})" if n_fx else "pass"

    code = {"F": "d", "I": "q", "B": "?7x"}
    assert S["keep"] == 2 * nbk and S["ilim1"] == nbk
    # per call in: both servo blocks + keep, eo1, eo2, l1, l2, hdt + p1, p2, w1, w2 (the plant's slots in order)
    plant_in = ["keep", "eo1", "eo2", "l1", "l2", "hdt", "p1", "p2", "w1", "w2"]
    assert [S[k] for k in plant_in] == list(range(2 * nbk, 2 * nbk + len(plant_in)))
    in_struct = struct.Struct("<" + "".join(code[k] for _, k, _ in block) * 2 + "?7x" + "d" * 9)
    plant_struct = struct.Struct("<?7x" + "d" * 9)  # the plant's inputs alone (the skip: servo slots as they are)
    plant_off = 8 * S["keep"]
    from sim_backends.kernel_gen import COLD_RW
    from sim_backends.whistle.servo import STATE_RW

    # read-write state out: the head of each block (read-only slots among it skipped); the "cold" slots
    # (kernel_gen.COLD_RW) only when the kernel's cold0/cold1 flag says one of them changed
    cold_attrs = {dict(STATE_RW)[loc] for loc in COLD_RW}
    n_rw_span = max(j for j, (_, _, w) in enumerate(block) if w) + 1
    rw_names = [a for a, _, w in block[:n_rw_span] if w and a not in cold_attrs]
    cold_idx = [j for j, (a, _, _) in enumerate(block) if a in cold_attrs]
    cold_names = [block[j][0] for j in range(cold_idx[0], cold_idx[-1] + 1) if block[j][0] in cold_attrs]
    cold_struct = struct.Struct("<" + f"{8 * cold_idx[0]}x" + "".join(
        code[block[j][1]] if block[j][0] in cold_attrs else "8x" for j in range(cold_idx[0], cold_idx[-1] + 1)))
    # the plant's outputs: p1 .. w2, a1 .. i2, out0, out1, the ring counters, the SF reset flags, the cold flags,
    # the SF-ring-changed flags
    out_names = ["p1", "p2", "w1", "w2", "a1", "a2", "i1", "i2", "out0", "out1", "vxw0", "vxw1", "sfw0", "sfw1",
                 "sfrst0", "sfrst1", "cold0", "cold1", "sfchg0", "sfchg1"]
    assert [S[k] for k in out_names] == list(range(S["p1"], S["p1"] + len(out_names)))
    out_fmt = "d" * 10 + "q" * 4 + "?7x" * 6
    out_off = 8 * S["p1"]
    # one unpack for all: servo 0's read-write span, skip to servo 1's, its span, skip to the plant's outputs
    rw_fmt = "".join(code[k] if w and a not in cold_attrs else "8x" for a, k, w in block[:n_rw_span])
    all_struct = struct.Struct("<" + rw_fmt + f"{8 * (nbk - n_rw_span)}x" + rw_fmt
                               + f"{out_off - 8 * (nbk + n_rw_span)}x" + out_fmt)
    assert all_struct.size == out_off + struct.calcsize("<" + out_fmt)
    # values a batch may store unchanged into the state must be floats to come back as the same type: the
    # read-write floats and the guarded read-only ones, the head of the block
    from sim_backends.kernel_gen import GUARDED_RO, GUARDED_RW

    n_guard = len(GUARDED_RW) + len(GUARDED_RO)
    guard_attrs = [a for a, _, _ in block[:n_guard]]
    assert all(k == "F" for _, k, _ in block[:n_guard])
    svs = (sv0, sv1) = (servos[0], servos[1])
    state = {"VB": np.zeros((2, 16), dtype=np.int64), "SB": np.zeros((2, 16))}
    cache_list: list = [None, None, None, None]  # vx_buf 0, 1, sf_buf 0, 1 the mirrors hold
    cache_k = [None, None]  # servo k at which the mirrors were last in step with the lists
    dummy_h = np.zeros((1, 8))
    own_heun = plant._heun
    kern = fk.kernel
    h_type = []  # numba's type of a history buffer the kernel's entry point takes (once known)

    def resolve_kern():
        """The compiled kernel's entry point (skips the dispatcher's typing of 7 arguments, ~0.3 us per call)
        once the dispatcher has compiled or loaded it for exactly our argument types; else the dispatcher."""
        import numba

        sig = tuple(numba.typeof(a) for a in (0, R, state["VB"], state["SB"], rows, dummy_h, 0))
        cres = kern.overloads.get(sig)
        if cres is None:
            return kern
        h_type[:] = [sig[5]]
        return cres.entry_point

    def buf_ok(buf) -> bool:
        """Whether the history buffer ``buf`` has the type the entry point was compiled for."""
        import numba

        return bool(h_type) and numba.typeof(buf) == h_type[0]
    pack_in = in_struct.pack_into
    # ring rows as memoryviews: slices -> lists, cheaply (VX rows 0, 1, SF rows 0, 1)
    mv = [memoryview(state["VB"][0]), memoryview(state["VB"][1]), memoryview(state["SB"][0]),
          memoryview(state["SB"][1])]

    def sync_rings() -> None:
        VB, SB = state["VB"], state["SB"]
        need_v = max(sv0.vx_n, sv1.vx_n)
        need_s = max(sv0.sf_n, sv1.sf_n)
        if need_v > VB.shape[1] or need_s > SB.shape[1]:
            VB = state["VB"] = np.zeros((2, max(need_v, VB.shape[1])), dtype=np.int64)
            SB = state["SB"] = np.zeros((2, max(need_s, SB.shape[1])))
            mv[:] = [memoryview(VB[0]), memoryview(VB[1]), memoryview(SB[0]), memoryview(SB[1])]
            cache_list[:] = [None] * 4
        for i in (0, 1):
            sv = svs[i]
            fresh = cache_k[i] == sv.k
            vb = sv.vx_buf
            if not (fresh and vb is cache_list[i]):
                VB[i, :len(vb)] = vb
                cache_list[i] = vb
            sb = sv.sf_buf
            if not (fresh and sb is cache_list[2 + i]):
                SB[i, :len(sb)] = sb
                cache_list[2 + i] = sb

    # the per-call marshalling as generated Python (attribute loads as pack_into's arguments, stores by tuple
    # unpacking into attributes: ~3x cheaper than attrgetter tuples and dict.update)
    loc_names = guard_attrs + ["vx_i", "sf_i", "vx_n", "sf_n"]  # loaded into locals first (used again after)

    def arg(i: int, a: str) -> str:
        return f"L{i}_{a}" if a in loc_names else f"sv{i}.{a}"

    ring_locals = ["vx_i", "sf_i", "vx_n", "sf_n"]
    ring_loads = "\n".join(f"L{i}_{a} = sv{i}.{a}" for i in (0, 1) for a in ring_locals)
    loads = "\n".join(f"L{i}_{a} = sv{i}.{a}" for i in (0, 1) for a in guard_attrs)
    guard = " and ".join(f"type(L{i}_{a}) is float" for i in (0, 1) for a in guard_attrs)
    pack_args = ", ".join(arg(i, a) for i in (0, 1) for a, _, _ in block)
    store = {i: ", ".join(f"sv{i}.{a}" for a in rw_names) for i in (0, 1)}
    cold_store = {i: ", ".join(f"sv{i}.{a}" for a in cold_names) for i in (0, 1)}
    verify = verify_enabled()
    scratch = np.zeros(fk.N_SLOTS)
    slot_names = [f"sv{i}.{a}" for i in (0, 1) for a, _, _ in block]

    def verify_skipped(keep, eo, load, dts, phi, om) -> None:
        """The skip's check (``RIG_SIM_JIT_VERIFY=1``): what a full pack would write equals the servo slots."""
        bad = []
        in_struct.pack_into(scratch, 0, *[getattr(sv, a) for sv in svs for a, _, _ in block], keep, eo[0], eo[1],
                            load[0], load[1], dts, phi[0], phi[1], om[0], om[1])
        diff = np.flatnonzero(scratch[:2 * nbk].view(np.int64) != R[:2 * nbk].view(np.int64))
        bad += [f"{slot_names[j]} (the runner holds {R[j]!r} as float64 bits)" for j in diff]
        bad += [f"sv{i}.{a} is {type(getattr(sv, a)).__name__}, not float" for i, sv in enumerate(svs)
                for a in guard_attrs if type(getattr(sv, a)) is not float]
        for i, sv in enumerate(svs):
            if cache_k[i] != sv.k:
                bad.append(f"sv{i}.k moved without the runner ({cache_k[i]} -> {sv.k})")
            if sv.vx_buf is not cache_list[i] or sv.vx_buf != state["VB"][i, :len(sv.vx_buf)].tolist():
                bad.append(f"sv{i}.vx_buf replaced or changed")
            if sv.sf_buf is not cache_list[2 + i] or sv.sf_buf != state["SB"][i, :len(sv.sf_buf)].tolist():
                bad.append(f"sv{i}.sf_buf replaced or changed")
        if bad:
            raise StaleServoState("the numba batch runner skipped re-reading servo state that changed since its "
                                  "last call: " + "; ".join(bad) + ". Whatever assigned these attributes must "
                                  "call Servo.touch() afterwards (see sim_backends.whistle.servo.Servo)")

    check = ("verify_skipped(keep, eo, load, dts, phi, om)" if verify else "pass")
    src = _RUN_TEMPLATE.format(loads=textwrap.indent(loads, " " * 12), guard=guard, pack_args=pack_args,
                               store0=store[0], store1=store[1], cold0=cold_store[0], cold1=cold_store[1],
                               cold_off1=8 * nbk, ring_loads=textwrap.indent(ring_loads, " " * 8),
                               verify=check, fx_pack=fx_line)
    ns = dict(pack_plant=plant_struct.pack_into, plant_off=plant_off, verify_skipped=verify_skipped, sv0=sv0, sv1=sv1, plant=plant, fx_list=fx_list, n_fx=n_fx, own_heun=own_heun, py_run=py_run,
              cache_k=cache_k, cache_list=cache_list, sync_rings=sync_rings, pack_in=pack_in, R=R,
              fx_pack=fx_struct.pack_into, fx_off=fx_off, state=state, kern_d=kern, rows=rows,
              resolve_kern=resolve_kern, buf_ok=buf_ok,
              dummy_h=dummy_h, unpack_all=all_struct.unpack_from, unpack_cold=cold_struct.unpack_from, mv=mv,
              _ring_back=_ring_back, currents=currents, svs=svs)
    ns.update({f"fxe{j}": e for j, (e, _) in enumerate(fx_params)})
    consts = dict(ns)
    exec(compile("def _make(" + ", ".join(ns) + "):\n  G0 = G1 = K0 = K1 = hbuf_ok = None\n"
                 "  VB = state['VB']\n  SB = state['SB']\n  mv0, mv1, mv2, mv3 = mv\n"
                 "  kern = kern_d\n" + src + "  return run\n",
                 "<sim_backends.jit_runner run>", "exec"), ns)
    run = ns["_make"](**consts)
    run.source = src
    run.jit = True
    run.python_runner = py_run
    run.kernel_arrays = state
    run.fx_tuple = fx_tuple
    run.verify = verify
    return run


_RUN_TEMPLATE = """\
  def run(n_req, dts):
    # G0, G1, K0, K1: the servos' gen and k right after this runner's last store (None: a full pack first)
    # kern: the dispatcher, then (resolved on a full pack) the compiled entry point; hbuf_ok: the history
    # buffer last checked to have the entry point's type
    # VB, SB, mv0 .. mv3: the ring arrays and their rows' memoryviews (sync_rings may replace them)
    nonlocal G0, G1, K0, K1, kern, hbuf_ok, VB, SB, mv0, mv1, mv2, mv3
    if (sv0.rec_on or sv1.rec_on or plant._backlash or plant._plant_fx is not fx_list or len(fx_list) != n_fx
            or plant._heun is not own_heun):
        return -1
    m = n_req  # min(n_req, steps to either BT timer's step - 1)
    b = sv0.bt_k - sv0.k - 1
    if b < m:
        m = b
    b = sv1.bt_k - sv1.k - 1
    if b < m:
        m = b
    if m <= 0:
        return 0
    hist = plant.history
    phi = plant.phi
    om = plant.omega
    eo = plant.enc_offset
    load = plant.load_torque_nm
    done = 0
    while done < m:
        chunk = m - done
{ring_loads}
        keep = bool(hist._readers)
        if sv0.gen == G0 and sv1.gen == G1 and sv0.k == K0 and sv1.k == K1:
            # nothing but this runner changed the servos since its last call: their slots in R are their state
            {verify}
            pack_plant(R, plant_off, keep, eo[0], eo[1], load[0], load[1], dts, phi[0], phi[1], om[0], om[1])
        else:
{loads}
            if not ({guard}):
                if done:
                    return done  # (the runtime runs one general step, then calls again)
                return py_run(n_req, dts)  # an int where the state holds floats: the Python runner keeps types
            if not (cache_k[0] == sv0.k and cache_k[1] == sv1.k and sv0.vx_buf is cache_list[0]
                    and sv1.vx_buf is cache_list[1] and sv0.sf_buf is cache_list[2] and sv1.sf_buf is cache_list[3]):
                sync_rings()
                VB = state["VB"]
                SB = state["SB"]
                mv0, mv1, mv2, mv3 = mv
            if kern is kern_d:
                kern = resolve_kern()
            pack_in(R, 0, {pack_args}, keep, eo[0], eo[1], load[0], load[1], dts, phi[0], phi[1], om[0], om[1])
        {fx_pack}
        if keep:
            with hist.lock:
                if hist._pend:
                    hist._flush()
                hn = hist.n
                lim_rows = hist._limit_rows
                if hn > lim_rows:
                    hist._trim()
                    hn = hist.n
                # stop right after the row that crosses the trim limit (as the Python paths trim)
                room = lim_rows + 1 - hn
                if chunk > room:
                    chunk = room
                hbuf = hist.buf
                if hn + chunk > len(hbuf):
                    hist.reserve(chunk)
                    hbuf = hist.buf
                if hbuf is hbuf_ok or buf_ok(hbuf):
                    hbuf_ok = hbuf
                    steps, fault_sv, fault_code, hw = kern(chunk, R, VB, SB, rows, hbuf, hn)
                else:
                    steps, fault_sv, fault_code, hw = kern_d(chunk, R, VB, SB, rows, hbuf, hn)
                hist.n = hw
                hist._pend_limit = hist._limit - hist.width * hw
                if hw > lim_rows:
                    hist._trim()
        else:
            steps, fault_sv, fault_code, hw = kern(chunk, R, VB, SB, rows, dummy_h, 0)
        ({store0},
         {store1},
         p1, p2, w1, w2, a1, a2, i1, i2, out0, out1, vxw0, vxw1, sfw0, sfw1, sfrst0, sfrst1, cold0, cold1, sfchg0,
         sfchg1) = unpack_all(R, 0)
        if cold0:
            ({cold0}) = unpack_cold(R, 0)
        if cold1:
            ({cold1}) = unpack_cold(R, {cold_off1})
        G0 = sv0.gen
        G1 = sv1.gen
        K0 = sv0.k
        K1 = sv1.k
        # the ring entries the kernel wrote, back into the servos' lists
        if vxw0:
            b = L0_vx_i + vxw0
            if b <= L0_vx_n:
                sv0.vx_buf[L0_vx_i:b] = mv0[L0_vx_i:b].tolist()
            else:
                _ring_back(sv0.vx_buf, VB[0], L0_vx_i, vxw0, L0_vx_n)
        if vxw1:
            b = L1_vx_i + vxw1
            if b <= L1_vx_n:
                sv1.vx_buf[L1_vx_i:b] = mv1[L1_vx_i:b].tolist()
            else:
                _ring_back(sv1.vx_buf, VB[1], L1_vx_i, vxw1, L1_vx_n)
        if sfrst0:
            sv0.sf_buf = cache_list[2] = [0.0] * L0_sf_n  # the template's `sfbuf = [0.0] * sfn`
        elif sfchg0:  # (writes that left every entry's bits as they were need no copy)
            b = L0_sf_i + sfw0
            if b <= L0_sf_n:
                sv0.sf_buf[L0_sf_i:b] = mv2[L0_sf_i:b].tolist()
            else:
                _ring_back(sv0.sf_buf, SB[0], L0_sf_i, sfw0, L0_sf_n)
        if sfrst1:
            sv1.sf_buf = cache_list[3] = [0.0] * L1_sf_n
        elif sfchg1:
            b = L1_sf_i + sfw1
            if b <= L1_sf_n:
                sv1.sf_buf[L1_sf_i:b] = mv3[L1_sf_i:b].tolist()
            else:
                _ring_back(sv1.sf_buf, SB[1], L1_sf_i, sfw1, L1_sf_n)
        cache_k[0] = K0
        cache_k[1] = K1
        phi[0] = p1
        phi[1] = p2
        om[0] = w1
        om[1] = w2
        if steps:
            acc = plant.acc
            acc[0] = a1
            acc[1] = a2
            cur = plant.current
            cur[0] = i1
            cur[1] = i2
            plant.k += steps
            currents[0] = i1
            currents[1] = i2
        done += steps
        if fault_sv >= 0:
            # the rest of the faulted step on the general path: Servo.fault, the other servo, the plant
            svs[fault_sv].fault(fault_code)
            if fault_sv == 0:
                out0 = 0.0
                out1 = sv1.step(plant.crank_angle_rad(1))
            else:
                out1 = 0.0
            currents[0] = out0
            currents[1] = out1
            plant.step(dts, currents)
            done += 1
    return m
"""
