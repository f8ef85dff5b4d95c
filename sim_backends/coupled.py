"""The coupled plant: both cranks, the wing and the mechanism of :mod:`rig.model`, integrated at the loop rate.

``CoupledPlant(model)`` implements :class:`sim_backends.plant.Plant` for two axes. Each loop step the runtime
hands it both motor currents; it adds the plant effects' crank torques (friction, cogging, air drag), evaluates
the model's forward dynamics and advances with Heun's method (explicit trapezoid, RK2; currents and effect
torques held over the step)::

    a = f(phi, omega);  predictor (phi + omega dt, omega + a dt) -> b;  phi += dt (omega + omega_pred) / 2;
    omega += dt (a + b) / 2

Semi-implicit Euler (one evaluation) was tried first: because M depends on phi (the dM/dphi omega^2 term) it is
not symplectic here and lost 15 % of the energy per second of a fast undamped swing at 4 kHz; Heun keeps the
undamped energy within a fraction of a percent over 10 s (tests/sim/test_coupled_plant.py) at two model
evaluations per step. The state at the start of every step, its acceleration and the currents are kept in a
:class:`StateHistory` while someone reads it (the DAQ simulator, the ground-truth recorder); the true reaction
wrench of those rows is computed vectorised (:meth:`CoupledPlant.wrench_of`).

Speed: the model's one-crank-angle functions are tabulated once (:class:`PlantTables`, periodic cubic splines,
~1e-12 of the closed form) and the whole Heun step is one fused function on them (:func:`make_heun_step`), so a
4 kHz step costs ~5 us instead of ~18 us; :meth:`CoupledPlant.wrench_of` evaluates the wrench table vectorised.
The pins against the closed form are in tests/sim/test_plant_fast_paths.py.

Batches: :meth:`CoupledPlant.batch_runner` gives the runtime one Python loop over both drives' servo loops
(``sim_backends.whistle.servo.STEP_TEMPLATE``) and this Heun step (:data:`HEUN_SOURCE`), every state in local
variables, generated once from those two source texts: ~10.5 us per 4 kHz step instead of ~16 us, bit-identical
to ``Servo.step`` x 2 + :meth:`CoupledPlant.step` (tests/sim_core/test_batch_runner.py). Where numba is installed
(the optional ``fast`` extra; ``RIG_SIM_JIT=0`` turns it off) the runner is the same loop compiled
(:mod:`sim_backends.jit_runner` on :mod:`sim_backends.fused_kernel`, generated from the same templates by
:mod:`sim_backends.kernel_gen`): ~0.2 us per step + ~16 us per call, bit-identical too
(tests/sim_core/test_jit_runner.py). The history is a float64 array the compiled runner writes rows into, plus a
list of floats the Python paths extend (:class:`StateHistory`).

``crank_angle_rad(axis)`` is what the drive's motor encoder sees: the crank angle plus the gearbox play when a
``backlash`` effect is in force (else the crank angle itself); ``true_crank_angle_rad`` is the crank.
"""

from __future__ import annotations

import math
import struct as _struct
import threading
from typing import Iterable, Sequence

import numpy as np

from sim_backends.effects import Effect, EffectSet

# columns of a history row
COLS = ("phi1", "phi2", "w1", "w2", "a1", "a2", "i1", "i2")


# ---------------------------------------------------------------------------------------------- angle tables
TABLE_N = 4096
"""Grid points per crank turn of the plant's tables (periodic cubic splines). Interpolation error against the
closed-form model: ~1e-12 relative (4096), ~1e-13 (8192); pinned by tests/sim/test_plant_tables.py."""


