"""Candidate effect signatures: what each missing effect would add to a channel, per unit parameter.

A :class:`Candidate` is linear in its coefficients: ``contribution = columns @ coef``. Nonlinear physical
parameters (an amplitude and phase, a spring's rest point) come from the coefficients through
``to_physical``, and their standard deviations through the delta method (:mod:`rig.analysis.trace.engine`).
Bounds on the coefficients encode plausibility (friction dissipates: >= 0): a wrong hypothesis shows as an
implausible value, and an estimate that ends on a bound is rejected.

The run tracer's candidates use the simulator's effect vocabulary (``sim_backends/effects.py``) and live in
:mod:`rig.analysis.trace.rig_library`; the one-axis library (:func:`axis_library`) is here.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

INF = np.inf


@dataclass(eq=False)
class Candidate:
    """One candidate effect: ``columns`` (n, k) regressors on the fit rows with coefficient names and bounds.

    ``to_physical(coef) -> {param: value}`` maps coefficients to the reported parameters (default: identity on
    ``coef_names``); ``fixed`` holds parameters that are part of the hypothesis, not fitted (an axis, a period
    count); ``group`` makes variants exclusive (one per group in the model; a variant may replace another);
    ``model_changes(phys, sigma)`` optionally gives the nested model-parameter changes for the updated parameters
    file (``sigma``: the parameters' standard deviations). ``start``: for a candidate that changes a value the
    model already has (friction identified by ``rig identify``), that value and its 1-sigma per part and direction
    (``{"value": {"crank1": {"positive": ..., "negative": ...}}, "sigma": {...}}``); the report gives it and
    the total beside the change (:func:`~rig.analysis.trace.runs.start_and_total`).

    ``build(prediction, coef) -> columns``: for an effect that acts on the model's output (a gain, a delay,
    cross-talk), the columns computed from the current model's prediction on the fit rows (``coef`` is the
    current estimate, None at first: a delay's secant is taken there); ``columns`` is then None.
    ``on_input``: a ``build`` that does not read the prediction (a column that depends on the candidate's own
    estimate, such as a crank zero offset's second-order column): its part of the model is in the prediction the
    output-acting candidates are built on, as a static column's is.
    ``joint_test``: decide significance of the coefficients together (an amplitude and phase as a sine and
    cosine pair) instead of one by one. ``additive``: a term the measurement chain adds after the sensor's gain
    and timing (an amplifier offset or drift, mains hum): the output-acting candidates are not built on it.
    ``content_hz``: the highest frequency the effect puts into the channel (a ripple's, a hum's; None: within the
    motion's band). Above the fit rows' Nyquist frequency its column is an alias at an arbitrary frequency, a
    look-alike of whatever else lies there, so it is not a candidate (:func:`in_reach`).
    """

    name: str
    target: str
    columns: np.ndarray | None
    coef_names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    to_physical: Callable[[np.ndarray], dict[str, float]] | None = None
    fixed: dict[str, float] = field(default_factory=dict)
    group: str = ""
    model_changes: Callable[..., dict] | None = None
    build: Callable[[np.ndarray, np.ndarray | None], np.ndarray] | None = None
    on_input: bool = False
    joint_test: bool = False
    additive: bool = False
    raw: np.ndarray | None = field(default=None, repr=False)
    content_hz: float | None = None
    start: dict | None = None

    def __post_init__(self) -> None:
        if self.columns is not None:
            cols = np.asarray(self.columns, dtype=float)
            if cols.ndim == 1:
                cols = cols[:, None]
            self.columns = cols
            k = cols.shape[1]
        else:
            if self.build is None:
                raise ValueError(f"candidate {self.name!r}: give columns or build")
            k = len(self.coef_names)
        if not (len(self.coef_names) == len(self.lower) == len(self.upper) == k):
            raise ValueError(f"candidate {self.name!r}: {k} columns but {len(self.coef_names)} names, "
                             f"{len(self.lower)} lower and {len(self.upper)} upper bounds")
        if not self.group:
            self.group = self.name

    @property
    def k(self) -> int:
        return len(self.coef_names)

    @property
    def label(self) -> str:
        extra = ",".join(f"{a}={b:g}" for a, b in self.fixed.items())
        return f"{self.name}[{extra}]" if extra else self.name

    def physical(self, coef: np.ndarray) -> dict[str, float]:
        coef = np.asarray(coef, dtype=float)
        if self.to_physical is None:
            return {n: float(c) for n, c in zip(self.coef_names, coef)}
        return {k: float(v) for k, v in self.to_physical(coef).items()}

    def reduced(self, reduce: Callable[[np.ndarray], np.ndarray]) -> "Candidate":
        """A copy with its columns passed through ``reduce`` (the processing path's decimation and row
        selection); the copy keeps the full-rate columns as ``raw``."""
        c = copy.copy(self)
        c.raw = self.columns
        c.columns = reduce(self.columns)
        return c


#: a candidate is within reach when its content is below this fraction of the fit rows' Nyquist frequency (the
#: passband edge of the decimation's anti-alias filter)
REACH_FRACTION = 0.8


def in_reach(cands: list[Candidate], nyquist_hz: float) -> tuple[list[Candidate], list[dict]]:
    """Split ``cands`` into those the fit rows resolve and, for the rest, ``{"name", "content_hz",
    "limit_hz"}``: a column whose content lies above ``REACH_FRACTION`` x the Nyquist frequency is sampled as an
    alias -- a sinusoid at a frequency set by the sample rate, not by the effect -- that fits whatever else the
    residual has there (on the rig: the beat of the drives' 4 kHz loop with the telemetry rate in the PX time
    stamps), so no estimate of it means anything."""
    lim = REACH_FRACTION * float(nyquist_hz)
    keep, out = [], []
    for c in cands:
        if c.content_hz is not None and c.content_hz > lim:
            out.append({"name": c.label, "content_hz": float(c.content_hz), "limit_hz": lim})
        else:
            keep.append(c)
    return keep, out


def zero_velocity_mask_cols(v: np.ndarray, fraction: float) -> np.ndarray:
    """Per column: True where ``|v|`` is above ``fraction`` of its 95th percentile, the samples a Coulomb
    (sign v) fit may use (noise around the discontinuity otherwise lets v, sign v and v|v| share the blame)."""
    scale = np.percentile(np.abs(v), 95.0, axis=0)
    return np.abs(v) > fraction * scale[None, :]


@dataclass(frozen=True)
class AxisScales:
    """Constants of the one-axis library, taken from the identification data and kept for a test dataset:
    ``v_scale`` (95th percentile of |v|), ``v_rest`` (standstill below it), ``x_min``, ``travel``."""

    v_scale: float
    v_rest: float
    x_min: float
    travel: float

    #: fractions of v_scale of the Stribeck velocities tried
    STRIBECK = (0.05, 0.1, 0.2)
    #: periods over the travel of the position-dependent (cogging-like) terms tried
    RIPPLE = (1, 2, 3, 4, 6, 8)

    def as_dict(self) -> dict:
        return {"v_scale": self.v_scale, "v_rest": self.v_rest, "x_min": self.x_min, "travel": self.travel}


def axis_library(x: np.ndarray, v: np.ndarray, sc: AxisScales, target: str = "force") -> list[Candidate]:
    """Candidates for a one-axis dataset in force units (N or Nm), at full rate, given position ``x`` and
    velocity ``v``. Each column is the extra force the input must supply. ``s(v)`` is the direction of motion
    (+1, -1, and 0 at standstill ``|v| <= v_rest``: friction at rest is not modelled):

    * ``viscous_friction``    ``c v``                         (``coefficient`` >= 0)
    * ``asymmetric_viscous``  ``c+ v [v>0] + c- v [v<0]``     (``coefficient_pos``, ``coefficient_neg`` >= 0)
    * ``coulomb_friction``    ``Fc s(v)``                      (``force`` >= 0)
    * ``asymmetric_friction`` ``Fc+ [s=+1] - Fc- [s=-1]``      (``force_pos``, ``force_neg`` >= 0)
    * ``offset``              ``F0``                           (any sign: gravity, a cable, a current bias)
    * ``stribeck``            ``dF s(v) exp(-(v/vs)^2)``       (``excess_force`` >= 0; vs = 5, 10, 20 % of v_scale)
    * ``quadratic_drag``      ``k v|v|``                       (``coefficient`` >= 0)
    * ``stiffness``           ``k (x - x_mid)``                (``stiffness`` >= 0, ``rest_position`` = mid-travel)
    * ``position_ripple``     ``A sin(2 pi p (x - x_min)/travel + phase)`` (p = 1..8 periods over the travel:
      cogging, a screw's pitch error, a cable's weight)

    Variants of one group (``viscous``: symmetric/asymmetric; ``dry_friction``; ``stribeck``;
    ``position_ripple``) exclude each other; a variant may replace another when held-out data prefer it.
    """
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    pos = (v > sc.v_rest) * 1.0
    neg = (v < -sc.v_rest) * 1.0
    s = pos - neg
    one = np.ones_like(v)
    x_mid = sc.x_min + 0.5 * sc.travel
    out = [
        Candidate("viscous_friction", target, v, ("coefficient",), (0.0,), (INF,), group="viscous"),
        Candidate("asymmetric_viscous", target, np.stack([v * (v > 0), v * (v < 0)], axis=1),
                  ("coefficient_pos", "coefficient_neg"), (0.0, 0.0), (INF, INF), group="viscous"),
        Candidate("coulomb_friction", target, s, ("force",), (0.0,), (INF,), group="dry_friction"),
        Candidate("asymmetric_friction", target, np.stack([pos, -neg], axis=1), ("force_pos", "force_neg"),
                  (0.0, 0.0), (INF, INF), group="dry_friction"),
        Candidate("offset", target, one, ("force",), (-INF,), (INF,)),
    ]
    for f in AxisScales.STRIBECK:
        vs = f * sc.v_scale
        out.append(Candidate("stribeck", target, s * np.exp(-(v / vs) ** 2), ("excess_force",), (0.0,), (INF,),
                             fixed={"stribeck_velocity": vs}, group="stribeck"))
    out.append(Candidate("quadratic_drag", target, v * np.abs(v), ("coefficient",), (0.0,), (INF,)))
    out.append(Candidate("stiffness", target, x - x_mid, ("stiffness",), (0.0,), (INF,),
                         fixed={"rest_position": x_mid}))
    for p in AxisScales.RIPPLE:
        ph = 2 * np.pi * p * (x - sc.x_min) / sc.travel
        out.append(Candidate(
            "position_ripple", target, np.stack([np.sin(ph), np.cos(ph)], axis=1), ("a_sin", "b_cos"),
            (-INF, -INF), (INF, INF), to_physical=amp_phase("amplitude", "phase_rad"),
            fixed={"periods_over_travel": p}, group="position_ripple", joint_test=True))
    return out


def amp_phase(amp: str, phase: str) -> Callable[[np.ndarray], dict[str, float]]:
    """``a sin + b cos = A sin(. + phase)``: A = hypot(a, b), phase = atan2(b, a)."""
    return lambda c: {amp: float(np.hypot(c[0], c[1])), phase: float(np.arctan2(c[1], c[0]))}
