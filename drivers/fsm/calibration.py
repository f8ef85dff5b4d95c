"""FSM calibration: the report's matrices S, A(a, b), B(x, y, z) and the one 6×6 conversion matrix.

Report App. 8.1:

- eq. 140  ``V = S · F_n``        load-cell volts from the six flexure forces (S in V/N)
- eq. 138  ``W_O = A(a, b) · F_n``  wrench at the sensor origin from the flexure forces
- eq. 139  ``W_O = B(P) · W_P``     wrench at the origin from the wrench at point P
- eq. 141  ``W_P = B⁻¹ · A · S⁻¹ · V``

The product is precomputed once as a single 6×6 matrix so a block of samples costs one matmul. ``S`` is
near-diagonal (condition number ≈ 1.1), so ``A · S⁻¹`` is formed with ``np.linalg.solve(S.T, A.T).T``
(no explicit inverse); the point matrix is applied with ``solve(B, ·)`` as well. The inverse direction
(``V = S · A⁻¹ · B · W_P``, used by the simulator to synthesise voltages) uses ``solve(A, B)``.

The calibration is data: :func:`load_calibration` reads a small YAML file (see ``calibration_default.yaml``,
installed as package data, = the report's values) and validates every field with a precise message.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers.fsm.transforms import matrix_B
from drivers.yaml_file import YamlFileError, read_yaml

FORMAT_NAME = "robird-fsm-calibration"
FORMAT_VERSION = 1
DEFAULT_CALIBRATION_RESOURCE = "calibration_default.yaml"


class CalibrationError(ValueError):
    """A calibration file or value is invalid; the message names the field and what is allowed."""


def matrix_A(a_m: float, b_m: float) -> np.ndarray:
    """Eq. 138: wrench at the sensor origin = A · flexure forces, for the flexure offsets a, b in m."""
    a, b = float(a_m), float(b_m)
    return np.array(
        [
            [0.0, 0.0, 0.0, -1.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, -1.0],
            [1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
            [0.0, b, -b, 0.0, 0.0, 0.0],
            [-a, a, a, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, b, -b, 0.0],
        ]
    )


@dataclass(frozen=True)
class Ranges:
    """Measurement ranges: wrench components (symmetric, at the sensor origin) and the DAQ input volts."""

    force_n: float = 50.0
    moment_nm: float = 8.0
    voltage_min_v: float = -10.0
    voltage_max_v: float = 10.0

    def wrench_limits(self) -> np.ndarray:
        """Per-axis limits (6,), [N, N, N, N·m, N·m, N·m]."""
        f, m = self.force_n, self.moment_nm
        return np.array([f, f, f, m, m, m])


@dataclass(frozen=True)
class Calibration:
    """A validated FSM calibration with its precomputed conversion matrices.

    ``S`` (6×6, V/N), ``a_m``/``b_m`` (m), ``ranges``. Use :meth:`volts_to_wrench` /
    :meth:`wrench_to_volts`; :attr:`volts_to_origin` is the 6×6 matrix ``A · S⁻¹`` (N or N·m per V).
    """

    S: np.ndarray
    a_m: float
    b_m: float
    ranges: Ranges = field(default_factory=Ranges)
    name: str = "unnamed"
    description: str = ""
    resolution: dict[str, float] = field(default_factory=dict)
    source_path: str | None = None

    def __post_init__(self) -> None:
        S = _validate_matrix(self.S, "S")
        for fname in ("a_m", "b_m"):
            _validate_positive(getattr(self, fname), fname, upper=10.0)
        object.__setattr__(self, "S", S)
        S.setflags(write=False)
        A = matrix_A(self.a_m, self.b_m)
        A.setflags(write=False)
        object.__setattr__(self, "A", A)
        # W_O = A · S⁻¹ · V  ->  (A S⁻¹)ᵀ = S⁻ᵀ Aᵀ = solve(Sᵀ, Aᵀ)
        to_origin = np.linalg.solve(S.T, A.T).T
        to_origin.setflags(write=False)
        object.__setattr__(self, "volts_to_origin", to_origin)
        # V = S · A⁻¹ · W_O
        from_origin = S @ np.linalg.solve(A, np.eye(6))
        from_origin.setflags(write=False)
        object.__setattr__(self, "origin_to_volts", from_origin)

    # -- identity -----------------------------------------------------------------------------------------
    @property
    def calibration_id(self) -> str:
        """``name@digest``: the digest covers S, a, b, so a tare taken with other numbers is detected."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.S, dtype="<f8").tobytes())
        h.update(np.array([self.a_m, self.b_m], dtype="<f8").tobytes())
        return f"{self.name}@{h.hexdigest()[:12]}"

    # -- matrices -----------------------------------------------------------------------------------------
    def volts_to_point_matrix(self, point_m) -> np.ndarray:
        """Eq. 141 as one 6×6 matrix ``B(P)⁻¹ · A · S⁻¹`` for a fixed point P = (x, y, z) m."""
        B = matrix_B(*_point3(point_m))
        return np.linalg.solve(B, self.volts_to_origin)

    def point_to_volts_matrix(self, point_m) -> np.ndarray:
        """The inverse of eq. 141: ``S · A⁻¹ · B(P)`` (volts from a wrench at P)."""
        B = matrix_B(*_point3(point_m))
        return self.S @ np.linalg.solve(self.A, B)

    def condition_numbers(self, point_m=None) -> dict[str, float]:
        """2-norm condition numbers of S, A and the total volts→wrench matrix (at the origin or at P).

        The totals mix N and N·m, so their value depends on the units; they are reported for comparison
        between calibrations, not as an absolute accuracy figure.
        """
        total = self.volts_to_origin if point_m is None else self.volts_to_point_matrix(point_m)
        return {
            "S": float(np.linalg.cond(self.S)),
            "A": float(np.linalg.cond(self.A)),
            "total": float(np.linalg.cond(total)),
        }

    # -- conversions --------------------------------------------------------------------------------------
    def volts_to_wrench(self, volts: np.ndarray, point_m=None) -> np.ndarray:
        """Wrench (6,) or (6, n) from load-cell volts (6,) or (6, n); at the origin, or at a fixed point
        (3,) m, or at one point per sample ((n, 3) m)."""
        v = _as_6(volts, "volts")
        if point_m is None:
            return self.volts_to_origin @ v
        p = np.asarray(point_m, dtype=np.float64)
        if p.ndim == 1:
            return self.volts_to_point_matrix(p) @ v
        from drivers.fsm.transforms import wrench_at_point

        return wrench_at_point(self.volts_to_origin @ v, p)

    def wrench_to_volts(self, wrench: np.ndarray, point_m=None) -> np.ndarray:
        """Load-cell volts from a wrench at the origin (or at a fixed point / per-sample points)."""
        w = _as_6(wrench, "wrench")
        if point_m is None:
            return self.origin_to_volts @ w
        p = np.asarray(point_m, dtype=np.float64)
        if p.ndim == 1:
            return self.point_to_volts_matrix(p) @ w
        from drivers.fsm.transforms import wrench_at_origin

        return self.origin_to_volts @ wrench_at_origin(w, p)

    def flexure_forces(self, volts: np.ndarray) -> np.ndarray:
        """The six flexure (load-cell) forces F_n in N: ``S⁻¹ · V`` (eq. 140)."""
        return np.linalg.solve(self.S, _as_6(volts, "volts"))

    # -- serialisation ------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The YAML/JSON form (loadable by :func:`calibration_from_dict`)."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "description": self.description,
            "units": {"S": "V/N", "geometry": "m", "force": "N", "moment": "N*m", "voltage": "V"},
            "S": [[float(x) for x in row] for row in self.S],
            "a_m": float(self.a_m),
            "b_m": float(self.b_m),
            "ranges": {
                "force_n": self.ranges.force_n,
                "moment_nm": self.ranges.moment_nm,
                "voltage_min_v": self.ranges.voltage_min_v,
                "voltage_max_v": self.ranges.voltage_max_v,
            },
            "resolution": dict(self.resolution),
        }


