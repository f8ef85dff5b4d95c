"""The simulated drive's real-time part, one instance per drive: encoder quantisation, speed measurement,
the motion profiler (PTP trapezoid, jog, stop, SF smoothing), the cascaded position-P / speed-PI loop with
feed-forwards, current limits and the loop-level faults (ER[2], ER[3], HL/LL).

Hot path: :meth:`Servo.step` runs at the loop rate for every drive, so it uses plain floats and cached
attributes only. Units: counts, counts/s and counts/s^2 in *drive* time (the drive's crystal), amperes.
Gains arrive already converted by ``scaling.py``.

The same loop also exists as source text (``STEP_TEMPLATE``, end of this module) for the coupled plant's fused
batch runner, which steps both servos and the plant in one loop with all state in locals; the two must be
changed together (tests/sim_core/test_batch_runner.py pins them bit for bit).
"""

from __future__ import annotations

import math

from drivers.elmo import codes

_floor = math.floor
_sqrt = math.sqrt

NEVER = 1 << 62

IDLE = 0
PTP = 1
JOG = 2
STOP = 3


class Servo:
    """Loop state of one drive. The interpreter sets modes, gains and limits; the runtime calls ``step``.

    ``gen`` counts changes of the state by anything but the loop itself: every method below except ``step``
    bumps it (:meth:`touch`), and so does the interpreter for every command it executes that is not a pure
    query. The numba batch runner (:mod:`sim_backends.jit_runner`) keeps both servos' state in its own array
    between calls and re-reads the attributes only when ``gen`` or ``k`` moved since its last call. **Code that
    assigns a servo attribute directly (a test poking ``tc``, ``vx_buf``, a limit, ...) must call**
    :meth:`touch` **afterwards**, or the runner goes on with the old value (``RIG_SIM_JIT_VERIFY=1`` checks
    this on every call and raises :class:`sim_backends.jit_runner.StaleServoState`). ``rec_on`` is exempt (the
    runner checks it on every call).
    """

    def __init__(self, counts_per_rev: int, loop_rate_hz: float, skew_ppm: float, vx_window: int,
                 current_tau_s: float = 0.0) -> None:
        self.gen = 0
        self.cpr_rad = counts_per_rev / (2.0 * math.pi)
        self.loop_rate_hz = float(loop_rate_hz)
        self.skew = float(skew_ppm) * 1e-6
        self.current_tau_s = float(current_tau_s)
        self.set_true_period(1.0 / self.loop_rate_hz)
        # measurement
        self.pos_offset = 0
        self.px = 0
        self.vx_n = int(vx_window)
        self.vx_buf = [0] * self.vx_n
        self.vx_i = 0
        self.vx = 0.0
        self.vx_scale = 1.0 / (self.vx_n * self.dt)
        # drive state
        self.motor_on = False
        self.um = codes.UM_POSITION
        self.mf = 0
        self.k = 0
        self.bt_k = NEVER
        self.bt_cb = _noop
        self.rec = None
        self.rec_on = False
        # loop
        self.i_cmd = 0.0
        self.current = 0.0
        self.integ = 0.0
        self.v_cmd = 0.0
        self.tc = 0.0
        self.kvp = self.kvi = self.kpp = self.ff1 = 0.0
        self.ff2 = 1.0
        # limits
        self.cl1 = 5.0
        self.pl1 = 10.0
        self.pl2 = 1.0
        self.i_lim = 10.0
        self.peak_used = 0.0
        self.current_limited = False
        self.er2 = 1e8
        self.er3 = 4e5
        self.hl2 = 6e5
        self.ll2 = -6e5
        self.hl3 = float(2**31 - 1)
        self.ll3 = float(-(2**31))
        self.stopped_by_limit = False
        # profiler
        self.mode = IDLE
        self.trap_done = False
        self.drain = 0
        self.p_trap = 0.0
        self.v_trap = 0.0
        self.target = 0.0
        self.spd = 1e5
        self.acc = 1e6
        self.dec = 1e6
        self.jv = 0.0
        self.sf_n = 1
        self.sf_buf = [0.0]
        self.sf_i = 0
        self.sf_sum = 0.0
        self.sf_inv = 1.0
        self.v_ref = 0.0
        self.a_ref = 0.0
        self.p_ref = 0.0

    def touch(self) -> None:
        """Note that the state changed outside :meth:`step` (see the class doc): bumps ``gen``."""
        self.gen += 1

    # ------------------------------------------------------------------ configuration
    def set_true_period(self, period_true_s: float) -> None:
        """The runtime's step in true time; the drive's step is that times (1 + skew)."""
        self.gen += 1
        self.dt = period_true_s * (1.0 + self.skew)
        self.inv_dt = 1.0 / self.dt
        self.lag_a = 0.0 if self.current_tau_s <= 0 else 1.0 - math.exp(-period_true_s / self.current_tau_s)
        if hasattr(self, "vx_n"):
            self.vx_scale = 1.0 / (self.vx_n * self.dt)

    def init_position(self, angle_rad: float) -> None:
        """Read the encoder once without stepping (at start-up), so VX starts at 0."""
        self.gen += 1
        self.px = _floor(angle_rad * self.cpr_rad) + self.pos_offset
        self.vx_buf = [self.px] * self.vx_n
        self.p_ref = self.p_trap = self.target = float(self.px)

    def set_gains(self, kvp: float, wi: float, kpp: float, ff1: float, ff2: float) -> None:
        self.gen += 1
        self.kvp = kvp
        self.kvi = kvp * wi
        self.kpp = kpp
        self.ff1 = ff1
        self.ff2 = ff2

    def set_current_limits(self, cl1: float, pl1: float, pl2: float) -> None:
        self.gen += 1
        self.cl1 = cl1
        self.pl1 = max(pl1, cl1)
        self.pl2 = pl2
        self.i_lim = self.cl1 if self.peak_used >= self.pl2 and self.peak_used > 0 else self.pl1

    def set_smoothing(self, sf_ms: int) -> None:
        self.gen += 1
        n = max(1, int(round(sf_ms * 1e-3 * self.loop_rate_hz)))
        self.sf_n = n
        self.sf_buf = [self.v_trap] * n
        self.sf_i = 0
        self.sf_sum = self.v_trap * n
        self.sf_inv = 1.0 / n

    # ------------------------------------------------------------------ commands
    @property
    def moving(self) -> bool:
        return self.motor_on and self.mode != IDLE

    def enable(self) -> None:
        self.gen += 1
        self.motor_on = True
        self.mf = 0
        self.stopped_by_limit = False
        self._reset_loop()

    def disable(self) -> None:
        self.gen += 1
        self.motor_on = False
        self._reset_loop()
        self.tc = 0.0

    def fault(self, mf_bits: int) -> None:
        self.gen += 1
        self.mf |= int(mf_bits)
        self.disable()

    def _reset_loop(self) -> None:
        self.gen += 1
        self.mode = IDLE
        self.trap_done = False
        self.p_ref = self.p_trap = self.target = float(self.px)
        self.v_trap = self.v_ref = self.a_ref = self.v_cmd = 0.0
        self.sf_buf = [0.0] * self.sf_n
        self.sf_sum = 0.0
        self.sf_i = 0
        self.integ = 0.0
        self.i_cmd = self.current = 0.0
        self.peak_used = 0.0
        self.i_lim = self.pl1
        self.current_limited = False

    def start_ptp(self, target: int, spd: float, acc: float, dec: float) -> None:
        self.gen += 1
        self.target = float(target)
        self.spd = float(spd)
        self.acc = float(acc)
        self.dec = float(dec)
        self.mode = PTP
        self.trap_done = False
        self.stopped_by_limit = False

    def start_jog(self, jv: float, acc: float, dec: float) -> None:
        self.gen += 1
        self.jv = float(jv)
        self.acc = float(acc)
        self.dec = float(dec)
        self.mode = JOG
        self.trap_done = False
        self.stopped_by_limit = False

    def stop(self, sd: float) -> None:
        self.gen += 1
        if self.mode == IDLE:
            return
        if not self.trap_done:
            self.dec = float(sd)
            self.mode = STOP

    def set_position(self, new_px: int) -> None:
        """PX=...: shift the position scale (and every reference with it) so nothing moves."""
        self.gen += 1
        delta = int(new_px) - self.px
        self.pos_offset += delta
        self.px += delta
        self.vx_buf = [v + delta for v in self.vx_buf]
        self.p_ref += delta
        self.p_trap += delta
        self.target += delta

    # ------------------------------------------------------------------ the loop
    def step(self, angle_rad: float) -> float:
        """One loop sample: read the encoder, run profiler and loops; returns the motor current (A)."""
        px = _floor(angle_rad * self.cpr_rad) + self.pos_offset
        dpx = px - self.px
        self.px = px
        buf = self.vx_buf
        i = self.vx_i
        vx = (px - buf[i]) * self.vx_scale
        buf[i] = px
        i += 1
        self.vx_i = 0 if i == self.vx_n else i
        self.vx = vx
        k = self.k = self.k + 1
        if k >= self.bt_k:
            self.bt_k = NEVER
            self.bt_cb()
        if not self.motor_on:
            if self.rec_on:
                self.rec.tick(self)
            return 0.0
        um = self.um
        if um == 1:
            i_cmd = self.tc
            di = 0.0
        else:
            dt = self.dt
            if self.mode:
                self._profile(dt)
                if (px > self.hl3 and self.v_ref > 0.0) or (px < self.ll3 and self.v_ref < 0.0):
                    if self.mode != STOP:
                        self.stop(self._sd)
                        self.stopped_by_limit = True
            if um == 5:
                e_p = self.p_ref - px
                if e_p > self.er3 or e_p < -self.er3:
                    self.fault(codes.MF_POSITION_ERROR)
                    return 0.0
                v_cmd = self.kpp * e_p + self.ff2 * self.v_ref
            else:
                v_cmd = self.v_ref
            self.v_cmd = v_cmd
            ev = v_cmd - vx
            if ev > self.er2 or ev < -self.er2:
                self.fault(codes.MF_SPEED_ERROR)
                return 0.0
            if vx > self.hl2 or vx < self.ll2:
                self.stopped_by_limit = True
                self.fault(codes.MF_SPEED_ERROR)
                return 0.0
            di = self.kvi * (v_cmd * dt - dpx)
            i_cmd = self.kvp * (v_cmd - dpx * self.inv_dt) + self.integ + di + self.ff1 * self.a_ref
        lim = self.i_lim
        if i_cmd > lim:
            i_cmd = lim
            self.current_limited = True
            if di < 0.0:
                self.integ += di
        elif i_cmd < -lim:
            i_cmd = -lim
            self.current_limited = True
            if di > 0.0:
                self.integ += di
        else:
            self.current_limited = False
            self.integ += di
        if i_cmd > self.cl1 or i_cmd < -self.cl1:
            pu = self.peak_used = self.peak_used + self.dt
            if pu >= self.pl2:
                self.i_lim = self.cl1
        elif self.peak_used > 0.0:
            pu = self.peak_used = self.peak_used - self.dt
            if pu <= 0.0:
                self.peak_used = 0.0
                self.i_lim = self.pl1
        self.i_cmd = i_cmd
        if self.lag_a:
            cur = self.current = self.current + (i_cmd - self.current) * self.lag_a
        else:
            cur = self.current = i_cmd
        if self.rec_on:
            self.rec.tick(self)
        return cur

    _sd = 1e7  # stop deceleration used by the position limits (set by the interpreter from SD)

    def _profile(self, dt: float) -> None:
        mode = self.mode
        if self.trap_done:
            v = 0.0
        elif mode == PTP:
            p = self.p_trap
            v = self.v_trap
            rem = self.target - p
            s = 1.0 if rem >= 0.0 else -1.0
            rem *= s
            vs = v * s
            if vs < 0.0:  # moving away from the target: brake first
                vs += self.dec * dt
                if vs > 0.0:
                    vs = 0.0
                self.p_trap = p + s * vs * dt
                v = s * vs
            else:
                vn = vs + self.acc * dt
                if vn > self.spd:
                    vn = vs - self.dec * dt
                    if vn < self.spd:
                        vn = self.spd
                vb = _sqrt(2.0 * self.dec * rem)
                if vn > vb:
                    # follow the braking curve; braking harder than 1.5 x DC is refused (then it overshoots
                    # and comes back), the 0.5 x DC margin absorbs the curve's discretisation
                    lo = vs - 1.5 * self.dec * dt
                    vn = vb if vb > lo else lo
                step = vn * dt
                if step >= rem and vn <= 2.0 * self.dec * dt + 1e-9:
                    self.p_trap = self.target
                    v = 0.0
                    self._trap_finished()
                else:
                    self.p_trap = p + s * step
                    v = s * vn
            self.v_trap = v
        else:
            v = self.v_trap
            vt = self.jv if mode == JOG else 0.0
            if v < vt:
                v += (self.acc if v >= 0.0 else self.dec) * dt
                if v > vt:
                    v = vt
            elif v > vt:
                v -= (self.acc if v <= 0.0 else self.dec) * dt
                if v < vt:
                    v = vt
            self.p_trap += v * dt
            self.v_trap = v
            if v == 0.0 and vt == 0.0:
                self._trap_finished()
        n = self.sf_n
        if n > 1:
            j = self.sf_i
            sbuf = self.sf_buf
            ssum = self.sf_sum + v - sbuf[j]
            sbuf[j] = v
            j += 1
            self.sf_i = 0 if j == n else j
            self.sf_sum = ssum
            vs = ssum * self.sf_inv
        else:
            vs = v
        self.a_ref = (vs - self.v_ref) * self.inv_dt
        self.v_ref = vs
        self.p_ref += vs * dt
        if self.trap_done:
            self.drain -= 1
            if self.drain <= 0:
                self.mode = IDLE
                self.trap_done = False
                self.p_ref = self.p_trap
                self.v_ref = self.a_ref = self.v_trap = 0.0
                self.sf_buf = [0.0] * n
                self.sf_sum = 0.0
                self.sf_i = 0

    def _trap_finished(self) -> None:
        self.trap_done = True
        self.drain = self.sf_n


