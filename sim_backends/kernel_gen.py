"""Generator of :mod:`sim_backends.fused_kernel`, the numba-compiled batch runner's kernel.

The kernel is rendered from the same source texts as the Python batch runner
(:func:`sim_backends.coupled.make_batch_runner`): the servo loop ``STEP_TEMPLATE`` with its state lists
``STATE_RW``/``STATE_RO`` (:mod:`sim_backends.whistle.servo`), the plant's Heun step ``HEUN_SOURCE`` (with
``_lookup``'s table look-ups) and the friction effects' step lines ``FX_STEP`` (:mod:`sim_backends.coupled`).
Only the state's home changes: instead of attributes loaded into Python locals, numba locals loaded from (and
stored back to) one float64 array ``R`` of 8-byte slots (ints and bools in the same slots viewed as int64; both
servos and the plant: :func:`layout`) and the ring buffers as rows of ``VB`` (encoder samples for VX) and ``SB``
(SF smoothing window). The few textual
rewrites (:data:`REWRITES`) are each checked to match exactly once, so a template change that breaks one fails
the generation instead of compiling something else.

numba caches compiled code on disk only for functions defined in a real file, so the kernel is checked in::

    python -m sim_backends.kernel_gen          # rewrite sim_backends/fused_kernel.py
    python -m sim_backends.kernel_gen --check  # exit 1 if the checked-in file is stale

tests/sim_core/test_jit_runner.py pins that regenerating gives exactly the checked-in text, and at run time
:mod:`sim_backends.jit_runner` compares :func:`source_digest` with the module's ``SOURCE_DIGEST`` (stale ->
the Python runner).
"""

from __future__ import annotations

import hashlib
import re
import sys
import textwrap
from pathlib import Path

KERNEL_PATH = Path(__file__).with_name("fused_kernel.py")

# the type of each servo state local (STATE_RW + STATE_RO); every name must be classified (pinned by a test
# against a fresh Servo's attribute types)
INT_LOCALS = ("px", "vi", "k", "mode", "drain", "sfi", "off", "vn", "btk", "um", "sfn")
BOOL_LOCALS = ("clim", "trap", "sbl", "on")
LIST_LOCALS = {"vbuf": "VB", "sfbuf": "SB"}  # ring buffers: rows of these kernel arrays
NFX_MAX = 4
"""Plant effect slots of the kernel (Coulomb or viscous friction, in list order); more -> the Python runner."""

FX_KIND = {"coulomb": 1, "viscous": 2}
GUARDED_RW = ("ilim", "icmd", "cur", "ptrap")
GUARDED_RO = ("cl1", "pl1", "tc", "tgt", "jv")
"""Floats a batch may copy unchanged into the state (``ilim = cl1``, ``icmd = tc``, ``ptrap = tgt``, ...), and
those state floats: placed first in a servo's block, so the runner checks they are floats (else it runs the
Python runner, which keeps an int an int) in one slice."""
COLD_RW = ("ilim", "pu", "mode", "trap", "drain", "dec", "sbl", "clim", "vtrap")
"""Read-write state that changes on few steps (the current limit and its budget, the profiler's mode, drain and
plateau speed; on ~5 % of the sweep's calls, counted): the kernel reports per servo (``cold0``/``cold1``) whether any of these
slots' bits changed, and the runner stores them back into the attributes only then (the others always)."""
# plant slots after the two servo blocks: inputs packed per call, outputs unpacked per call, then constants
PLANT_IN = (("keep", "B"), ("eo1", "F"), ("eo2", "F"), ("l1", "F"), ("l2", "F"), ("hdt", "F"))
PLANT_OUT = (("p1", "F"), ("p2", "F"), ("w1", "F"), ("w2", "F"), ("a1", "F"), ("a2", "F"), ("i1", "F"),
             ("i2", "F"), ("out0", "F"), ("out1", "F"), ("vxw0", "I"), ("vxw1", "I"), ("sfw0", "I"), ("sfw1", "I"),
             ("sfrst0", "B"), ("sfrst1", "B"), ("cold0", "B"), ("cold1", "B"), ("sfchg0", "B"), ("sfchg1", "B"))
PLANT_CONST = (("phi0", "F"), ("inv_h", "F"), ("kti", "F"), ("kt", "F"), ("dtp", "F"), ("dd", "F"), ("poff", "F"),
               ("n", "I"))