# ----------------------------------------------------------------------------------------------------------
# loading and validation


def default_calibration() -> Calibration:
    """The report's calibration (App. 8.1, App. 5.2.1), shipped as package data."""
    text = resources.files("drivers.fsm").joinpath(DEFAULT_CALIBRATION_RESOURCE).read_text(encoding="utf-8")
    return calibration_from_dict(yaml.safe_load(text), source=f"package:drivers.fsm/{DEFAULT_CALIBRATION_RESOURCE}")


def load_calibration(path: str | Path | None = None) -> Calibration:
    """Load and validate a calibration YAML (or JSON) file; ``None`` gives :func:`default_calibration`."""
    if path is None:
        return default_calibration()
    p = Path(path)
    try:
        data = read_yaml(p)  # JSON is valid YAML
    except YamlFileError as exc:
        raise CalibrationError(f"calibration file {exc.path!r}: {exc.problem}") from None
    return calibration_from_dict(data, source=str(p))


_KNOWN_KEYS = {"format", "version", "name", "description", "units", "S", "a_m", "b_m", "ranges",
               "resolution", "accuracy"}
_EXPECTED_UNITS = {"S": "V/N", "geometry": "m", "force": "N", "moment": "N*m", "voltage": "V"}
_RANGE_KEYS = ("force_n", "moment_nm", "voltage_min_v", "voltage_max_v")