def _noop() -> None:
    pass


# ---------------------------------------------------------------------------------------------- fused batches
# The same loop as :meth:`Servo.step` (with :meth:`Servo._profile` inlined), written once as source text with
# ``@`` for the servo's index, so a batch runner (``sim_backends.coupled.make_batch_runner``) can step several
# servos and the plant in one Python loop with every servo's state in local variables: no attribute access,
# no method call per step. Same operations in the same order, so the results are bit-identical (pinned by
# tests/sim_core/test_batch_runner.py). Any change to ``step``/``_profile`` must be made here too.
# Not covered here (the runner falls back to ``Servo.step`` for that step or batch): the BT timer callback
# and the recorder.

STATE_RW = (
    # (local, attribute): state the loop changes; loaded before a batch, stored after it
    ("px", "px"), ("vi", "vx_i"), ("vx", "vx"), ("k", "k"), ("integ", "integ"), ("vcmd", "v_cmd"),
    ("ilim", "i_lim"), ("pu", "peak_used"), ("clim", "current_limited"), ("icmd", "i_cmd"), ("cur", "current"),
    ("mode", "mode"), ("trap", "trap_done"), ("drain", "drain"), ("ptrap", "p_trap"), ("vtrap", "v_trap"),
    ("sfi", "sf_i"), ("sfsum", "sf_sum"), ("sfbuf", "sf_buf"), ("vref", "v_ref"), ("aref", "a_ref"),
    ("pref", "p_ref"), ("dec", "dec"), ("sbl", "stopped_by_limit"),
)
STATE_RO = (
    # (local, attribute): read only while stepping (changed by the interpreter between batches)
    ("cpr", "cpr_rad"), ("off", "pos_offset"), ("vbuf", "vx_buf"), ("vn", "vx_n"), ("vsc", "vx_scale"),
    ("btk", "bt_k"), ("on", "motor_on"), ("um", "um"), ("tc", "tc"), ("dt", "dt"), ("idt", "inv_dt"),
    ("hl3", "hl3"), ("ll3", "ll3"), ("sd", "_sd"), ("er3", "er3"), ("er2", "er2"), ("hl2", "hl2"), ("ll2", "ll2"),
    ("kpp", "kpp"), ("ff2", "ff2"), ("kvi", "kvi"), ("kvp", "kvp"), ("ff1", "ff1"), ("cl1", "cl1"), ("pl1", "pl1"),
    ("pl2", "pl2"), ("lag", "lag_a"), ("tgt", "target"), ("spd", "spd"), ("acc", "acc"), ("jv", "jv"),
    ("sfn", "sf_n"), ("sfinv", "sf_inv"),
)