class PlantTables:
    """Everything the plant needs that depends on *one* crank angle only, as periodic cubic splines.

    The mechanism's two sides are identical four-bars, so per side the forward dynamics needs five functions of
    that side's crank angle -- rocker angle ``psi``, ``dpsi/dphi``, the inertia ``M``, ``dM/dphi / 2`` and the
    gravity torque ``Q_g`` -- and the reaction wrench is linear in ``(1, phi'', phi'^2)`` per side with nine
    coefficient functions (``F_y``, ``F_z``, ``M_x`` of one side, each ``c0 + c1 phi'' + c2 phi'^2``). Both sets
    are sampled from the model's own vectorised functions (:meth:`RigModel.side_terms`,
    :func:`fourbar_state`, :meth:`RigModel.reaction_wrench`) on ``n`` points per turn and splined, so the
    simulator evaluates a cubic polynomial instead of the closed-form four-bar (cos, sin, two sqrt, ~60 float
    operations per side). The physics is unchanged: the tables agree with the closed form to ~1e-12 relative.

    Coefficients are stored per interval for Horner's rule in the normalised coordinate ``t = x - k`` (``x =
    (phi - phi0) n / 2 pi``, ``k = floor(x)``): ``q = a0 + t (a1 + t (a2 + t a3))``. The grid starts at ``phi0``
    (default: the model's rest angle), where the spline is exact -- so a plant started at rest (an equilibrium,
    unstable for ``wing_up``) stays exactly at rest, as with the closed form.
    """

    def __init__(self, model, n: int = TABLE_N, phi0: float | None = None) -> None:
        from scipy.interpolate import CubicSpline

        from rig.model.kinematics import fourbar_state

        if n < 64:
            raise ValueError(f"PlantTables n must be >= 64 grid points per turn, got {n}")
        self.n = int(n)
        self.inv_h = self.n / (2.0 * math.pi)
        self.phi0 = float(model.rest_phi if phi0 is None else phi0)
        h = 2.0 * math.pi / self.n
        u = np.linspace(0.0, 2.0 * math.pi, self.n + 1)  # spline coordinate: phi - phi0
        x = self.phi0 + u
        g = model.geometry
        # forward dynamics: psi, dpsi, M, dM/2, Qg of one side
        st = fourbar_state(x + g.crank_zero, g)
        M, dM, Qg, _ = model.side_terms(x)
        side = np.stack([st.psi, st.dpsi, M, 0.5 * dM, Qg], axis=1)
        # reaction wrench of one side (sides are identical; the wrench is the sum over sides): both cranks at x,
        # rates/accelerations on crank 1 only, so W0 / 2 is one side at rest and (W - W0) crank 1's terms
        z = np.zeros((x.size, 2))
        both = np.stack([x, x], axis=1)
        unit = np.zeros((x.size, 2))
        unit[:, 0] = 1.0
        W0 = model.reaction_wrench(both, z, z)
        Wdd = model.reaction_wrench(both, z, unit) - W0
        Ww2 = model.reaction_wrench(both, unit, z) - W0
        cols = (1, 2, 3)  # Fy, Fz, Mx of one side (My, Mz follow from the side's x position)
        wr = np.concatenate([0.5 * W0[:, cols], Wdd[:, cols], Ww2[:, cols]], axis=1)  # (n+1, 9)
        side_c = self._horner(CubicSpline, u, side, h)  # (n, 5, 4)
        wrench_c = self._horner(CubicSpline, u, wr, h)  # (n, 9, 4)
        # scalar path: per interval one tuple (psi a0..a3, dpsi a0..a3, M .., dM/2 .., Qg ..)
        self.side_rows = [tuple(r) for r in side_c.reshape(self.n, -1).tolist()]
        self.side_x = tuple(float(v) for v in g.side_x)
        # (Fy1, Fz1, Mx1, Fy2, Fz2, Mx2) -> (Fx, Fy, Fz, Mx, My, Mz): My = -x_k Fz_k, Mz = x_k Fy_k
        x1, x2 = self.side_x
        mix = np.zeros((6, 6))
        for j, xk in ((0, x1), (3, x2)):
            mix[j + 0, 1] = 1.0
            mix[j + 1, 2] = 1.0
            mix[j + 2, 3] = 1.0
            mix[j + 1, 4] = -xk
            mix[j + 0, 5] = xk
        self._mix = mix
        # vectorised path: (n, 4, q) so Horner works on contiguous (m, q) slices
        self._side_t = np.ascontiguousarray(np.transpose(side_c, (0, 2, 1)))  # (n, 4, 5)
        self._wrench_t = np.ascontiguousarray(np.transpose(wrench_c, (0, 2, 1)))  # (n, 4, 9)
        # the wrench's: (4, 9, n), so a gathered block is (4, 9, m) with the m points contiguous (numpy's inner
        # loop then runs over the points, not over 9 functions: ~3x faster for a DAQ pull's few hundred rows)
        self._wrench_q = np.ascontiguousarray(np.transpose(wrench_c, (2, 1, 0)))

    @staticmethod
    def _horner(CubicSpline, x: np.ndarray, y: np.ndarray, h: float) -> np.ndarray:
        y = np.array(y, dtype=float)
        y[-1] = y[0]  # periodic (closes to rounding)
        c = CubicSpline(x, y, bc_type="periodic").c  # (4, n, q): c0 (x-xk)^3 + c1 (x-xk)^2 + c2 (x-xk) + c3
        return np.stack([c[3], c[2] * h, c[1] * h * h, c[0] * h ** 3], axis=-1)  # (n, q, 4): a0..a3 in t

    # ----- vectorised evaluation (numpy; few calls, since a DAQ pull may be only a few rows)
    def _eval(self, table_t: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Spline table in (n, 4, q) layout at angles ``phi`` (m,) -> (m, q) (Horner, in place)."""
        xs = (np.asarray(phi, dtype=float).reshape(-1) - self.phi0) * self.inv_h
        k = np.floor(xs)
        t = (xs - k)[:, None]
        c = table_t[k.astype(np.intp) % self.n]  # (m, 4, q)
        v = c[:, 3] * t
        v += c[:, 2]
        v *= t
        v += c[:, 1]
        v *= t
        v += c[:, 0]
        return v

    def side_terms(self, phi_side) -> np.ndarray:
        """(psi, dpsi/dphi, M, dM/dphi / 2, Q_g) of one side at crank angles ``phi_side`` (n,) -> (n, 5)."""
        return self._eval(self._side_t, np.atleast_1d(phi_side))

    def reaction_wrench(self, phi: np.ndarray, dphi: np.ndarray, ddphi: np.ndarray) -> np.ndarray:
        """The model's reaction wrench (n, 6) at the FSM origin for (n, 2) states (= ``RigModel.reaction_wrench``
        without aero loads, to ~1e-12 relative)."""
        return self.side_loads(phi, dphi, ddphi) @ self._mix

    def side_loads_t(self, rows_t: np.ndarray) -> np.ndarray:
        """:meth:`side_loads` for history rows given transposed, ``rows_t`` (8, m) contiguous (``COLS`` order),
        side-major: ``(Fy, Fz, Mx)`` of side 1 for every row, then of side 2, as (3, 2m). Fewer numpy calls than
        :meth:`side_loads` (no strided copies, divmod for floor and fraction), the
        same values: the same Horner and combination, element by element (the DAQ's pull; a call costs ~1 us
        whatever its size; pinned by tests/sim_core/test_daq_pull.py)."""
        xs = rows_t[0:2].reshape(-1) - self.phi0
        xs *= self.inv_h
        k, t = np.divmod(xs, 1.0)  # floor(xs) and xs - floor(xs), both exact
        v = self._wrench_terms(k, t)
        w = rows_t[2:4].reshape(-1)
        f = v[3:6] * rows_t[4:6].reshape(-1)
        f += v[0:3]
        v = v[6:9]
        v *= w * w
        f += v
        return f

    def _wrench_terms(self, k: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The wrench tables' cubics (Horner) at interval ``k`` (floor of the scaled angle) and fraction ``t``:
        (9, len(k)) = [Fy, Fz, Mx] x [1, phi'', phi'^2]."""
        ki = k.astype(np.intp)
        ki %= self.n  # (not take's mode="wrap": ~30x slower for indices many turns out)
        c = self._wrench_q.take(ki, axis=2)  # (4, 9, len(k))
        v = c[3] * t
        v += c[2]
        v *= t
        v += c[1]
        v *= t
        v += c[0]
        return v

    def side_loads(self, phi: np.ndarray, dphi: np.ndarray, ddphi: np.ndarray) -> np.ndarray:
        """Per side ``(Fy1, Fz1, Mx1, Fy2, Fz2, Mx2)`` (n, 6) for (n, 2) states: the reaction wrench is this
        times ``_mix`` (a linear map, so the DAQ folds it into its volts matrix)."""
        phi = np.asarray(phi, dtype=float).reshape(-1, 2)
        n = phi.shape[0]
        # Horner as in _eval (same operations per element), on the (4, 9, m) layout
        xs = (phi.reshape(-1) - self.phi0) * self.inv_h
        k = np.floor(xs)
        t = xs - k
        v = self._wrench_terms(k, t)  # (9, 2n): [Fy, Fz, Mx] x [1, phi'', phi'^2], columns (row, side)
        w = np.asarray(dphi, dtype=float).reshape(-1)
        dd = np.asarray(ddphi, dtype=float).reshape(-1)
        f = v[0:3] + v[3:6] * dd + v[6:9] * (w * w)  # (3, 2n): Fy, Fz, Mx per row and side
        return f.T.reshape(n, 6)