def calibration_from_dict(data: Any, source: str = "<dict>") -> Calibration:
    """Validate a parsed calibration document; errors say ``<source>: field '<name>' ...``."""

    def fail(msg: str) -> CalibrationError:
        return CalibrationError(f"calibration {source}: {msg}")

    if not isinstance(data, dict):
        raise fail("the document must be a mapping with keys S, a_m, b_m (and optionally ranges, units, name)")
    unknown = sorted(set(map(str, data)) - _KNOWN_KEYS)
    if unknown:
        raise fail(f"unknown field(s) {', '.join(unknown)}; allowed: {', '.join(sorted(_KNOWN_KEYS))}")
    fmt = data.get("format", FORMAT_NAME)
    if fmt != FORMAT_NAME:
        raise fail(f"field 'format' is {fmt!r}, expected {FORMAT_NAME!r}")
    version = data.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise fail(f"field 'version' is {version!r}; this program reads version {FORMAT_VERSION}")
    for key in ("S", "a_m", "b_m"):
        if key not in data:
            raise fail(f"missing field '{key}'")
    units = data.get("units") or {}
    if not isinstance(units, dict):
        raise fail("field 'units' must be a mapping like {S: V/N, geometry: m}")
    for key, value in units.items():
        if key not in _EXPECTED_UNITS:
            raise fail(f"field 'units.{key}' is not known; allowed keys: {', '.join(_EXPECTED_UNITS)}")
        if str(value).replace(" ", "") != _EXPECTED_UNITS[key]:
            raise fail(f"field 'units.{key}' is {value!r}; only {_EXPECTED_UNITS[key]!r} is supported "
                       "(convert the numbers to SI)")
    try:
        S = _validate_matrix(data["S"], "S")
    except CalibrationError as exc:
        raise fail(str(exc)) from None
    a_m = _number(data["a_m"], "a_m", fail)
    b_m = _number(data["b_m"], "b_m", fail)
    for key, val in (("a_m", a_m), ("b_m", b_m)):
        if not 0.0 < val <= 10.0:
            raise fail(f"field '{key}' = {val} m is outside the allowed range (0, 10] m")
    ranges = _parse_ranges(data.get("ranges"), fail)
    resolution = data.get("resolution") or {}
    if not isinstance(resolution, dict):
        raise fail("field 'resolution' must be a mapping like {force_n: 0.009, moment_nm: 0.0015}")
    res = {str(k): _number(v, f"resolution.{k}", fail) for k, v in resolution.items()}
    name = data.get("name", "unnamed")
    if not isinstance(name, str) or not name.strip():
        raise fail("field 'name' must be a non-empty string")
    try:
        return Calibration(S=S, a_m=a_m, b_m=b_m, ranges=ranges, name=name.strip(),
                           description=str(data.get("description", "")), resolution=res, source_path=source)
    except CalibrationError as exc:
        raise fail(str(exc)) from None


