"""The physics behind the simulated drives' encoders, as the drives' runtime sees it.

A plant has ``n_axes`` cranks; the runtime reads each crank's true angle (unwrapped, rad), computes every
drive's motor current from its quantised encoder, then advances the plant by one loop period with those
currents. A coupled plant (two cranks + wing, forces depending on both motors) implements the same
protocol; only :class:`RigidPlant` assumes independent axes.
"""

from __future__ import annotations

import math
from typing import Protocol, Sequence, runtime_checkable


@runtime_checkable
class Plant(Protocol):
    n_axes: int

    def crank_angle_rad(self, axis: int) -> float:
        """True crank angle of ``axis`` (rad, unwrapped)."""
        ...

    def crank_velocity_rad_s(self, axis: int) -> float:
        """True crank speed of ``axis`` (rad/s)."""
        ...

    def step(self, dt_s: float, motor_currents_a: Sequence[float]) -> None:
        """Advance by ``dt_s`` seconds with these motor currents (A), held constant over the step."""
        ...


class RigidPlant:
    """Independent rigid axes: ``J * theta'' = km * i * eta * I - d * theta'`` per axis, at the crank.

    Integrated exactly for a current held over the step (zero-order hold), so the step size does not
    change the answer. Defaults: J = m_eq * km * i * eta = 7.2e-4 kg m^2 (App. 1.2), km = 0.0205 Nm/A,
    i = 18, eta = 0.75 (Table 1); damping 0 (the report's quasi-static d = 0.04 Nms/rad is an option).
    """

    def __init__(self, n_axes: int = 2, inertia_kg_m2: float = 7.2e-4, km_nm_a: float = 0.0205,
                 gear_ratio: float = 18.0, gear_efficiency: float = 0.75, damping_nms_rad: float = 0.0) -> None:
        if not 1 <= int(n_axes) <= 64:
            raise ValueError(f"RigidPlant.n_axes must be within 1..64, got {n_axes}")
        for field, v in (("inertia_kg_m2", inertia_kg_m2), ("km_nm_a", km_nm_a), ("gear_ratio", gear_ratio)):
            if not v > 0:
                raise ValueError(f"RigidPlant.{field} must be > 0, got {v}")
        if not 0 < gear_efficiency <= 1:
            raise ValueError(f"RigidPlant.gear_efficiency must be within (0, 1], got {gear_efficiency}")
        if damping_nms_rad < 0:
            raise ValueError(f"RigidPlant.damping_nms_rad must be >= 0, got {damping_nms_rad}")
        self.n_axes = int(n_axes)
        self.inertia_kg_m2 = float(inertia_kg_m2)
        self.km_nm_a = float(km_nm_a)
        self.gear_ratio = float(gear_ratio)
        self.gear_efficiency = float(gear_efficiency)
        self.damping_nms_rad = float(damping_nms_rad)
        self.torque_per_amp = self.km_nm_a * self.gear_ratio * self.gear_efficiency  # Nm at the crank per A
        self.theta = [0.0] * self.n_axes
        self.omega = [0.0] * self.n_axes
        self.load_torque_nm = [0.0] * self.n_axes  # external torque at the crank (tests, simple effects)
        self._dt = -1.0
        self._coef = (0.0, 0.0, 0.0, 0.0)

    def crank_angle_rad(self, axis: int) -> float:
        return self.theta[axis]

    def crank_velocity_rad_s(self, axis: int) -> float:
        return self.omega[axis]

    def set_state(self, axis: int, angle_rad: float, velocity_rad_s: float = 0.0) -> None:
        self.theta[axis] = float(angle_rad)
        self.omega[axis] = float(velocity_rad_s)

    def _coefficients(self, dt: float) -> tuple[float, float, float, float]:
        """(e, (1-e)/a, dt, ...) for omega' = b - a*omega with a = d/J; exact ZOH solution."""
        J = self.inertia_kg_m2
        a = self.damping_nms_rad / J
        if a * dt < 1e-9:
            # no damping: omega += b dt; theta += omega dt + b dt^2/2
            return (1.0, dt, 0.5 * dt * dt, dt)
        e = math.exp(-a * dt)
        g = (1.0 - e) / a  # omega gain of b, and theta gain of omega0
        h = (dt - g) / a  # theta gain of b
        return (e, g, h, g)

    def step(self, dt_s: float, motor_currents_a) -> None:
        if dt_s != self._dt:
            self._dt = dt_s
            self._coef = self._coefficients(dt_s)
        e, g, h, g_theta = self._coef
        kt_j = self.torque_per_amp / self.inertia_kg_m2
        inv_j = 1.0 / self.inertia_kg_m2
        th = self.theta
        om = self.omega
        load = self.load_torque_nm
        for i in range(self.n_axes):
            b = kt_j * motor_currents_a[i] + load[i] * inv_j
            w = om[i]
            th[i] += g_theta * w + h * b
            om[i] = e * w + g * b
