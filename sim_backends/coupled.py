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

``crank_angle_rad(axis)`` is what the drive's motor encoder sees: the crank angle plus the gearbox play when a
``backlash`` effect is in force (else the crank angle itself); ``true_crank_angle_rad`` is the crank.
"""

from __future__ import annotations

import math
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
        phi = np.asarray(phi, dtype=float).reshape(-1, 2)
        n = phi.shape[0]
        v = self._eval(self._wrench_t, phi)  # (2n, 9): [Fy, Fz, Mx] x [1, phi'', phi'^2], rows (row, side)
        w = np.asarray(dphi, dtype=float).reshape(-1, 1)
        dd = np.asarray(ddphi, dtype=float).reshape(-1, 1)
        f = v[:, 0:3] + v[:, 3:6] * dd + v[:, 6:9] * (w * w)  # (2n, 3): Fy, Fz, Mx per row and side
        return f.reshape(n, 6) @ self._mix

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


def make_heun_step(model, tables: PlantTables | None = None):
    """One fused Heun (explicit trapezoid, RK2) step of the plant on the angle tables.

    ``f(phi1, phi2, w1, w2, i1_a, i2_a, q1_nm, q2_nm, dt_s) -> (a1, a2, phi1', phi2', w1', w2')``: ``a`` the
    accelerations at the start state, then the new state after ``dt_s`` with currents and external torques held.
    Exactly the arithmetic of two :func:`make_tabulated_accelerations` calls and the Heun update (same operation
    order, so the results are bit-identical), with the calls, tuples and table look-ups inlined."""
    tab = tables or plant_tables(model)
    rows = tab.side_rows
    n = tab.n
    inv_h = tab.inv_h
    phi0 = tab.phi0
    kti = float(model.torque_per_amp)
    kt, dtp, dd, poff = float(model.kt), float(model.dt), float(model.d), float(model.geometry.pin_offset)
    floor = math.floor

    def heun(p1, p2, w1, w2, i1, i2, q1, q2, dt):
        u1 = kti * i1 + q1
        u2 = kti * i2 + q2
        # slope at the start state
        x = (p1 - phi0) * inv_h
        k = floor(x)
        t = x - k
        (c0, c1, c2, c3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
        psi1 = c0 + t * (c1 + t * (c2 + t * c3))
        dpsi1 = d0 + t * (d1 + t * (d2 + t * d3))
        M1 = m0 + t * (m1 + t * (m2 + t * m3))
        dMh1 = h0 + t * (h1 + t * (h2 + t * h3))
        qg1 = g0 + t * (g1 + t * (g2 + t * g3))
        x = (p2 - phi0) * inv_h
        k = floor(x)
        t = x - k
        (c0, c1, c2, c3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
        psi2 = c0 + t * (c1 + t * (c2 + t * c3))
        dpsi2 = d0 + t * (d1 + t * (d2 + t * d3))
        M2 = m0 + t * (m1 + t * (m2 + t * m3))
        dMh2 = h0 + t * (h1 + t * (h2 + t * h3))
        qg2 = g0 + t * (g1 + t * (g2 + t * g3))
        f = kt * (psi1 - psi2 - poff) + dtp * (dpsi1 * w1 - dpsi2 * w2)
        a1 = (u1 - f * dpsi1 - dMh1 * w1 * w1 + qg1 - dd * w1) / M1
        a2 = (u2 + f * dpsi2 - dMh2 * w2 * w2 + qg2 - dd * w2) / M2
        # predictor (Euler) and the slope there
        v1 = w1 + a1 * dt
        v2 = w2 + a2 * dt
        x = (p1 + w1 * dt - phi0) * inv_h
        k = floor(x)
        t = x - k
        (c0, c1, c2, c3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
        psi1 = c0 + t * (c1 + t * (c2 + t * c3))
        dpsi1 = d0 + t * (d1 + t * (d2 + t * d3))
        M1 = m0 + t * (m1 + t * (m2 + t * m3))
        dMh1 = h0 + t * (h1 + t * (h2 + t * h3))
        qg1 = g0 + t * (g1 + t * (g2 + t * g3))
        x = (p2 + w2 * dt - phi0) * inv_h
        k = floor(x)
        t = x - k
        (c0, c1, c2, c3, d0, d1, d2, d3, m0, m1, m2, m3, h0, h1, h2, h3, g0, g1, g2, g3) = rows[k % n]
        psi2 = c0 + t * (c1 + t * (c2 + t * c3))
        dpsi2 = d0 + t * (d1 + t * (d2 + t * d3))
        M2 = m0 + t * (m1 + t * (m2 + t * m3))
        dMh2 = h0 + t * (h1 + t * (h2 + t * h3))
        qg2 = g0 + t * (g1 + t * (g2 + t * g3))
        f = kt * (psi1 - psi2 - poff) + dtp * (dpsi1 * v1 - dpsi2 * v2)
        b1 = (u1 - f * dpsi1 - dMh1 * v1 * v1 + qg1 - dd * v1) / M1
        b2 = (u2 + f * dpsi2 - dMh2 * v2 * v2 + qg2 - dd * v2) / M2
        h = 0.5 * dt
        return a1, a2, p1 + h * (w1 + v1), p2 + h * (w2 + v2), w1 + h * (a1 + b1), w2 + h * (a2 + b2)

    return heun


class StateHistory:
    """Rows ``(phi1, phi2, w1, w2, a1, a2, i1, i2)`` at the start of plant steps, indexed by step number.

    Readers (``open_reader``) each keep a cursor; rows every reader has taken are dropped. At most
    ``max_rows`` are kept: a reader that falls further behind loses the oldest rows (``HistoryReader.lost``).
    Stored as one flat list of floats (8 per row): numpy converts a flat list twice as fast as a list of tuples.
    """

    width = len(COLS)

    def __init__(self, max_rows: int = 4000 * 60) -> None:
        self.data: list[float] = []
        self.base = 0  # step index of the first row
        self.max_rows = int(max_rows)
        self._limit = (self.max_rows + 4096) * self.width
        self._readers: list["HistoryReader"] = []
        self.lock = threading.Lock()

    @property
    def active(self) -> bool:
        return bool(self._readers)

    @property
    def n_rows(self) -> int:
        return len(self.data) // self.width

    @property
    def end(self) -> int:
        """Step index one past the last row."""
        return self.base + len(self.data) // self.width

    def open_reader(self, now_index: int) -> "HistoryReader":
        """A reader whose first row is step ``now_index`` (the plant's next step)."""
        with self.lock:
            if not self._readers:
                self.data.clear()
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
        n = self.n_rows
        if not self._readers:
            self.base += n
            self.data.clear()
            return
        lo = min(r.pos for r in self._readers)
        drop = lo - self.base
        if n - drop > self.max_rows:
            drop = n - self.max_rows
        if drop > 0:
            del self.data[:drop * self.width]
            self.base += drop

    def append(self, row: tuple) -> None:
        """Add one row (8 floats, ``COLS`` order)."""
        self.data.extend(row)
        if len(self.data) > self._limit:
            with self.lock:
                self._trim()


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
            end = h.end if upto is None else min(upto, h.end)
            i0, i1 = self.pos - h.base, end - h.base
            flat = h.data[i0 * w:i1 * w] if i1 > i0 else []
            first = self.pos
            self.pos = max(self.pos, end)
            h._trim()
        arr = np.array(flat, dtype=float).reshape(-1, w)
        return first, arr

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
            data = hist.data
            data.extend((p1, p2, w1, w2, a1, a2, i1, i2))  # StateHistory.append, inlined
            if len(data) > hist._limit:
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
