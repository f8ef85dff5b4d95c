"""Kinematics of the wing mechanism: two identical crank-coupler-rocker four-bars, the rockers are the wing pins.

Frames and angles (see docs/model.md for a sketch):

* FSM frame: origin at the force-sensor origin, ``z`` along the mounting axis towards the wing (vertical up in
  the wind tunnel, ``wing_up``), ``x`` the flow/thrust direction, ``y`` lateral (lift). The flap axis is
  parallel to ``x`` through the wing root ``(0, y_root, z_root)``.
* Four-bar frame ("fb"), one per side, in a plane ``x = x_k``: origin at the crank pivot O2, ``p`` axis along
  the ground line towards the rocker pivot O4 = (d, 0) (= the wing root). It is the FSM ``(y, z)`` plane rotated
  by ``ground_angle_rad``, so fb angles are right-handed about ``+x``.
* ``phi`` (drive crank angle, rad) -> fb crank angle ``phi + crank_zero_rad``; ``psi`` rocker (= pin) angle,
  ``beta`` coupler angle, all from the ground line.
* Flap of pin k: ``theta_k = psi_mid - flap_offset - psi_k`` (``psi_mid`` = centre of the rocker swing); the
  wing flap angle is ``theta = (theta_1 + theta_2) / 2``; ``theta > 0`` tilts the wing towards ``+y``; the
  wing centre (COM) is ``(0, y_root + L sin theta, z_root + L cos theta)`` (eq. 63 with ``cos`` in ``z``).
* Pin difference ``psi_1 - psi_2``; twist (chord pitch at the wing centre) ``atan(L (psi_1 - psi_2 - offset) /
  pin_spacing)``.

Positions are closed form (law of cosines, branch ``mechanism.branch``); velocities and accelerations come from
the first- and second-order geometric transfer functions ``dpsi/dphi``, ``d2psi/dphi2`` (and the same for the
coupler), derived from the loop closure ``a e^{i phi} + b e^{i beta} = d + c e^{i psi}``.

The vectorised functions accept numpy arrays (any shape) and broadcast; :class:`Geometry` also exposes the
scalar helpers the simulator uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

from rig.model.params import ModelParams


class FourBarState(NamedTuple):
    """Closed-form four-bar solution at fb crank angle ``phi_fb`` (arrays or floats).

    ``psi``/``beta`` rocker and coupler angles [rad]; ``dpsi``/``dbeta`` first-order and ``ddpsi``/``ddbeta``
    second-order geometric transfer functions (derivatives with respect to the crank angle).
    ``ax, ay`` crank pin A and ``bx, by`` rocker pin B in the fb frame [m].
    """

    psi: np.ndarray
    dpsi: np.ndarray
    ddpsi: np.ndarray
    beta: np.ndarray
    dbeta: np.ndarray
    ddbeta: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    bx: np.ndarray
    by: np.ndarray


class KinematicsError(ValueError):
    """The mechanism cannot be assembled at the requested position."""


@dataclass(frozen=True)
class Geometry:
    """Link lengths and placement, precomputed from :class:`ModelParams`. Build with :meth:`from_params`."""

    a: float
    b: float
    c: float
    d: float
    branch: int
    crank_zero: float
    gamma: float
    cos_g: float
    sin_g: float
    root_y: float
    root_z: float
    side_x: tuple[float, float]
    wing_l: float
    pin_spacing: float
    pin_offset: float
    flap_offset: float
    psi_min: float
    psi_max: float

    @property
    def psi_mid(self) -> float:
        """Centre of the rocker swing [rad]."""
        return 0.5 * (self.psi_min + self.psi_max)

    @property
    def rocker_swing_rad(self) -> float:
        return self.psi_max - self.psi_min

    @property
    def wing_delta(self) -> float:
        """Angle from the rocker arm to the wing (COM) direction, in the fb frame [rad]."""
        return 0.5 * math.pi - self.gamma - self.psi_mid + self.flap_offset

    @classmethod
    def from_params(cls, p: ModelParams) -> "Geometry":
        m = p.mechanism
        s = p.wing.pin_spacing_m
        g = cls(
            a=m.crank_m, b=m.coupler_m, c=m.rocker_m, d=m.ground_m, branch=int(m.branch),
            crank_zero=m.crank_zero_rad, gamma=m.ground_angle_rad,
            cos_g=math.cos(m.ground_angle_rad), sin_g=math.sin(m.ground_angle_rad),
            root_y=float(p.wing.root_yz_m[0]), root_z=float(p.wing.root_yz_m[1]),
            side_x=(0.5 * s, -0.5 * s), wing_l=p.wing.com_from_root_m, pin_spacing=s,
            pin_offset=p.wing.pin_offset_rad, flap_offset=p.wing.flap_offset_rad,
            psi_min=0.0, psi_max=0.0,
        )
        lo, hi = _rocker_extremes(g)
        return cls(**{**g.__dict__, "psi_min": lo, "psi_max": hi})

    # ----- scalar helpers -------------------------------------------------------------------------------
    def psi_scalar(self, phi_fb: float) -> float:
        """Rocker angle at fb crank angle ``phi_fb`` (plain floats)."""
        a, b, c, d = self.a, self.b, self.c, self.d
        ex = a * math.cos(phi_fb) - d
        ey = a * math.sin(phi_fb)
        r2 = ex * ex + ey * ey
        return math.pi + math.atan2(-ey, -ex) + self.branch * math.acos((c * c + r2 - b * b) / (2.0 * c * math.sqrt(r2)))

    def fb_to_fsm(self, p_fb: np.ndarray, q_fb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point in the fb frame -> (y, z) in the FSM frame [m]."""
        u = p_fb - self.d
        return (self.root_y + self.cos_g * u - self.sin_g * q_fb, self.root_z + self.sin_g * u + self.cos_g * q_fb)

    def rot_fb_to_fsm(self, vp: np.ndarray, vq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vector in the fb frame -> (y, z) components in the FSM frame."""
        return (self.cos_g * vp - self.sin_g * vq, self.sin_g * vp + self.cos_g * vq)


def fourbar_state(phi_fb, g: Geometry) -> FourBarState:
    """Position, first- and second-order transfer functions of one four-bar (numpy, broadcasts)."""
    phi_fb = np.asarray(phi_fb, dtype=float)
    a, b, c, d = g.a, g.b, g.c, g.d
    cph, sph = np.cos(phi_fb), np.sin(phi_fb)
    ax, ay = a * cph, a * sph
    ex, ey = ax - d, ay
    r2 = ex * ex + ey * ey
    cosb = (c * c + r2 - b * b) / (2.0 * c * np.sqrt(r2))
    if np.any(np.abs(cosb) > 1.0):
        raise KinematicsError("four-bar cannot close at some crank angles: check the link lengths")
    # ex < 0 always (d > a): measure the angle of O4->A from the -p axis so psi is continuous over a turn
    psi = math.pi + np.arctan2(-ey, -ex) + g.branch * np.arccos(cosb)
    cps, sps = np.cos(psi), np.sin(psi)
    bx, by = d + c * cps, c * sps
    ux, uy = (bx - ax) / b, (by - ay) / b  # (cos beta, sin beta)
    beta = np.arctan2(uy, ux)
    s_pb = sph * ux - cph * uy  # sin(phi - beta)
    c_pb = cph * ux + sph * uy  # cos(phi - beta)
    s_sb = sps * ux - cps * uy  # sin(psi - beta)
    c_sb = cps * ux + sps * uy  # cos(psi - beta)
    s_ps = sph * cps - cph * sps  # sin(phi - psi)
    c_ps = cph * cps + sph * sps  # cos(phi - psi)
    dpsi = a * s_pb / (c * s_sb)
    dbeta = a * s_ps / (b * s_sb)
    ddpsi = (a * c_pb + b * dbeta * dbeta - c * dpsi * dpsi * c_sb) / (c * s_sb)
    ddbeta = (a * c_ps + b * dbeta * dbeta * c_sb - c * dpsi * dpsi) / (b * s_sb)
    return FourBarState(psi, dpsi, ddpsi, beta, dbeta, ddbeta, ax, ay, bx, by)


def loop_closure_residual_m(phi_fb, g: Geometry) -> np.ndarray:
    """|A + b e^{i beta} - B| and | |B - O4| - c | summed [m]; ~0 when the positions are right."""
    st = fourbar_state(phi_fb, g)
    r1 = np.hypot(st.ax + g.b * np.cos(st.beta) - st.bx, st.ay + g.b * np.sin(st.beta) - st.by)
    r2 = np.abs(np.hypot(st.bx - g.d, st.by) - g.c)
    return r1 + r2


def _rocker_extremes(g: Geometry) -> tuple[float, float]:
    phi = np.linspace(0.0, 2.0 * math.pi, 3601)
    st = fourbar_state(phi, g)
    psi = st.psi
    out = []
    for idx in (int(np.argmin(psi)), int(np.argmax(psi))):
        lo, hi = phi[max(idx - 1, 0)], phi[min(idx + 1, len(phi) - 1)]
        f = lambda x: float(fourbar_state(x, g).dpsi)  # noqa: E731
        if f(lo) * f(hi) < 0.0:
            x = brentq(f, lo, hi, xtol=1e-13)
        else:
            x = phi[idx]
        out.append(float(fourbar_state(x, g).psi))
    return out[0], out[1]


# ----- wing-level kinematics ------------------------------------------------------------------------------


class WingKinematics(NamedTuple):
    """Wing motion for crank angles ``phi`` of shape (n, 2) (drive angles, rad) -- every field (n,) or (n, 2).

    ``pin_rad`` (n,2) rocker (pin) angles; ``pin_flap_rad`` (n,2) flap of each pin; ``flap_rad`` wing flap;
    ``pin_diff_rad`` psi_1 - psi_2; ``twist_rad`` chord pitch at the wing centre; ``dpin_dphi`` (n,2) and
    ``d2pin_dphi2`` (n,2) per-side transfer functions; ``flap_rate_rad_s``/``flap_acc_rad_s2`` when rates given.
    """

    pin_rad: np.ndarray
    pin_flap_rad: np.ndarray
    flap_rad: np.ndarray
    pin_diff_rad: np.ndarray
    twist_rad: np.ndarray
    dpin_dphi: np.ndarray
    d2pin_dphi2: np.ndarray
    flap_rate_rad_s: np.ndarray | None
    flap_acc_rad_s2: np.ndarray | None


def _as_n2(x, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2) (columns: crank 1, crank 2), got {arr.shape}")
    return arr


def wing_kinematics(phi, g: Geometry, dphi=None, ddphi=None) -> WingKinematics:
    """Pin, flap and twist angles (and flap rate/acceleration when ``dphi``/``ddphi`` are given)."""
    phi = _as_n2(phi, "phi")
    st = fourbar_state(phi + g.crank_zero, g)
    pin = st.psi
    pin_flap = g.psi_mid - g.flap_offset - pin
    flap = pin_flap.mean(axis=1)
    diff = pin[:, 0] - pin[:, 1]
    twist = np.arctan2(g.wing_l * (diff - g.pin_offset), g.pin_spacing) if g.pin_spacing > 0 else np.zeros_like(diff)
    rate = acc = None
    if dphi is not None:
        dphi = _as_n2(dphi, "dphi")
        rate = -(st.dpsi * dphi).mean(axis=1)
        if ddphi is not None:
            ddphi = _as_n2(ddphi, "ddphi")
            acc = -(st.dpsi * ddphi + st.ddpsi * dphi * dphi).mean(axis=1)
    return WingKinematics(pin, pin_flap, flap, diff, twist, st.dpsi, st.ddpsi, rate, acc)


def wing_centre_m(flap_rad, root_yz_m=(0.025, 0.142), com_from_root_m: float = 0.2) -> np.ndarray:
    """Wing centre (COM) in FSM coordinates, shape (n, 3) [m]: (0, y_r + L sin theta, z_r + L cos theta).

    The report's §7 prints ``z = 0.2 sin(theta) + 0.142``; with the wing vertical (up) at theta = 0 and flapping in
    the y-z plane about an axis parallel to x through the root, the z coordinate must use ``cos`` (decision).
    """
    th = np.atleast_1d(np.asarray(flap_rad, dtype=float))
    out = np.empty(th.shape + (3,))
    out[..., 0] = 0.0
    out[..., 1] = root_yz_m[0] + com_from_root_m * np.sin(th)
    out[..., 2] = root_yz_m[1] + com_from_root_m * np.cos(th)
    return out


def phase_sweep(g: Geometry, phs_rad: float, n: int = 7201) -> dict[str, float]:
    """Flap range and pin difference over one crank turn with crank 2 lagging crank 1 by ``phs_rad``.

    Returns ``flap_max_rad``, ``flap_min_rad``, ``pin_diff_max_rad`` (max |psi_1 - psi_2|), ``rocker_swing_rad``,
    ``max_transmission`` (max |dpsi/dphi|).
    """
    phi1 = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    phi = np.stack([phi1, phi1 - phs_rad], axis=1)
    wk = wing_kinematics(phi, g)
    diff = (wk.pin_diff_rad + math.pi) % (2.0 * math.pi) - math.pi
    return {
        "flap_max_rad": float(wk.flap_rad.max()),
        "flap_min_rad": float(wk.flap_rad.min()),
        "pin_diff_max_rad": float(np.abs(diff).max()),
        "rocker_swing_rad": g.rocker_swing_rad,
        "max_transmission": float(np.abs(wk.dpin_dphi[:, 0]).max()),
    }


def flap_zero_crank_angle(g: Geometry, stroke: str = "rising") -> float:
    """Drive crank angle in [0, 2 pi) where one pin's flap crosses zero on the given stroke.

    ``rising``: flap increases with the crank angle there (dpsi/dphi < 0); ``falling``: it decreases.
    """
    if stroke not in ("rising", "falling"):
        raise ValueError(f"stroke must be 'rising' or 'falling', got {stroke!r}")
    target = g.psi_mid - g.flap_offset

    def f(phi: float) -> float:
        return g.psi_scalar(phi + g.crank_zero) - target

    grid = np.linspace(0.0, 2.0 * math.pi, 721)
    vals = [f(x) for x in grid]
    for k in range(len(grid) - 1):
        if vals[k] == 0.0 or vals[k] * vals[k + 1] < 0.0:
            x = brentq(f, grid[k], grid[k + 1], xtol=1e-14)
            slope = float(fourbar_state(x + g.crank_zero, g).dpsi)
            if (stroke == "rising") == (slope < 0.0):
                return float(x % (2.0 * math.pi))
    raise KinematicsError(f"no {stroke} flap-zero crossing: flap_offset_rad is outside the rocker swing")
