"""A campaign file expanded into the ordered steps the runner executes.

A grid runs, for each pitch (outer, set by hand), each wind speed (set by hand) and each frequency, the
phases online one after another without stopping (report §7: per frequency 5 phases × 5 s = 25 s). A list
campaign runs its steps in the order given. Step indices are stable, so ``rig resume`` continues after the
last finished index.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from itertools import product
from typing import Iterable

from rig.config import CampaignConfig


@dataclass(frozen=True)
class Step:
    index: int
    f_hz: float
    phs_deg: float
    dwell_s: float
    u_inf_m_s: float | None = None
    pitch_deg: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)

    def label(self) -> str:
        extra = ""
        if self.u_inf_m_s is not None:
            extra += f" U={self.u_inf_m_s:g} m/s"
        if self.pitch_deg is not None:
            extra += f" pitch={self.pitch_deg:g}°"
        return f"#{self.index} f={self.f_hz:g} Hz phs={self.phs_deg:g}°{extra}"


def expand(camp: CampaignConfig) -> list[Step]:
    """All steps of a campaign, in execution order."""
    if camp.steps is not None:
        return [
            Step(i, s.f_hz, s.phs_deg, s.dwell_s, s.u_inf_m_s, s.pitch_deg) for i, s in enumerate(camp.steps)
        ]
    g = camp.grid
    assert g is not None
    pitches: Iterable[float | None] = g.pitch_deg if g.pitch_deg else [None]
    winds: Iterable[float | None] = g.u_inf_m_s if g.u_inf_m_s else [None]
    out: list[Step] = []
    for pitch, u, f in product(list(pitches), list(winds), g.f_hz):
        for phs in g.phs_deg:
            out.append(Step(len(out), f, phs, g.phs_dwell_s, u, pitch))
    return out


def operator_change(prev: Step | None, step: Step) -> dict[str, float]:
    """Settings the operator must make by hand before ``step`` (wind speed, pitch), as {name: value}."""
    out: dict[str, float] = {}
    for name in ("u_inf_m_s", "pitch_deg"):
        v = getattr(step, name)
        if v is not None and (prev is None or getattr(prev, name) != v):
            out[name] = v
    return out


def estimated_duration_s(steps: list[Step], ramp_hz_per_s: float, settle_s: float) -> float:
    """Dwell + frequency ramps (+ settling after each ramp) + the final ramp down."""
    total = 0.0
    f_prev = 0.0
    for s in steps:
        if s.f_hz != f_prev:
            total += abs(s.f_hz - f_prev) / ramp_hz_per_s + settle_s
            f_prev = s.f_hz
        total += s.dwell_s
    return total + f_prev / ramp_hz_per_s
