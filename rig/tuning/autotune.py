"""Automated, bounded version of the report's PIP tuning procedure (App. 7.1).

1. Speed mode (UM=2), KI[2] = 0, a speed step of 250 rpm at the motor: raise KP[2] until just before the
   step response overshoots.
2. Raise KI[2] until the speed step overshoots by 15 %.
3. Position mode (UM=5), a trapezoid move: raise KP[3] as far as possible without overshoot.

Every step response is recorded by the drive's own recorder at the loop rate (host telemetry is far too slow
for a 30 Hz loop) and uploaded. Every trial is bounded: the current (recorded current command) must stay
below ``max_current_a``, the position error below ER[3] (the drive trips itself otherwise), the gains below
their caps; a trial that breaks a bound ends the search at the previous gain. The motor is turned off after
every trial and on every exit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.elmo import ElmoDrive, ElmoException
from drivers.elmo import recorder
from drivers.units import rpm_to_counts_per_s


class TuneError(RuntimeError):
    pass


@dataclass
class TuneBounds:
    max_current_a: float = 8.0
    kp2_current_share: float = 0.5  # KP[2] stops where the P step alone needs this share of max_current_a,
    # leaving headroom for the integral stage
    max_position_error_counts: int = 4000
    kp2_start: float = 20.0
    kp2_max: float = 3000.0
    ki2_start: float = 5.0
    ki2_max: float = 3000.0
    kp3_start: float = 50.0
    kp3_max: float = 2000.0  # 4x the report's 500: beyond it the position loop outruns the speed loop
    factor: float = 1.25
    speed_overshoot_limit: float = 0.02  # "just before overshoot"
    ki_target_overshoot: float = 0.15
    position_overshoot_counts: float = 2.0  # quantisation allowance


@dataclass
class Trial:
    stage: str
    gains: dict
    overshoot: float
    peak_current_a: float
    t_s: np.ndarray = field(repr=False)
    y: np.ndarray = field(repr=False)
    reference: float = 0.0
    ok: bool = True
    note: str = ""


@dataclass
class TuneResult:
    axis: str
    KP2: float
    KI2: float
    KP3: float
    trials: list[Trial]

    def gains(self) -> dict:
        return {"KP": {2: self.KP2, 3: self.KP3}, "KI": {2: self.KI2}}


def _set(d: ElmoDrive, um: int, kp2: float, ki2: float, kp3: float) -> None:
    d.motor_off()
    d.set_unit_mode(um)
    d.set_gains(kp={2: kp2, 3: kp3}, ki={2: ki2}, ff={1: 0.0, 2: 1.0})


def _overshoot(y: np.ndarray, final: float) -> float:
    """Peak above the final value, less one quantisation step of the signal (VX moves in steps of one count
    per measuring window, 250 counts/s with a 4 ms window): a single-step excursion is not an overshoot."""
    d = np.abs(np.diff(y))
    q = float(d[d > 0].min()) if np.any(d > 0) else 0.0
    return max(0.0, float(np.max(y)) - final - q)


def speed_step(d: ElmoDrive, clock, kp2: float, ki2: float, step_counts_s: float, record_s: float = 0.25,
               gap: int = 2) -> Trial:
    n = int(record_s * 4000 / gap)
    _set(d, 2, kp2, ki2, 0.0)
    d.set_profile(accel_counts_s2=1e9, decel_counts_s2=1e9, smoothing_ms=0)
    try:
        d.motor_on()
        recorder.configure(d, ["VX", "CURRENT_CMD"], gap=gap, length=n)
        recorder.arm(d, "next_bg")
        d.jog(int(round(step_counts_s)))
        clock.sleep(record_s + 0.05)
        vx = recorder.upload(d, "VX")
        cur = recorder.upload(d, "CURRENT_CMD")
    finally:
        d.safe_off()
    y = vx.values
    final = float(np.mean(y[-len(y) // 4:]))
    ov = _overshoot(y, final) / final if final > 0 else float("inf")
    return Trial("speed", {"KP2": kp2, "KI2": ki2}, ov, float(np.max(np.abs(cur.values))), vx.times_s(), y,
                 reference=step_counts_s)


def position_step(d: ElmoDrive, clock, kp2: float, ki2: float, kp3: float, move_counts: int,
                  record_s: float = 0.4, gap: int = 2) -> Trial:
    n = int(record_s * 4000 / gap)
    _set(d, 5, kp2, ki2, kp3)
    d.set_profile(speed_counts_s=50000, accel_counts_s2=1e6, decel_counts_s2=1e6, smoothing_ms=0)
    try:
        d.motor_on()
        start = d.query_int("PX")
        recorder.configure(d, ["PX", "CURRENT_CMD"], gap=gap, length=n)
        recorder.arm(d, "next_bg")
        d.move_absolute(start + move_counts)  # absolute: a PR would add to a target left by earlier trials
        clock.sleep(record_s + 0.05)
        px = recorder.upload(d, "PX")
        cur = recorder.upload(d, "CURRENT_CMD")
    finally:
        d.safe_off()
    y = px.values - start
    ov = float(np.max(y) - move_counts)  # PX is whole counts: the bound allows for its quantisation
    return Trial("position", {"KP2": kp2, "KI2": ki2, "KP3": kp3}, ov, float(np.max(np.abs(cur.values))),
                 px.times_s(), y, reference=float(move_counts))


def tune_axis(d: ElmoDrive, clock, *, name: str, counts_per_motor_rev: float, bounds: TuneBounds | None = None,
              progress=None) -> TuneResult:
    b = bounds or TuneBounds()
    step = rpm_to_counts_per_s(250.0, counts_per_motor_rev)
    trials: list[Trial] = []
    say = progress or (lambda msg: None)

    def within(t: Trial) -> bool:
        if t.peak_current_a > b.max_current_a:
            t.ok, t.note = False, f"current {t.peak_current_a:.2f} A above the bound {b.max_current_a} A"
        return t.ok

    # 1. KP[2], KI[2] = 0: as high as possible without overshoot
    kp2 = b.kp2_start
    best_kp2 = None
    while kp2 <= b.kp2_max:
        t = speed_step(d, clock, kp2, 0.0, step)
        trials.append(t)
        say(f"{name}: KP[2]={kp2:.1f} overshoot {t.overshoot * 100:.1f} %, peak {t.peak_current_a:.2f} A")
        if not within(t) or t.overshoot > b.speed_overshoot_limit:
            break
        if t.peak_current_a > b.kp2_current_share * b.max_current_a:
            t.note = "current headroom for KI[2] reached"
            break
        best_kp2 = kp2
        kp2 *= b.factor
    if best_kp2 is None:
        raise TuneError(f"{name}: even KP[2]={b.kp2_start} overshoots or breaks a bound; check the drive and plant")
    # 2. KI[2] up to 15 % overshoot (the first gain at or above it, or the closest below the cap)
    ki2 = b.ki2_start
    best_ki2 = b.ki2_start
    prev: tuple[float, float] | None = None
    while ki2 <= b.ki2_max:
        t = speed_step(d, clock, best_kp2, ki2, step)
        trials.append(t)
        say(f"{name}: KI[2]={ki2:.1f} overshoot {t.overshoot * 100:.1f} %")
        if not within(t):
            break
        if t.overshoot >= b.ki_target_overshoot:
            # interpolate between the last two trials to land on 15 %
            if prev is not None and t.overshoot > prev[1]:
                f = (b.ki_target_overshoot - prev[1]) / (t.overshoot - prev[1])
                best_ki2 = prev[0] + f * (ki2 - prev[0])
            else:
                best_ki2 = ki2
            break
        prev = (ki2, t.overshoot)
        best_ki2 = ki2
        ki2 *= b.factor
    # 3. KP[3] as high as possible without overshoot. With speed feed-forward and an integrating speed loop
    # a trapezoid may end a few counts past its target at any KP[3]; "overshoot" here is growth beyond the
    # smallest end excursion seen, i.e. the position loop starting to ring.
    kp3 = b.kp3_start
    best_kp3 = None
    floor = float("inf")
    move = int(round(counts_per_motor_rev * 2))
    while kp3 <= b.kp3_max:
        try:
            t = position_step(d, clock, best_kp2, best_ki2, kp3, move)
        except ElmoException as exc:
            trials.append(Trial("position", {"KP3": kp3}, float("inf"), 0.0, np.array([]), np.array([]),
                                ok=False, note=str(exc)))
            break
        trials.append(t)
        say(f"{name}: KP[3]={kp3:.1f} overshoot {t.overshoot:.1f} counts")
        floor = min(floor, max(t.overshoot, 0.0))
        if not within(t) or t.overshoot > floor + b.position_overshoot_counts:
            break
        best_kp3 = kp3
        kp3 *= b.factor
    if best_kp3 is None:
        raise TuneError(f"{name}: even KP[3]={b.kp3_start} overshoots; lower the speed-loop gains")
    return TuneResult(name, round(best_kp2, 2), round(best_ki2, 2), round(best_kp3, 2), trials)


def plot_trials(result: TuneResult, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 9))
    sp = [t for t in result.trials if t.stage == "speed" and t.gains.get("KI2", 0) == 0 and len(t.y)]
    si = [t for t in result.trials if t.stage == "speed" and t.gains.get("KI2", 0) > 0 and len(t.y)]
    po = [t for t in result.trials if t.stage == "position" and len(t.y)]
    for ax, group, title, key in ((axes[0], sp, "speed step (KI[2] = 0)", "KP2"),
                                  (axes[1], si, f"speed step, KP[2] = {result.KP2:g}", "KI2"),
                                  (axes[2], po, "position trapezoid", "KP3")):
        for t in group:
            ax.plot(t.t_s * 1e3, t.y, lw=1, label=f"{key}={t.gains[key]:.3g}" + ("" if t.ok else " ✗"))
        if group:
            ax.axhline(group[0].reference, color="k", lw=0.6, ls="--")
        ax.set_title(title)
        ax.set_xlabel("t [ms]")
        ax.legend(fontsize=7, ncol=3)
    axes[0].set_ylabel("VX [counts/s]")
    axes[1].set_ylabel("VX [counts/s]")
    axes[2].set_ylabel("PX − start [counts]")
    fig.suptitle(f"{result.axis}: KP[2]={result.KP2:g}  KI[2]={result.KI2:g}  KP[3]={result.KP3:g}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