_tables_by_params: dict = {}
_TABLES_KEEP = 8  # ~4.5 MB each


def plant_tables(model, phi0: float | None = None) -> PlantTables:
    """The tables of ``model`` with the grid at ``phi0`` (default the rest angle); ~30 ms to build, shared by
    models with equal parameters, gravity vector and grid origin (the last ``_TABLES_KEEP`` of them)."""
    phi0 = float(model.rest_phi if phi0 is None else phi0)
    try:
        key = (model.params, tuple(float(v) for v in model.g_vec), phi0)
        hash(key)
    except TypeError:  # unhashable parameters: no sharing
        return PlantTables(model, phi0=phi0)
    t = _tables_by_params.get(key)
    if t is None:
        t = PlantTables(model, phi0=phi0)
        if len(_tables_by_params) >= _TABLES_KEEP:
            _tables_by_params.pop(next(iter(_tables_by_params)), None)
        _tables_by_params[key] = t
    return t


def make_tabulated_accelerations(model, tables: PlantTables | None = None):
    """Drop-in for ``model.accelerations`` (same signature, same equations) on the angle tables.

    ``f(phi1, phi2, dphi1, dphi2, i1_a, i2_a, q1_nm=0, q2_nm=0) -> (ddphi1, ddphi2)`` [rad/s^2]; agrees with
    the closed form to ~1e-12 relative (tests/sim/test_plant_tables.py)."""
    tab = tables or plant_tables(model)
    rows = tab.side_rows
    n = tab.n
    inv_h = tab.inv_h
    phi0 = tab.phi0
    kti = float(model.torque_per_amp)
    kt, dt, dd, poff = float(model.kt), float(model.dt), float(model.d), float(model.geometry.pin_offset)
    floor = math.floor

    def accelerations(phi1, phi2, dphi1, dphi2, i1_a, i2_a, q1_nm=0.0, q2_nm=0.0):
        x = (phi1 - phi0) * inv_h
        k = floor(x)
        t = x - k
        (p0, p1, p2, p3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
        psi1 = p0 + t * (p1 + t * (p2 + t * p3))
        dpsi1 = d0 + t * (d1 + t * (d2 + t * d3))
        M1 = m0 + t * (m1 + t * (m2 + t * m3))
        dMh1 = h0 + t * (h1 + t * (h2 + t * h3))
        qg1 = g0 + t * (g1 + t * (g2 + t * g3))
        x = (phi2 - phi0) * inv_h
        k = floor(x)
        t = x - k
        (p0, p1, p2, p3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
        psi2 = p0 + t * (p1 + t * (p2 + t * p3))
        dpsi2 = d0 + t * (d1 + t * (d2 + t * d3))
        M2 = m0 + t * (m1 + t * (m2 + t * m3))
        dMh2 = h0 + t * (h1 + t * (h2 + t * h3))
        qg2 = g0 + t * (g1 + t * (g2 + t * g3))
        f = kt * (psi1 - psi2 - poff) + dt * (dpsi1 * dphi1 - dpsi2 * dphi2)
        return (
            (kti * i1_a + q1_nm - f * dpsi1 - dMh1 * dphi1 * dphi1 + qg1 - dd * dphi1) / M1,
            (kti * i2_a + q2_nm + f * dpsi2 - dMh2 * dphi2 * dphi2 + qg2 - dd * dphi2) / M2,
        )

    return accelerations


def _lookup(phi: str, j: int) -> str:
    return f"""x = ({phi} - phi0) * inv_h
k = floor(x)
t = x - k
(c0, c1, c2, c3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
psi{j} = c0 + t * (c1 + t * (c2 + t * c3))
dpsi{j} = d0 + t * (d1 + t * (d2 + t * d3))
M{j} = m0 + t * (m1 + t * (m2 + t * m3))
dMh{j} = h0 + t * (h1 + t * (h2 + t * h3))
qg{j} = g0 + t * (g1 + t * (g2 + t * g3))
"""


HEUN_SOURCE = (
    "u1 = kti * i1 + q1\n"
    "u2 = kti * i2 + q2\n"
    # slope at the start state
    + _lookup("p1", 1) + _lookup("p2", 2)
    + "f = kt * (psi1 - psi2 - poff) + dtp * (dpsi1 * w1 - dpsi2 * w2)\n"
    "a1 = (u1 - f * dpsi1 - dMh1 * w1 * w1 + qg1 - dd * w1) / M1\n"
    "a2 = (u2 + f * dpsi2 - dMh2 * w2 * w2 + qg2 - dd * w2) / M2\n"
    # predictor (Euler) and the slope there
    "v1 = w1 + a1 * hdt\n"
    "v2 = w2 + a2 * hdt\n"
    + _lookup("p1 + w1 * hdt", 1) + _lookup("p2 + w2 * hdt", 2)
    + "f = kt * (psi1 - psi2 - poff) + dtp * (dpsi1 * v1 - dpsi2 * v2)\n"
    "b1 = (u1 - f * dpsi1 - dMh1 * v1 * v1 + qg1 - dd * v1) / M1\n"
    "b2 = (u2 + f * dpsi2 - dMh2 * v2 * v2 + qg2 - dd * v2) / M2\n"
    "h = 0.5 * hdt\n"
    "np1 = p1 + h * (w1 + v1)\n"
    "np2 = p2 + h * (w2 + v2)\n"
    "nw1 = w1 + h * (a1 + b1)\n"
    "nw2 = w2 + h * (a2 + b2)\n"
)
"""One Heun step of the plant on the angle tables, as source text: from ``p1, p2, w1, w2, i1, i2, q1, q2`` and
``hdt`` (the step, s) to the start accelerations ``a1, a2`` and the new state ``np1, np2, nw1, nw2``; needs the
names of :func:`heun_namespace`. :func:`make_heun_step` makes it a function; the batch runner inlines it."""


def heun_namespace(model, tables: PlantTables | None = None) -> dict:
    """The constants :data:`HEUN_SOURCE` reads: the tables' rows and grid, the model's coefficients."""
    tab = tables or plant_tables(model)
    return dict(rows=tab.side_rows, n=tab.n, inv_h=tab.inv_h, phi0=tab.phi0, kti=float(model.torque_per_amp),
                kt=float(model.kt), dtp=float(model.dt), dd=float(model.d), poff=float(model.geometry.pin_offset),
                floor=math.floor)


def make_heun_step(model, tables: PlantTables | None = None):
    """One fused Heun (explicit trapezoid, RK2) step of the plant on the angle tables.

    ``f(phi1, phi2, w1, w2, i1_a, i2_a, q1_nm, q2_nm, dt_s) -> (a1, a2, phi1', phi2', w1', w2')``: ``a`` the
    accelerations at the start state, then the new state after ``dt_s`` with currents and external torques held.
    Exactly the arithmetic of two :func:`make_tabulated_accelerations` calls and the Heun update (same operation
    order, so the results are bit-identical), with the calls, tuples and table look-ups inlined
    (:data:`HEUN_SOURCE`)."""
    import textwrap

    ns = heun_namespace(model, tables)
    defaults = ", ".join(f"{k}={k}" for k in ns)  # the constants as locals (LOAD_FAST, not LOAD_GLOBAL)
    src = (f"def heun(p1, p2, w1, w2, i1, i2, q1, q2, hdt, *, {defaults}):\n" + textwrap.indent(HEUN_SOURCE, "    ")
           + "    return a1, a2, np1, np2, nw1, nw2\n")
    exec(compile(src, "<sim_backends.coupled heun step>", "exec"), ns)
    return ns["heun"]


class StateHistory:
    """Rows ``(phi1, phi2, w1, w2, a1, a2, i1, i2)`` at the start of plant steps, indexed by step number.

    Readers (``open_reader``) each keep a cursor; rows every reader has taken are dropped. At most
    ``max_rows`` are kept: a reader that falls further behind loses the oldest rows (``HistoryReader.lost``).
    Stored as a float64 array ``buf`` (``n`` rows filled; the numba batch runner writes rows into it directly)
    followed by ``_pend``, a flat list of floats (8 per row) that the Python paths extend (cheaper per row than
    an array store; numpy converts a flat list twice as fast as a list of tuples) and that is moved into
    ``buf`` (:meth:`_flush`) before anything else writes or reads. Trimming happens when more than
    ``max_rows + 4096`` rows are held, right after the row that crosses that limit, on every path.
    """

    width = len(COLS)

    def __init__(self, max_rows: int = 4000 * 60) -> None:
        self.buf = np.empty((1024, self.width))
        self.n = 0  # rows filled in buf
        self._pend: list[float] = []
        self.base = 0  # step index of the first row
        self.max_rows = int(max_rows)
        self._limit_rows = self.max_rows + 4096
        self._limit = self._limit_rows * self.width
        self._pend_limit = self._limit  # len(_pend) above which the rows are trimmed (_limit - width * n)
        self._readers: list["HistoryReader"] = []
        self.lock = threading.Lock()

    @property
    def active(self) -> bool:
        return bool(self._readers)

    @property
    def data(self) -> np.ndarray:
        """All rows held, flat (8 floats per row, ``COLS`` order) -- a view of ``buf`` (tests, tools)."""
        with self.lock:
            self._flush()
            return self.buf[:self.n].reshape(-1)

    @property
    def n_rows(self) -> int:
        return self.n + len(self._pend) // self.width

    @property
    def end(self) -> int:
        """Step index one past the last row."""
        return self.base + self.n_rows

    def reserve(self, rows: int) -> None:
        """Room in ``buf`` for ``rows`` more rows (grows by doubling; call with the lock held)."""
        need = self.n + rows
        if need > self.buf.shape[0]:
            new = np.empty((max(need, 2 * self.buf.shape[0]), self.width))
            new[:self.n] = self.buf[:self.n]
            self.buf = new

    def _flush(self) -> None:
        """Move the rows of ``_pend`` into ``buf`` (call with the lock held)."""
        pend = self._pend
        k = len(pend)
        if k:
            rows = k // self.width
            self.reserve(rows)
            self.buf[self.n:self.n + rows] = _floats_to_array(pend[:k]).reshape(rows, self.width)
            del pend[:k]
            self.n += rows
            self._pend_limit = self._limit - self.width * self.n

    def open_reader(self, now_index: int) -> "HistoryReader":
        """A reader whose first row is step ``now_index`` (the plant's next step)."""
        with self.lock:
            if not self._readers:
                self._pend.clear()
                self.n = 0
                self._pend_limit = self._limit
                self.base = int(now_index)
            r = HistoryReader(self, self.end)
            self._readers.append(r)
            return r

    def _close(self, r: "HistoryReader") -> None:
        with self.lock:
            if r in self._readers:
                self._readers.remove(r)
            self._trim()

    def _trim(self) -> None:
        self._flush()
        n = self.n
        if not self._readers:
            self.base += n
            self.n = 0
            self._pend_limit = self._limit
            return
        lo = min(r.pos for r in self._readers)
        drop = lo - self.base
        if n - drop > self.max_rows:
            drop = n - self.max_rows
        if drop > 0:
            if drop < n:
                self.buf[:n - drop] = self.buf[drop:n]
            self.n = max(0, n - drop)
            self._pend_limit = self._limit - self.width * self.n
            self.base += drop

    def append(self, row: tuple) -> None:
        """Add one row (8 floats, ``COLS`` order)."""
        self._pend.extend(row)
        if len(self._pend) > self._pend_limit:
            with self.lock:
                self._trim()


_PACK_MAX = 1 << 16  # floats per struct.pack_into call (its arguments are a tuple of that many)


def _floats_to_array(flat: list) -> np.ndarray:
    """A list of floats as a float64 array: ``np.array(flat, dtype=float)``'s values (IEEE doubles, exactly),
    ~3x faster -- ``struct.pack_into`` writes them straight into the array's buffer, where numpy would inspect
    every element's type first."""
    n = len(flat)
    out = np.empty(n)
    for i in range(0, n, _PACK_MAX):
        part = flat[i:i + _PACK_MAX] if n > _PACK_MAX else flat
        _struct.pack_into(f"{len(part)}d", out, i * 8, *part)
    return out


class HistoryReader:
    def __init__(self, hist: StateHistory, pos: int) -> None:
        self.hist = hist
        self.pos = pos
        self.lost = 0

    def take(self, upto: int | None = None) -> tuple[int, np.ndarray]:
        """(first step index, rows (m, 8)) not taken yet, up to step index ``upto`` (exclusive)."""
        h = self.hist
        w = h.width
        with h.lock:
            if self.pos < h.base:
                self.lost += h.base - self.pos
                self.pos = h.base
            h._flush()
            end = h.end if upto is None else min(upto, h.end)
            i0, i1 = self.pos - h.base, end - h.base
            rows = h.buf[i0:i1].copy() if i1 > i0 else np.empty((0, w))
            first = self.pos
            self.pos = max(self.pos, end)
            h._trim()
        return first, rows

    def close(self) -> None:
        self.hist._close(self)


class CoupledPlant:
    """Two cranks coupled through the wing (``rig.model``), with injectable effects.

    ``model``: the nominal :class:`rig.model.RigModel` (default parameters if None); ``mounting``:
    ``"wing_up"``/``"upside_down"`` overrides the model's; ``effects``: :class:`Effect` objects or an
    :class:`EffectSet` -- model effects build the *true* model from the nominal one, plant effects add crank
    torques, backlash shifts what the encoders see. Starts at rest (``model.rest_phi`` on both cranks).
    """

    n_axes = 2

    def __init__(self, model=None, mounting: str | None = None,
                 effects: EffectSet | Iterable[Effect] | None = None) -> None:
        from rig.model import RigModel

        if model is None:
            model = RigModel()
        if mounting is not None:
            if mounting not in ("wing_up", "upside_down"):
                raise ValueError(f"CoupledPlant.mounting must be 'wing_up' or 'upside_down', got {mounting!r}")
            if mounting != model.params.mounting:
                model = RigModel(model.params.with_changes({"mounting": mounting}))
        self.nominal_model = model
        self.effects = effects if isinstance(effects, EffectSet) else EffectSet(effects or ())
        self.model = self.effects.true_model(model)
        m = self.model
        for e in self.effects.plant:
            e.bind(m)
        self._plant_fx = [e.torques for e in self.effects.plant]
        for e in self.effects.backlash:
            e.bind(m)
        self._backlash = [e.offsets_rad for e in self.effects.backlash]
        self.tables = plant_tables(m, float(model.rest_phi))
        self._acc = make_tabulated_accelerations(m, self.tables)  # the plant's forward dynamics (tests, tools)
        self._heun = make_heun_step(m, self.tables)
        self.torque_per_amp = float(m.torque_per_amp)
        self.rest_phi = float(model.rest_phi)
        self.phi = [self.rest_phi, self.rest_phi]
        self.omega = [0.0, 0.0]
        self.acc = [0.0, 0.0]
        self.current = [0.0, 0.0]
        self.enc_offset = [0.0, 0.0]
        self.load_torque_nm = [0.0, 0.0]  # external crank torques [Nm] (tests; as RigidPlant)
        self.k = 0  # steps taken
        self.history = StateHistory()

    # ------------------------------------------------------------------ Plant protocol
    def crank_angle_rad(self, axis: int) -> float:
        """What the motor encoder of ``axis`` sees (crank angle + gearbox play) [rad]."""
        return self.phi[axis] + self.enc_offset[axis]

    def crank_velocity_rad_s(self, axis: int) -> float:
        return self.omega[axis]

    def true_crank_angle_rad(self, axis: int) -> float:
        return self.phi[axis]

    def set_state(self, axis: int, angle_rad: float, velocity_rad_s: float = 0.0) -> None:
        self.phi[axis] = float(angle_rad)
        self.omega[axis] = float(velocity_rad_s)

    def step(self, dt_s: float, motor_currents_a: Sequence[float]) -> None:
        phi, om = self.phi, self.omega
        p1, p2, w1, w2 = phi[0], phi[1], om[0], om[1]
        i1, i2 = motor_currents_a[0], motor_currents_a[1]
        load = self.load_torque_nm
        q1, q2 = load[0], load[1]
        if self._plant_fx:
            kt = self.torque_per_amp
            t1, t2 = kt * i1, kt * i2
            for f in self._plant_fx:
                a, b = f(p1, p2, w1, w2, t1, t2)
                q1 += a
                q2 += b
        # Heun (explicit trapezoid, RK2): predictor with the start slope, corrector with the mean slope
        a1, a2, phi[0], phi[1], om[0], om[1] = self._heun(p1, p2, w1, w2, i1, i2, q1, q2, dt_s)
        hist = self.history
        if hist._readers:
            data = hist._pend
            data.extend((p1, p2, w1, w2, a1, a2, i1, i2))  # StateHistory.append, inlined
            if len(data) > hist._pend_limit:
                with hist.lock:
                    hist._trim()
        acc = self.acc
        acc[0] = a1
        acc[1] = a2
        cur = self.current
        cur[0] = i1
        cur[1] = i2
        if self._backlash:
            kt = self.torque_per_amp
            o1 = o2 = 0.0
            for f in self._backlash:
                a, b = f(kt * i1, kt * i2, dt_s, a1, a2)
                o1 += a
                o2 += b
            self.enc_offset[0] = o1
            self.enc_offset[1] = o2
        self.k += 1

    def batch_runner(self, servos: Sequence, currents: list):
        """A fused ``run(n, dt_s) -> steps`` for these two servos on this plant: the numba-compiled one
        (:mod:`sim_backends.jit_runner`) where numba is installed, ``RIG_SIM_JIT`` is not ``0`` and the plant's
        effects are ones the kernel knows, else the Python one (:func:`make_batch_runner`). Both bit-identical
        to the general path. ``run.jit`` says which."""
        from sim_backends import jit_runner

        py_run = make_batch_runner(self, servos, currents)
        return jit_runner.make_jit_runner(self, servos, currents, py_run)

    # ------------------------------------------------------------------ truth
    def open_history(self) -> HistoryReader:
        """Start keeping rows for a new reader (from the next step on)."""
        return self.history.open_reader(self.k)

    def state(self) -> tuple[float, float, float, float]:
        """True ``(phi1, phi2, omega1, omega2)`` now [rad, rad/s]."""
        return self.phi[0], self.phi[1], self.omega[0], self.omega[1]

    def true_wrench(self) -> np.ndarray:
        """True reaction wrench (6,) [N, Nm] at the FSM origin at the current state, with the last step's
        accelerations (zero before the first step)."""
        p = np.array([self.phi])
        w = np.array([self.omega])
        a = np.array([self.acc])
        return self.wrench_of(p, w, a)[0]

    def wrench_of(self, phi: np.ndarray, dphi: np.ndarray, ddphi: np.ndarray) -> np.ndarray:
        """True reaction wrench (n, 6) for states (n, 2 each): the model's plus the effects' external loads."""
        m = self.model
        W = self.tables.reaction_wrench(phi, dphi, ddphi)
        for e in self.effects.plant:
            extra = e.wrench_extra(m, phi, dphi)
            if extra is not None:
                W = W + extra
        return W

    def energy_j(self) -> float:
        """Mechanical energy T + V of the true model at the current state [J]."""
        return float(self.model.energy(np.array([self.phi]), np.array([self.omega]))[0])


# ---------------------------------------------------------------------------------------------- fused batches
FX_STEP = {
    # the inlined plant effects' step lines ({j}: the effect's index; the same sums as the effects' torques()
    # + CoupledPlant.step's ``q += a``): used by the Python batch runner and the numba kernel (kernel_gen)
    "coulomb": ("q1 += -fc{j} * _tanh(w1 / ws{j}) if ax1_{j} else 0.0",
                "q2 += -fc{j} * _tanh(w2 / ws{j}) if ax2_{j} else 0.0"),
    "viscous": ("q1 += -vc{j} * w1 if ax1_{j} else 0.0", "q2 += -vc{j} * w2 if ax2_{j} else 0.0"),
}

_BATCH_TEMPLATE = '''\
def _make_run({defaults}):
  def run(n_req, dts):
    sv0 = servos[0]
    sv1 = servos[1]
    if (sv0.rec_on or sv1.rec_on or plant._backlash or plant._plant_fx is not fx_list or len(fx_list) != n_fx
            or plant._heun is not own_heun):
        return -1
{load0}
{load1}
    m = min(n_req, btk0 - k0 - 1, btk1 - k1 - 1)
    if m <= 0:
        return 0
{fx_load}
    phi = plant.phi
    om = plant.omega
    p1 = phi[0]
    p2 = phi[1]
    w1 = om[0]
    w2 = om[1]
    eo = plant.enc_offset
    eo1 = eo[0]
    eo2 = eo[1]
    load = plant.load_torque_nm
    l1 = load[0]
    l2 = load[1]
    ktpa = plant.torque_per_amp
    hdt = dts
    hist = plant.history
    keep = bool(hist._readers)
    data = hist._pend
    limit = hist._pend_limit
    for _ in range(m):
        ang0 = p1 + eo1
        ang1 = p2 + eo2
{step0}
{step1}
        i1 = out0
        i2 = out1
        q1 = l1
        q2 = l2
{fx_step}
{heun}
        if keep:
            data.extend((p1, p2, w1, w2, a1, a2, i1, i2))
            if len(data) > limit:
                with hist.lock:
                    hist._trim()
                limit = hist._pend_limit
        p1 = np1
        p2 = np2
        w1 = nw1
        w2 = nw2
{store0}
{store1}
    phi[0] = p1
    phi[1] = p2
    om[0] = w1
    om[1] = w2
    acc = plant.acc
    acc[0] = a1
    acc[1] = a2
    cur = plant.current
    cur[0] = i1
    cur[1] = i2
    plant.k += m
    currents[0] = i1
    currents[1] = i2
    return m
  return run
'''


def make_batch_runner(plant: "CoupledPlant", servos: Sequence, currents: list):
    """``run(n, dt_s) -> m``: up to ``n`` loop steps of both drives' servos (axes 0 and 1) and the plant in one
    Python loop, every servo's state in local variables (see ``sim_backends.whistle.servo.STEP_TEMPLATE``).

    Exactly the arithmetic of ``Servo.step`` x 2 + :meth:`CoupledPlant.step` per step (:data:`HEUN_SOURCE`
    inlined; bit-identical; pinned by
    tests/sim_core/test_batch_runner.py). Returns the steps run: fewer than ``n`` (maybe 0) when a drive's BT
    timer falls due (the caller runs that step on the general path, which calls the timer); -1 when the batch
    path does not apply (a drive's recorder is running, a backlash effect, the plant's effect list or its
    ``_heun`` replaced): then nothing was run. ``currents`` (the runtime's list) receives the last step's currents."""
    from sim_backends.effects import CoulombFriction, ViscousFriction
    from sim_backends.whistle import servo as sv_mod

    from sim_backends.effects import Effect

    def axes(j: int, e) -> str:
        # Effect._axes inlined (a static method: (axis in (0, 1), axis in (0, 2))) unless a subclass has its own
        if getattr(type(e), "_axes", None) is Effect.__dict__["_axes"].__func__:
            return f"ax_{j} = e{j}.axis\nax1_{j} = ax_{j} in (0, 1)\nax2_{j} = ax_{j} in (0, 2)"
        return f"ax1_{j}, ax2_{j} = e{j}._axes(e{j}.axis)"

    fx_list = plant._plant_fx
    fx_load, fx_step = [], []
    ns: dict = {}
    for j, f in enumerate(fx_list):
        e = getattr(f, "__self__", None)
        func = getattr(f, "__func__", None)
        if func is CoulombFriction.torques:
            fx_load += [f"e{j} = fx_list[{j}].__self__", f"fc{j}, ws{j} = e{j}.torque_nm, e{j}.smoothing_rad_s",
                        axes(j, e)]
            fx_step += [s.format(j=j) for s in FX_STEP["coulomb"]]
        elif func is ViscousFriction.torques:
            fx_load += [f"e{j} = fx_list[{j}].__self__", f"vc{j} = e{j}.coefficient_nms_rad", axes(j, e)]
            fx_step += [s.format(j=j) for s in FX_STEP["viscous"]]
        else:
            fx_load += [f"f{j} = fx_list[{j}]"]
            fx_step += [f"qa, qb = f{j}(p1, p2, w1, w2, ktpa * i1, ktpa * i2)", "q1 += qa", "q2 += qb"]
        del e
    import textwrap

    def ind(src: str, k: int) -> str:
        return textwrap.indent(src, " " * k) if src else ""

    ns.update(heun_namespace(plant.model, plant.tables))
    ns.update(own_heun=plant._heun, servos=list(servos), plant=plant, currents=currents, fx_list=fx_list,
              n_fx=len(fx_list), _floor=math.floor, _sqrt=math.sqrt, _tanh=math.tanh,
              MF_POSITION_ERROR=sv_mod.codes.MF_POSITION_ERROR, MF_SPEED_ERROR=sv_mod.codes.MF_SPEED_ERROR)
    # every constant a closure cell of ``run`` (LOAD_DEREF, as fast as a local, and unlike keyword defaults
    # nothing to copy per call: the runner is called once per runtime event, ~5 steps at a time in a sweep)
    src = _BATCH_TEMPLATE.format(
        defaults=", ".join(ns),
        load0=ind(sv_mod.load_source(0), 4), load1=ind(sv_mod.load_source(1), 4),
        store0=ind(sv_mod.store_source(0), 4), store1=ind(sv_mod.store_source(1), 4),
        step0=ind(sv_mod.step_source(0), 8), step1=ind(sv_mod.step_source(1), 8),
        fx_load=ind("\n".join(fx_load), 4), fx_step=ind("\n".join(fx_step), 8), heun=ind(HEUN_SOURCE, 8))
    consts = dict(ns)
    exec(compile(src, "<sim_backends.coupled batch runner>", "exec"), ns)
    run = ns["_make_run"](**consts)
    run.source = src
    run.jit = False
    return run
