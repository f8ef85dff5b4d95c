"""Candidate effect signatures: what each missing effect would add to a channel, per unit parameter.

A :class:`Candidate` is linear in its coefficients: ``contribution = columns @ coef``. Nonlinear physical
parameters (an amplitude and phase, a spring's rest point) come from the coefficients through
``to_physical``, and their 95 % intervals through the delta method (:mod:`rig.analysis.trace.refit`).
Bounds on the coefficients encode plausibility (friction dissipates: >= 0), because a wrong hypothesis shows
as an implausible value (residual-methods.md).

Names and parameter meanings are the simulator's effect vocabulary (DESIGN §3.2, ``sim_backends/effects.py``)
for the run tracer; the one-axis library (:func:`axis_library`) uses the same words where they apply.
The run-tracer libraries live in :mod:`rig.analysis.trace.runs`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

INF = np.inf


@dataclass(eq=False)
class Candidate:
    """One candidate effect: ``columns`` (n, k) regressors with coefficient names and bounds.

    ``to_physical(coef) -> {param: value}`` maps coefficients to the reported parameters (default: identity on
    ``coef_names``); ``fixed`` holds parameters that are part of the hypothesis, not fitted (an axis, a period
    count); ``group`` makes variants exclusive (only one per group is ever chosen); ``model_changes(phys)``
    optionally gives the nested model-parameter changes for the updated parameters file.
    """

    name: str
    target: str
    columns: np.ndarray
    coef_names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    to_physical: Callable[[np.ndarray], dict[str, float]] | None = None
    fixed: dict[str, float] = field(default_factory=dict)
    group: str = ""
    model_changes: Callable[[dict[str, float]], dict] | None = None

    def __post_init__(self) -> None:
        cols = np.asarray(self.columns, dtype=float)
        if cols.ndim == 1:
            cols = cols[:, None]
        self.columns = cols
        k = cols.shape[1]
        if not (len(self.coef_names) == len(self.lower) == len(self.upper) == k):
            raise ValueError(f"candidate {self.name!r}: {k} columns but {len(self.coef_names)} names, "
                             f"{len(self.lower)} lower and {len(self.upper)} upper bounds")
        if not self.group:
            self.group = self.name

    @property
    def k(self) -> int:
        return self.columns.shape[1]

    @property
    def label(self) -> str:
        extra = ",".join(f"{a}={b:g}" for a, b in self.fixed.items())
        return f"{self.name}[{extra}]" if extra else self.name

    def physical(self, coef: np.ndarray) -> dict[str, float]:
        coef = np.asarray(coef, dtype=float)
        if self.to_physical is None:
            return {n: float(c) for n, c in zip(self.coef_names, coef)}
        return {k: float(v) for k, v in self.to_physical(coef).items()}


def zero_velocity_mask(v: np.ndarray, fraction: float = 0.05) -> np.ndarray:
    """True where ``|v|`` is above ``fraction`` of its 95th percentile: the samples a Coulomb (sign v) fit may use.

    Noise around the discontinuity otherwise lets v, sign v and v|v| share the blame (residual-methods.md:
    Fc 22 % low unmasked)."""
    v = np.asarray(v, dtype=float)
    if v.ndim > 1:
        return np.all(zero_velocity_mask_cols(v, fraction), axis=1)
    scale = np.percentile(np.abs(v), 95.0)
    return np.abs(v) > fraction * scale


def zero_velocity_mask_cols(v: np.ndarray, fraction: float) -> np.ndarray:
    scale = np.percentile(np.abs(v), 95.0, axis=0)
    return np.abs(v) > fraction * scale[None, :]


def axis_library(x: np.ndarray, v: np.ndarray, target: str = "force") -> list[Candidate]:
    """Candidates for a one-axis dataset in force units (N or Nm), given position ``x`` and velocity ``v``.

    The force the input provides = inertia * a + what the axis adds, so each column is the extra force the
    input must supply:

    * ``viscous_friction``  ``c v``                     (``coefficient`` >= 0, N s/m or Nm s/rad)
    * ``coulomb_friction``  ``Fc sign v``               (``force`` >= 0)
    * ``asymmetric_friction`` ``Fc+ [v>0] - Fc- [v<0]``  (``force_pos``, ``force_neg`` >= 0)
    * ``offset``            ``F0``                      (``force``, any sign: gravity, a bias)
    * ``quadratic_drag``    ``k_d v|v|``                (``coefficient`` >= 0)
    * ``stiffness``         ``k (x - x0)``              (``stiffness`` >= 0; ``rest_position`` x0 = the mean
      position, reported as fixed: a spring to another point is this plus ``offset``, which is a separate term
      so the two never share one constant)
    """
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    s = np.sign(v)
    one = np.ones_like(v)

    x_mid = float(np.mean(x))

    return [
        Candidate("viscous_friction", target, v, ("coefficient",), (0.0,), (INF,)),
        Candidate("coulomb_friction", target, s, ("force",), (0.0,), (INF,), group="dry_friction"),
        Candidate("asymmetric_friction", target, np.stack([(v > 0) * 1.0, -1.0 * (v < 0)], axis=1),
                  ("force_pos", "force_neg"), (0.0, 0.0), (INF, INF), group="dry_friction"),
        Candidate("offset", target, one, ("force",), (-INF,), (INF,)),
        Candidate("quadratic_drag", target, v * np.abs(v), ("coefficient",), (0.0,), (INF,)),
        Candidate("stiffness", target, x - x_mid, ("stiffness",), (0.0,), (INF,), fixed={"rest_position": x_mid}),
    ]