def save_calibration(cal: Calibration, path: str | Path) -> None:
    """Write ``cal`` as YAML (``.yaml``/``.yml``) or JSON (any other suffix)."""
    import json

    p = Path(path)
    d = cal.to_dict()
    text = yaml.safe_dump(d, sort_keys=False) if p.suffix.lower() in (".yaml", ".yml") else json.dumps(d, indent=2)
    p.write_text(text, encoding="utf-8")


def _parse_ranges(raw: Any, fail) -> Ranges:
    if raw is None:
        return Ranges()
    if not isinstance(raw, dict):
        raise fail("field 'ranges' must be a mapping with force_n, moment_nm, voltage_min_v, voltage_max_v")
    unknown = sorted(set(map(str, raw)) - set(_RANGE_KEYS))
    if unknown:
        raise fail(f"unknown field(s) ranges.{', ranges.'.join(unknown)}; allowed: {', '.join(_RANGE_KEYS)}")
    vals = {k: _number(raw[k], f"ranges.{k}", fail) for k in _RANGE_KEYS if k in raw}
    r = Ranges(**vals)
    for key, lim in (("force_n", 1e4), ("moment_nm", 1e3)):
        v = getattr(r, key)
        if not 0.0 < v <= lim:
            raise fail(f"field 'ranges.{key}' = {v} is outside the allowed range (0, {lim:g}]")
    if not -100.0 <= r.voltage_min_v < r.voltage_max_v <= 100.0:
        raise fail(f"fields 'ranges.voltage_min_v' = {r.voltage_min_v} and 'ranges.voltage_max_v' = "
                   f"{r.voltage_max_v} must satisfy -100 <= min < max <= 100 V")
    return r


def _number(value: Any, name: str, fail) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(f"field '{name}' must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise fail(f"field '{name}' must be finite, got {value!r}")
    return v


def _validate_positive(value: float, name: str, upper: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < float(value) <= upper:
        raise CalibrationError(f"field '{name}' = {value!r} is outside the allowed range (0, {upper:g}] m")


def _validate_matrix(value: Any, name: str) -> np.ndarray:
    """A finite, well-conditioned 6×6 float matrix, with a precise message otherwise."""
    if isinstance(value, np.ndarray):
        rows = value.tolist() if value.ndim == 2 else None
        if rows is None:
            raise CalibrationError(f"field '{name}' must be a 6×6 matrix, got an array of shape {value.shape}")
    else:
        rows = value
    if not isinstance(rows, (list, tuple)) or len(rows) != 6:
        n = len(rows) if isinstance(rows, (list, tuple)) else type(rows).__name__
        raise CalibrationError(f"field '{name}' must be a list of 6 rows of 6 numbers, got {n} rows")
    for i, row in enumerate(rows):
        if not isinstance(row, (list, tuple)) or len(row) != 6:
            n = len(row) if isinstance(row, (list, tuple)) else type(row).__name__
            raise CalibrationError(f"field '{name}' row {i + 1} must have 6 numbers, got {n}")
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)) or not math.isfinite(x):
                raise CalibrationError(f"field '{name}' row {i + 1} column {j + 1} must be a finite number, got {x!r}")
    m = np.array(rows, dtype=np.float64)
    cond = np.linalg.cond(m)
    if not np.isfinite(cond) or cond > 1e8:
        raise CalibrationError(f"field '{name}' is singular or nearly so (condition number {cond:.3g} > 1e8); "
                               "check the matrix for a copy error")
    return m


def _as_6(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape[:1] != (6,) or a.ndim > 2:
        raise CalibrationError(f"{name} must have shape (6,) or (6, n), got {a.shape}")
    return a


def _point3(point_m) -> tuple[float, float, float]:
    p = np.asarray(point_m, dtype=np.float64)
    if p.shape != (3,):
        raise CalibrationError(f"point must be (x, y, z) in m, got shape {p.shape}")
    return float(p[0]), float(p[1]), float(p[2])


__all__ = [
    "Calibration", "CalibrationError", "Ranges", "calibration_from_dict",
    "default_calibration", "load_calibration", "matrix_A", "matrix_B", "save_calibration",
]