def load_source(i: int) -> str:
    """Statements binding servo ``i``'s state to locals (``sv{i}`` must name the servo)."""
    derived = (f"ner3{i} = -er3{i}", f"ner2{i} = -er2{i}", f"ncl1{i} = -cl1{i}")
    return "\n".join([f"{loc}{i} = sv{i}.{attr}" for loc, attr in STATE_RW + STATE_RO] + list(derived))


def store_source(i: int) -> str:
    """Statements writing servo ``i``'s changed state back."""
    return "\n".join(f"sv{i}.{attr} = {loc}{i}" for loc, attr in STATE_RW)


STEP_TEMPLATE = """\
px = _floor(ang@ * cpr@) + off@
dpx = px - px@
px@ = px
vx@ = (px - vbuf@[vi@]) * vsc@
vbuf@[vi@] = px
vi@ += 1
if vi@ == vn@:
    vi@ = 0
k@ += 1
if not on@:
    out@ = 0.0
else:
    flt = 0
    if um@ == 1:
        i_cmd = tc@
        di = 0.0
    else:
        if mode@:
            if trap@:
                v = 0.0
            elif mode@ == 1:
                p = ptrap@
                v = vtrap@
                rem = tgt@ - p
                s = 1.0 if rem >= 0.0 else -1.0
                rem *= s
                vs = v * s
                if vs < 0.0:
                    vs += dec@ * dt@
                    if vs > 0.0:
                        vs = 0.0
                    ptrap@ = p + s * vs * dt@
                    v = s * vs
                else:
                    vn_ = vs + acc@ * dt@
                    if vn_ > spd@:
                        vn_ = vs - dec@ * dt@
                        if vn_ < spd@:
                            vn_ = spd@
                    vb = _sqrt(2.0 * dec@ * rem)
                    if vn_ > vb:
                        lo = vs - 1.5 * dec@ * dt@
                        vn_ = vb if vb > lo else lo
                    stp = vn_ * dt@
                    if stp >= rem and vn_ <= 2.0 * dec@ * dt@ + 1e-9:
                        ptrap@ = tgt@
                        v = 0.0
                        trap@ = True
                        drain@ = sfn@
                    else:
                        ptrap@ = p + s * stp
                        v = s * vn_
                vtrap@ = v
            else:
                v = vtrap@
                vt = jv@ if mode@ == 2 else 0.0
                if v < vt:
                    v += (acc@ if v >= 0.0 else dec@) * dt@
                    if v > vt:
                        v = vt
                elif v > vt:
                    v -= (acc@ if v <= 0.0 else dec@) * dt@
                    if v < vt:
                        v = vt
                ptrap@ += v * dt@
                vtrap@ = v
                if v == 0.0 and vt == 0.0:
                    trap@ = True
                    drain@ = sfn@
            if sfn@ > 1:
                j = sfi@
                ssum = sfsum@ + v - sfbuf@[j]
                sfbuf@[j] = v
                j += 1
                sfi@ = 0 if j == sfn@ else j
                sfsum@ = ssum
                vs = ssum * sfinv@
            else:
                vs = v
            aref@ = (vs - vref@) * idt@
            vref@ = vs
            pref@ += vs * dt@
            if trap@:
                drain@ -= 1
                if drain@ <= 0:
                    mode@ = 0
                    trap@ = False
                    pref@ = ptrap@
                    vref@ = aref@ = vtrap@ = 0.0
                    sfbuf@ = [0.0] * sfn@
                    sfsum@ = 0.0
                    sfi@ = 0
            if (px > hl3@ and vref@ > 0.0) or (px < ll3@ and vref@ < 0.0):
                if mode@ != 3:
                    if mode@ != 0 and not trap@:
                        dec@ = float(sd@)
                        mode@ = 3
                    sbl@ = True
        if um@ == 5:
            e_p = pref@ - px
            if e_p > er3@ or e_p < ner3@:
                flt = MF_POSITION_ERROR
            else:
                v_cmd = kpp@ * e_p + ff2@ * vref@
        else:
            v_cmd = vref@
        if not flt:
            vcmd@ = v_cmd
            ev = v_cmd - vx@
            if ev > er2@ or ev < ner2@:
                flt = MF_SPEED_ERROR
            elif vx@ > hl2@ or vx@ < ll2@:
                sbl@ = True
                flt = MF_SPEED_ERROR
            else:
                di = kvi@ * (v_cmd * dt@ - dpx)
                i_cmd = kvp@ * (v_cmd - dpx * idt@) + integ@ + di + ff1@ * aref@
    if flt:
        # a loop fault: the servo's own fault() (motor off, loop reset), then its state again
        {store}
        sv@.fault(flt)
        {load}
        out@ = 0.0
    else:
        lim = ilim@
        if i_cmd > lim:
            i_cmd = lim
            clim@ = True
            if di < 0.0:
                integ@ += di
        elif i_cmd < -lim:
            i_cmd = -lim
            clim@ = True
            if di > 0.0:
                integ@ += di
        else:
            clim@ = False
            integ@ += di
        if i_cmd > cl1@ or i_cmd < ncl1@:
            pu@ = pu@ + dt@
            if pu@ >= pl2@:
                ilim@ = cl1@
        elif pu@ > 0.0:
            pu@ = pu@ - dt@
            if pu@ <= 0.0:
                pu@ = 0.0
                ilim@ = pl1@
        icmd@ = i_cmd
        if lag@:
            cur@ = cur@ + (i_cmd - cur@) * lag@
        else:
            cur@ = i_cmd
        out@ = cur@
"""


def step_source(i: int) -> str:
    """Servo ``i``'s loop step on locals: reads ``ang{i}`` (encoder angle, rad), sets ``out{i}`` (current, A)."""
    import textwrap

    ind = " " * 8
    body = STEP_TEMPLATE.replace("{store}", textwrap.indent(store_source(i), ind).lstrip())
    body = body.replace("{load}", textwrap.indent(load_source(i), ind).lstrip())
    return body.replace("@", str(i))
