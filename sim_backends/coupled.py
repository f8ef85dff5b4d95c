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

``crank_angle_rad(axis)`` is what the drive's motor encoder sees: the crank angle plus the gearbox play when a
``backlash`` effect is in force (else the crank angle itself); ``true_crank_angle_rad`` is the crank.
"""

from __future__ import annotations

import threading
from typing import Iterable, Sequence

import numpy as np

from sim_backends.effects import Effect, EffectSet

# columns of a history row
COLS = ("phi1", "phi2", "w1", "w2", "a1", "a2", "i1", "i2")


class StateHistory:
    """Rows ``(phi1, phi2, w1, w2, a1, a2, i1, i2)`` at the start of plant steps, indexed by step number.

    Readers (``open_reader``) each keep a cursor; rows every reader has taken are dropped. At most
    ``max_rows`` are kept: a reader that falls further behind loses the oldest rows (``HistoryReader.lost``).
    """

    def __init__(self, max_rows: int = 4000 * 60) -> None:
        self.rows: list[tuple] = []
        self.base = 0  # step index of rows[0]
        self.max_rows = int(max_rows)
        self._readers: list["HistoryReader"] = []
        self.lock = threading.Lock()

    @property
    def active(self) -> bool:
        return bool(self._readers)

    @property
    def end(self) -> int:
        """Step index one past the last row."""
        return self.base + len(self.rows)

    def open_reader(self, now_index: int) -> "HistoryReader":
        """A reader whose first row is step ``now_index`` (the plant's next step)."""
        with self.lock:
            if not self._readers:
                self.rows.clear()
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
        if not self._readers:
            self.base += len(self.rows)
            self.rows.clear()
            return
        lo = min(r.pos for r in self._readers)
        drop = lo - self.base
        if len(self.rows) - drop > self.max_rows:
            drop = len(self.rows) - self.max_rows
        if drop > 0:
            del self.rows[:drop]
            self.base += drop

    def append(self, row: tuple) -> None:
        self.rows.append(row)
        if len(self.rows) > self.max_rows + 4096:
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
        with h.lock:
            if self.pos < h.base:
                self.lost += h.base - self.pos
                self.pos = h.base
            end = h.end if upto is None else min(upto, h.end)
            i0, i1 = self.pos - h.base, end - h.base
            rows = h.rows[i0:i1] if i1 > i0 else []
            first = self.pos
            self.pos = max(self.pos, end)
            h._trim()
        arr = np.array(rows, dtype=float).reshape(-1, len(COLS))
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
        self._backlash = [e.offsets_rad for e in self.effects.backlash]
        self._acc = m.accelerations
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
        acc = self._acc
        a1, a2 = acc(p1, p2, w1, w2, i1, i2, q1, q2)
        if self.history._readers:
            self.history.append((p1, p2, w1, w2, a1, a2, i1, i2))
        # Heun (explicit trapezoid, RK2): predictor with the start slope, corrector with the mean slope
        h = 0.5 * dt_s
        v1 = w1 + a1 * dt_s
        v2 = w2 + a2 * dt_s
        b1, b2 = acc(p1 + w1 * dt_s, p2 + w2 * dt_s, v1, v2, i1, i2, q1, q2)
        phi[0] = p1 + h * (w1 + v1)
        phi[1] = p2 + h * (w2 + v2)
        om[0] = w1 + h * (a1 + b1)
        om[1] = w2 + h * (a2 + b2)
        self.acc[0] = a1
        self.acc[1] = a2
        self.current[0] = i1
        self.current[1] = i2
        if self._backlash:
            kt = self.torque_per_amp
            o1 = o2 = 0.0
            for f in self._backlash:
                a, b = f(kt * i1, kt * i2)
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
        W = m.reaction_wrench(phi, dphi, ddphi)
        for e in self.effects.plant:
            extra = e.wrench_extra(m, phi, dphi)
            if extra is not None:
                W = W + extra
        return W

    def energy_j(self) -> float:
        """Mechanical energy T + V of the true model at the current state [J]."""
        return float(self.model.energy(np.array([self.phi]), np.array([self.omega]))[0])
