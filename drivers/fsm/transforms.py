"""Moving a wrench between reference points (pure, vectorised).

A wrench is ``[Fx, Fy, Fz, Mx, My, Mz]`` in N and N·m, in the sensor frame. Arrays of wrenches have shape
``(6, n)`` (one column per sample); points are ``(3,)`` (fixed) or ``(n, 3)`` (one point per sample), in m.

The report's eq. 139 writes ``W_origin = B(x, y, z) · W_P``: the same force, and the moment about the origin
``M_O = M_P + r × F`` with ``r = (x, y, z)`` the point P. Moving the other way is ``M_P = M_O − r × F``,
which is what ``B⁻¹`` does; here it is done with a cross product, exactly, without any matrix inverse.

Only points are accepted: the wing centre is a function of the crank angles and belongs to ``rig.model``.
"""

from __future__ import annotations

import numpy as np

#: The report's body centre (§7 step 4), metres in the sensor frame.
BODY_CENTRE_M: tuple[float, float, float] = (0.0, 0.0, 0.13)

AXES: tuple[str, ...] = ("fx", "fy", "fz", "mx", "my", "mz")
AXIS_UNITS: tuple[str, ...] = ("N", "N", "N", "N·m", "N·m", "N·m")


class TransformError(ValueError):
    """A wrench or a point has the wrong shape."""


def matrix_B(x_m: float, y_m: float, z_m: float) -> np.ndarray:
    """Eq. 139: the 6×6 matrix with ``W_origin = B · W_P`` for the point P = (x, y, z) in m."""
    return np.array(
        [
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [0.0, -z_m, y_m, 1.0, 0.0, 0.0],
            [z_m, 0.0, -x_m, 0.0, 1.0, 0.0],
            [-y_m, x_m, 0.0, 0.0, 0.0, 1.0],
        ]
    )


def _as_wrench(wrench: np.ndarray) -> tuple[np.ndarray, bool]:
    w = np.asarray(wrench, dtype=np.float64)
    if w.ndim == 1:
        if w.shape[0] != 6:
            raise TransformError(f"wrench must have 6 components (fx fy fz mx my mz), got {w.shape[0]}")
        return w[:, None], True
    if w.ndim != 2 or w.shape[0] != 6:
        raise TransformError(f"wrench array must have shape (6, n), got {w.shape}")
    return w, False


def _as_points(point, n: int | None) -> np.ndarray:
    """Return the point(s) as an array of shape (3, n) or (3, 1)."""
    p = np.asarray(point, dtype=np.float64)
    if p.ndim == 1:
        if p.shape[0] != 3:
            raise TransformError(f"point must be (x, y, z) in m, got {p.shape[0]} values")
        return p[:, None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise TransformError(f"points must have shape (n, 3) (one (x, y, z) per sample), got {p.shape}")
    if n is not None and p.shape[0] != n:
        raise TransformError(f"points has {p.shape[0]} rows but the wrench has {n} samples; they must match")
    return p.T


def _moment_shift(w: np.ndarray, r: np.ndarray) -> np.ndarray:
    """r × F for columns of F = w[0:3] and r (3, n) or (3, 1)."""
    fx, fy, fz = w[0], w[1], w[2]
    x, y, z = r[0], r[1], r[2]
    return np.stack((y * fz - z * fy, z * fx - x * fz, x * fy - y * fx))


def wrench_at_point(wrench_origin: np.ndarray, point) -> np.ndarray:
    """The wrench at P from the wrench at the sensor origin (``B(P)⁻¹ · W_O``; report eqs. 62–63).

    ``wrench_origin``: (6,) or (6, n); ``point``: (3,) fixed or (n, 3) per sample, m.
    Returns the same shape as ``wrench_origin`` (a (6,) input with a fixed point gives (6,)).
    """
    w, single = _as_wrench(wrench_origin)
    r = _as_points(point, None if single else w.shape[1])
    if single and r.shape[1] != 1:
        w = np.broadcast_to(w, (6, r.shape[1]))
        single = False
    out = np.empty(np.broadcast_shapes(w.shape, (6, r.shape[1])))
    out[0:3] = w[0:3]
    out[3:6] = w[3:6] - _moment_shift(w, r)
    return out[:, 0] if single else out


def wrench_at_origin(wrench_point: np.ndarray, point) -> np.ndarray:
    """The wrench at the sensor origin from the wrench at P (``B(P) · W_P``, eq. 139). Shapes as above."""
    w, single = _as_wrench(wrench_point)
    r = _as_points(point, None if single else w.shape[1])
    if single and r.shape[1] != 1:
        w = np.broadcast_to(w, (6, r.shape[1]))
        single = False
    out = np.empty(np.broadcast_shapes(w.shape, (6, r.shape[1])))
    out[0:3] = w[0:3]
    out[3:6] = w[3:6] + _moment_shift(w, r)
    return out[:, 0] if single else out


def wrench_at_body_centre(wrench_origin: np.ndarray, body_centre_m=BODY_CENTRE_M) -> np.ndarray:
    """The wrench at the body centre (report §7 step 4: (0, 0, 0.13) m by default)."""
    return wrench_at_point(wrench_origin, body_centre_m)