FX_PARAMS = ("fc", "ws", "vc")  # per effect slot, read per call (floats, contiguous)
FX_CONST = (("fxk", "I"), ("ax1_", "B"), ("ax2_", "B"))  # per effect slot, set when the runner is built
STRUCT_CODE = {"F": "d", "I": "q", "B": "?7x"}
"""Every slot is 8 bytes of one float64 array ``R`` (the kernel views it as int64 too): floats as doubles,
ints as int64, bools as int64 0/1 -- ``struct`` code ``?7x`` (little-endian) reads and writes them as bools."""


def servo_layout() -> list[tuple[str, str, str, bool]]:
    """One servo's block: (local, attribute, kind F/I/B, read-write) in slot order -- read-write floats, the
    guarded read-only floats, read-write ints, read-write bools, then the other read-only state."""
    from sim_backends.whistle.servo import STATE_RO, STATE_RW

    def kind(loc: str) -> str:
        return "I" if loc in INT_LOCALS else "B" if loc in BOOL_LOCALS else "F"

    rw = [(loc, attr, kind(loc), True) for loc, attr in STATE_RW if loc not in LIST_LOCALS]
    ro = [(loc, attr, kind(loc), False) for loc, attr in STATE_RO if loc not in LIST_LOCALS]
    guarded = [next(e for e in rw if e[0] == g) for g in GUARDED_RW] + [next(e for e in ro if e[0] == g)
                                                                         for g in GUARDED_RO]
    head = guarded + [e for e in rw if e[2] == "F" and e not in guarded]
    rest_rw = [e for e in rw if e[2] == "I"] + [e for e in rw if e[2] == "B"]
    rest_ro = [e for e in ro if e not in guarded]
    assert all(e[2] == "F" for e in guarded)
    return head + rest_rw + rest_ro


def layout() -> dict:
    """Slot of every kernel local (``{name: (slot, kind)}``): servo state as ``loc0``/``loc1``, then the plant's
    and the effect slots' names (``fc0``, ``fxk0``, ...)."""
    block = servo_layout()
    out: dict = {}
    for i in (0, 1):
        for loc, _, kind, _ in block:
            out[f"{loc}{i}"] = (len(out), kind)
    for name, kind in PLANT_IN + PLANT_OUT + PLANT_CONST:
        out[name] = (len(out), kind)
    for j in range(NFX_MAX):
        for nm in FX_PARAMS:
            out[f"{nm}{j}"] = (len(out), "F")
    for j in range(NFX_MAX):
        for nm, kind in FX_CONST:
            out[f"{nm}{j}"] = (len(out), kind)
    return out


def _rewrite(src: str, old: str, new: str, what: str) -> str:
    n = src.count(old)
    if n != 1:
        raise RuntimeError(f"kernel_gen: {what}: expected exactly one {old!r} in the template, found {n}; "
                           "update sim_backends/kernel_gen.py together with the template")
    return src.replace(old, new)


REWRITES = (
    # (old, new, why): servo template (``@`` = the servo's index)
    ("vbuf@[vi@] = px\n", "vbuf@[vi@] = px\nvxw@ += 1\n", "count the VX ring's writes (Python writes them back)"),
    ("                sfbuf@[j] = v\n",
     "                sfold = sfbits@[j]\n                sfbuf@[j] = v\n                sfw@ += 1\n"
     "                if sfbits@[j] != sfold:\n                    sfchg@ = True\n",
     "count the SF ring's writes, and note whether one changed an entry's bits (else Python skips the copy)"),
    ("                    sfbuf@ = [0.0] * sfn@\n",
     "                    sfbuf@[:sfn@] = 0.0\n                    sfrst@ = True\n",
     "SF drain reset: zero the ring in place (Python gives the servo a new zeroed list)"),
    ("        {store}\n        sv@.fault(flt)\n        {load}\n",
     "        fault_sv = @\n        fault_code = flt\n        break\n",
     "a loop fault: stop here; Python stores the state, calls Servo.fault and finishes the step"),
)

_ROW_RE = re.compile(r"^\((?P<names>[\w, ]+)\) = rows\[k % n\]$", re.MULTILINE)


