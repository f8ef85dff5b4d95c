"""Tare: the wrench of the setup at rest (its weight), measured once and subtracted from every sample.

:func:`measure_tare` averages ``seconds`` of *untared* wrench at the sensor origin and keeps the standard
deviation as the noise floor. A :class:`Tare` is tied to the calibration it was taken with (its id), so
subtracting it under other numbers is refused. Files are small and versioned (YAML or JSON by suffix).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import yaml

from drivers.fsm.daq import DaqBlock, DaqEndOfData
from drivers.fsm.transforms import AXES
from drivers.yaml_file import YamlFileError, read_yaml

TARE_FORMAT = "robird-fsm-tare"
TARE_VERSION = 1


class TareError(ValueError):
    """A tare file is invalid or a tare could not be measured."""


class TareMismatch(TareError):
    """The tare was taken with another calibration."""


@dataclass(frozen=True)
class Tare:
    """Mean wrench (6,) and its standard deviation (6,) at the sensor origin, N and N·m."""

    mean: np.ndarray
    std: np.ndarray
    n_samples: int
    t_ns: int                 # host-monotonic time of the first sample used
    calibration_id: str
    rate_hz: float = float("nan")
    created_utc: str = field(default_factory=lambda: time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))

    def __post_init__(self) -> None:
        for name in ("mean", "std"):
            a = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if a.shape != (6,) or not np.all(np.isfinite(a)):
                raise TareError(f"tare field '{name}' must be 6 finite numbers ({' '.join(AXES)}), got {a}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.n_samples < 1:
            raise TareError(f"tare field 'n_samples' must be >= 1, got {self.n_samples}")

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.rate_hz if self.rate_hz > 0 else float("nan")

    def check_calibration(self, calibration) -> None:
        """Raise :class:`TareMismatch` unless the tare was taken with ``calibration``."""
        if self.calibration_id != calibration.calibration_id:
            raise TareMismatch(f"tare was taken with calibration {self.calibration_id!r} but the reader uses "
                               f"{calibration.calibration_id!r}; take a new tare")

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": TARE_FORMAT,
            "version": TARE_VERSION,
            "calibration_id": self.calibration_id,
            "created_utc": self.created_utc,
            "t_ns": int(self.t_ns),
            "n_samples": int(self.n_samples),
            "rate_hz": float(self.rate_hz),
            "units": "N (fx fy fz), N*m (mx my mz), at the sensor origin",
            "mean": {k: float(v) for k, v in zip(AXES, self.mean)},
            "std": {k: float(v) for k, v in zip(AXES, self.std)},
        }


def tare_from_dict(d: Any, source: str = "<dict>") -> Tare:
    def fail(msg: str) -> TareError:
        return TareError(f"tare {source}: {msg}")

    if not isinstance(d, dict):
        raise fail("the document must be a mapping")
    if d.get("format") != TARE_FORMAT:
        raise fail(f"field 'format' is {d.get('format')!r}, expected {TARE_FORMAT!r}")
    if d.get("version") != TARE_VERSION:
        raise fail(f"field 'version' is {d.get('version')!r}; this program reads version {TARE_VERSION}")
    for key in ("calibration_id", "t_ns", "n_samples", "mean", "std"):
        if key not in d:
            raise fail(f"missing field '{key}'")
    vecs = {}
    for key in ("mean", "std"):
        m = d[key]
        if not isinstance(m, dict) or set(m) != set(AXES):
            raise fail(f"field '{key}' must map each of {', '.join(AXES)} to a number")
        try:
            vecs[key] = np.array([float(m[k]) for k in AXES])
        except (TypeError, ValueError):
            raise fail(f"field '{key}' has a value that is not a number") from None
    try:
        return Tare(mean=vecs["mean"], std=vecs["std"], n_samples=int(d["n_samples"]), t_ns=int(d["t_ns"]),
                    calibration_id=str(d["calibration_id"]), rate_hz=float(d.get("rate_hz", math.nan)),
                    created_utc=str(d.get("created_utc", "")))
    except (TypeError, ValueError) as exc:
        raise fail(str(exc)) from None


def save_tare(tare: Tare, path: str | Path) -> None:
    """YAML for ``.yaml``/``.yml``, JSON otherwise; written to a temporary file and renamed (never half a file)."""
    p = Path(path)
    d = tare.to_dict()
    text = yaml.safe_dump(d, sort_keys=False) if p.suffix.lower() in (".yaml", ".yml") else json.dumps(d, indent=2)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)


def load_tare(path: str | Path) -> Tare:
    p = Path(path)
    try:
        d = read_yaml(p)  # JSON is valid YAML
    except YamlFileError as exc:
        raise TareError(f"tare file {exc.path!r}: {exc.problem}") from None
    return tare_from_dict(d, source=str(p))


class _Accumulator:
    """Running mean / variance over columns (Chan et al. pairwise update; stable for long tares)."""

    def __init__(self) -> None:
        self.n = 0
        self.mean = np.zeros(6)
        self.m2 = np.zeros(6)

    def add(self, w: np.ndarray) -> None:
        nb = w.shape[1]
        if nb == 0:
            return
        mb = w.mean(axis=1)
        m2b = ((w - mb[:, None]) ** 2).sum(axis=1)
        delta = mb - self.mean
        n = self.n + nb
        self.mean = self.mean + delta * (nb / n)
        self.m2 = self.m2 + m2b + delta**2 * (self.n * nb / n)
        self.n = n


def measure_tare(reader_or_blocks, seconds: float, calibration=None) -> Tare:
    """Average ``seconds`` of untared wrench.

    ``reader_or_blocks``: an :class:`~drivers.fsm.reader.FsmReader` (reads from its source, ignoring any tare
    it has), or an iterable of untared ``WrenchBlock`` objects, or of ``DaqBlock`` objects (then
    ``calibration`` is required). The first ``seconds`` (rounded to whole samples) are used; fewer available
    samples raise :class:`TareError` naming how many were needed.
    """
    if not seconds > 0:
        raise TareError(f"tare duration must be > 0 s, got {seconds!r}")
    from drivers.fsm.reader import FsmReader, WrenchBlock

    if isinstance(reader_or_blocks, FsmReader):
        reader = reader_or_blocks
        calibration = reader.calibration

        def gen():
            while True:
                try:
                    yield reader.read_block(apply_tare=False)
                except DaqEndOfData:
                    return

        blocks: Iterable = gen()
    else:
        blocks = reader_or_blocks
    acc = _Accumulator()
    need: int | None = None
    t_ns = None
    rate = math.nan
    cal_id = calibration.calibration_id if calibration is not None else "unknown"
    for b in blocks:
        if isinstance(b, DaqBlock):
            if calibration is None:
                raise TareError("measure_tare: DAQ blocks need a calibration= to convert them")
            w = calibration.volts_to_origin @ b.volts
        elif isinstance(b, WrenchBlock):
            if b.tared:
                raise TareError("measure_tare: blocks are already tared; measure from untared blocks")
            w = b.wrench
        else:
            raise TareError(f"measure_tare: expected FsmReader, WrenchBlock or DaqBlock, got {type(b).__name__}")
        if need is None:
            rate = b.rate_hz
            need = max(int(round(seconds * rate)), 1)
            t_ns = b.t0_ns
        take = min(need - acc.n, w.shape[1])
        acc.add(w[:, :take])
        if acc.n >= need:
            break
    if need is None or acc.n < need:
        raise TareError(f"tare needs {need if need else 'some'} samples ({seconds} s) but the source gave "
                        f"{acc.n}; keep the DAQ running longer")
    std = np.sqrt(acc.m2 / (acc.n - 1)) if acc.n > 1 else np.zeros(6)
    return Tare(mean=acc.mean, std=std, n_samples=acc.n, t_ns=int(t_ns), calibration_id=cal_id, rate_hz=rate)