def _heun_source() -> str:
    from sim_backends.coupled import HEUN_SOURCE

    def unpack(m: re.Match) -> str:
        names = [s.strip() for s in m.group("names").split(",")]
        return "r_ = rows[k % n]\n" + "\n".join(f"{nm} = r_[{c}]" for c, nm in enumerate(names))

    src, count = _ROW_RE.subn(unpack, HEUN_SOURCE)
    if count != 4:
        raise RuntimeError(f"kernel_gen: expected 4 table look-ups in HEUN_SOURCE, found {count}")
    return src


def _step_source(i: int) -> str:
    from sim_backends.whistle.servo import STEP_TEMPLATE

    src = STEP_TEMPLATE
    for old, new, why in REWRITES:
        src = _rewrite(src, old, new, why)
    return src.replace("@", str(i))


def _fx_source() -> str:
    from sim_backends.coupled import FX_STEP

    lines = []
    for j in range(NFX_MAX):
        for kind, code in FX_KIND.items():
            lines.append(f"{'if' if code == 1 else 'elif'} fxk{j} == {code}:")
            lines += ["    " + s.format(j=j) for s in FX_STEP[kind]]
    return "\n".join(lines)


def source_digest() -> str:
    """SHA-256 of every input of the kernel's text (the templates, the state lists, the rewrites, this layout)."""
    from sim_backends.coupled import FX_STEP, HEUN_SOURCE
    from sim_backends.whistle.servo import STATE_RO, STATE_RW, STEP_TEMPLATE

    parts = [STEP_TEMPLATE, HEUN_SOURCE, repr(STATE_RW), repr(STATE_RO), repr(sorted(FX_STEP.items())),
             repr(REWRITES), repr(layout()), repr(servo_layout()),
             repr((INT_LOCALS, BOOL_LOCALS, LIST_LOCALS, NFX_MAX, FX_KIND, STRUCT_CODE, GUARDED_RW, GUARDED_RO, COLD_RW)),
             _TEMPLATE]
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()


_TEMPLATE = '''\
# generated by sim_backends/kernel_gen.py (python -m sim_backends.kernel_gen); do not edit.
# From sim_backends.whistle.servo.STEP_TEMPLATE and sim_backends.coupled.HEUN_SOURCE / FX_STEP: the fused batch
# runner's loop with its state in one numpy array, compiled by numba (sim_backends/jit_runner.py wraps it).
"""The numba kernel of the fused batch runner (generated; see :mod:`sim_backends.kernel_gen`)."""

import math

import numba
import numpy as np

SOURCE_DIGEST = "{digest}"
SERVO_BLOCK = {servo_block}
"""One servo's slots: (attribute, kind F/I/B, read-write); servo 1's block follows servo 0's."""
SLOTS = {slots}
"""Slot of every name the runner marshals (servo state ``loc0``/``loc1``, plant, effect slots)."""
N_SLOTS = {n_slots}
NFX_MAX = {nfx}
FX_KIND = {fx_kind}

MF_POSITION_ERROR = {mf_pos}
MF_SPEED_ERROR = {mf_spd}
_floor = math.floor
_sqrt = math.sqrt
_tanh = math.tanh
floor = math.floor


@numba.njit(cache=True, error_model="python")
def kernel(n_req, R, VB, SB, rows, H, hw):
    """Up to ``n_req`` loop steps of both servos and the plant, the state in ``R`` (float64; ints and bools in
    the same slots viewed as int64), the VX/SF rings in ``VB``/``SB``, history rows into ``H`` from row ``hw``
    on. Returns (steps done, faulted servo or -1, its MF bits, next history row); the state is stored back in
    place (on a fault: as at the fault, in the middle of that step)."""
    I = R.view(np.int64)
{load}
    if vn0 > VB.shape[1] or vn1 > VB.shape[1] or sfn0 > SB.shape[1] or sfn1 > SB.shape[1]:
        raise ValueError("fused kernel: ring buffer arrays smaller than vx_n / sf_n")
    if keep and hw + n_req > H.shape[0]:
        raise ValueError("fused kernel: history buffer too small for n_req rows")
    vbuf0 = VB[0]
    vbuf1 = VB[1]
    sfbuf0 = SB[0]
    sfbits0 = SB[0].view(np.int64)
    sfbits1 = SB[1].view(np.int64)
    sfbuf1 = SB[1]
    vxw0 = 0
    vxw1 = 0
    sfw0 = 0
    sfw1 = 0
    sfrst0 = False
    sfrst1 = False
    sfchg0 = False
    sfchg1 = False
    fault_sv = -1
    fault_code = 0
    flt = 0
    i_cmd = 0.0
    di = 0.0
    v_cmd = 0.0
    v = 0.0
    vs = 0.0
    out0 = 0.0
    out1 = 0.0
    a1 = 0.0
    a2 = 0.0
    i1 = 0.0
    i2 = 0.0
    done = 0
    for _ in range(n_req):
        ang0 = p1 + eo1
        ang1 = p2 + eo2
{step0}
{step1}
        i1 = out0
        i2 = out1
        q1 = l1
        q2 = l2
{fx}
{heun}
        if keep:
            H[hw, 0] = p1
            H[hw, 1] = p2
            H[hw, 2] = w1
            H[hw, 3] = w2
            H[hw, 4] = a1
            H[hw, 5] = a2
            H[hw, 6] = i1
            H[hw, 7] = i2
            hw += 1
        p1 = np1
        p2 = np2
        w1 = nw1
        w2 = nw2
        done += 1
{store}
    return done, fault_sv, fault_code, hw
'''


def _load_line(name: str, slot: int, kind: str) -> str:
    return {"F": f"{name} = R[{slot}]", "I": f"{name} = I[{slot}]", "B": f"{name} = I[{slot}] != 0"}[kind]


def _store_line(name: str, slot: int, kind: str) -> str:
    return {"F": f"R[{slot}] = {name}", "I": f"I[{slot}] = {name}", "B": f"I[{slot}] = 1 if {name} else 0"}[kind]


def render() -> str:
    """The text of :mod:`sim_backends.fused_kernel`."""
    import pprint

    from drivers.elmo import codes
    from sim_backends.whistle.servo import load_source

    block = servo_layout()
    slots = layout()
    out_names = {n for n, _ in PLANT_OUT}
    load = [_load_line(n, s_, k) for n, (s_, k) in slots.items() if n not in out_names or n in ("p1", "p2", "w1",
                                                                                               "w2")]
    for i in (0, 1):  # the derived locals of load_source (negated limits)
        load += [ln for ln in load_source(i).split("\n") if f"sv{i}." not in ln]
    rw = {f"{loc}{i}" for loc, _, _, w in block if w for i in (0, 1)}
    cold = {i: [f"{loc}{i}" for loc in COLD_RW] for i in (0, 1)}
    assert all(n in rw for i in (0, 1) for n in cold[i]), "COLD_RW names read-write servo state"
    # the cold slots' bits as loaded (int64), compared after the store
    load += [f"c_{n} = I[{slots[n][0]}]" for i in (0, 1) for n in cold[i]]
    flags = {"cold0", "cold1"}
    store = [_store_line(n, s_, k) for n, (s_, k) in slots.items() if (n in rw or n in out_names) and n not in flags]
    for i in (0, 1):
        store.append(f"cold{i} = " + " or ".join(f"I[{slots[n][0]}] != c_{n}" for n in cold[i]))
        store.append(_store_line(f"cold{i}", *slots[f"cold{i}"]))
    fmt = dict(
        digest=source_digest(), servo_block=pprint.pformat(tuple((a, k, w) for _, a, k, w in block), width=110),
        slots=pprint.pformat({n: s_ for n, (s_, _) in slots.items()}, width=110, sort_dicts=False),
        n_slots=len(slots), nfx=NFX_MAX, fx_kind=repr(FX_KIND),
        mf_pos=int(codes.MF_POSITION_ERROR), mf_spd=int(codes.MF_SPEED_ERROR),
        load=textwrap.indent("\n".join(load), "    "), store=textwrap.indent("\n".join(store), "    "),
        step0=textwrap.indent(_step_source(0), " " * 8), step1=textwrap.indent(_step_source(1), " " * 8),
        fx=textwrap.indent(_fx_source(), " " * 8), heun=textwrap.indent(_heun_source(), " " * 8))
    text = _TEMPLATE.format(**fmt)
    return "\n".join(line.rstrip() for line in text.split("\n"))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if "--check" in argv:
        ok = KERNEL_PATH.exists() and KERNEL_PATH.read_text() == text
        print(f"{KERNEL_PATH}: {'up to date' if ok else 'STALE: run python -m sim_backends.kernel_gen'}")
        return 0 if ok else 1
    KERNEL_PATH.write_text(text)
    print(f"wrote {KERNEL_PATH} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
