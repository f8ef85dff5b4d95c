"""The phase between the two cranks: measured from drive-time-stamped positions, filtered, and held.

Convention: crank 2 lags crank 1 by ``phs``; measured phase = angle1 − angle2 at the same instant,
in degrees, wrapped to (−180, 180], in the direction of motion. Each drive's position sample is placed on
the host time base through its TM clock map; crank 2's position is carried to crank 1's sample instant with
its measured speed.

A raw measurement is noisy: a drive reports the position of its last control-loop sample, so each PX is
up to one loop period (250 µs at 4 kHz) old — 0.6° of crank angle at 7 Hz. ``PhaseEstimator`` is a small
Kalman-style (α–β) filter whose prediction uses the speed difference the runner itself commands (so its own
trims show up at once, without filter lag) plus an estimated drift (crystal skew); measurements only correct
what is not commanded. ``PhaseTrajectory`` turns an online phase step into a smooth planned path with its
feed-forward speed trim, and ``PhaseLock`` closes the loop on what remains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from drivers.units import counts_to_deg, deg_to_counts


def wrap_deg(x: float) -> float:
    """Wrap an angle to (−180, 180]."""
    y = (x + 180.0) % 360.0 - 180.0
    return 180.0 if y == -180.0 else y


class AxisSample(NamedTuple):
    """One axis's position sample on the host time base (immutable; a named tuple: made twice a tick)."""

    t_ns: float  # host time of the sample (from the TM map)
    px_counts: int
    vx_counts_s: float


def measured_phase_deg(a: AxisSample, b: AxisSample, counts_per_rev: float) -> float:
    """angle1 − angle2 at ``a``'s instant (b carried there with its speed)."""
    px_b = b.px_counts + b.vx_counts_s * (a.t_ns - b.t_ns) * 1e-9
    return wrap_deg(counts_to_deg(a.px_counts - px_b, counts_per_rev))


class PhaseEstimator:
    """α–β filter of the phase with the commanded speed difference as known input.

    ``alpha`` weighs each new measurement (0.03: noise reduced about 8×, unknown changes followed with a
    time constant of ~33 samples); ``beta`` follows a constant drift (two crystals tens of ppm apart).
    ``lag_s`` models how the drive applies a new jog speed (its SF smoothing) as a first-order lag.

    Outlier gate (``gate_sigmas``; None = off): a measurement whose innovation exceeds
    max(``gate_min_deg``, ``gate_sigmas``·σ) is not used (the estimate runs on the prediction), σ being a
    running RMS of the innovations (``innovation_gate``). A position a drive reports can be one loop sample
    newer or older than the host assumes when its query falls within a few µs of the sample instant: the
    raw phase is then off by speed × loop period (0.63° at 7 Hz) — a few such samples a second moved the
    estimate, and the lock with it, by ~0.02° each. ``max_rejects`` rejections in a row accept the next
    one: a real jump of the phase (a jam, a fault) still reaches the estimate within a few samples.
    """

    def __init__(self, alpha: float = 0.03, beta: float | None = None, lag_s: float = 0.025,
                 gate_sigmas: float | None = 4.0, gate_min_deg: float = 0.03, max_rejects: int = 3,
                 sigma_memory: float = 0.02, sigma0_deg: float = 0.5) -> None:
        if not 0 < alpha <= 1:
            raise ValueError(f"estimator alpha must be in (0, 1], got {alpha}")
        if gate_sigmas is not None and not gate_sigmas > 0:
            raise ValueError(f"estimator gate_sigmas must be > 0 (or None: no gate), got {gate_sigmas}")
        if not 0 < sigma_memory <= 1:
            raise ValueError(f"estimator sigma_memory must be in (0, 1], got {sigma_memory}")
        if max_rejects < 0:
            raise ValueError(f"estimator max_rejects must be >= 0, got {max_rejects}")
        self.alpha = alpha
        self.beta = beta if beta is not None else alpha * alpha / (2.0 - alpha)
        self.lag_s = lag_s
        self.gate_sigmas = gate_sigmas
        self.gate_min_deg = gate_min_deg
        self.max_rejects = max_rejects
        self.sigma_memory = sigma_memory
        self.sigma0_deg = sigma0_deg
        self.phase_deg: float | None = None
        self.drift_deg_s = 0.0
        self._u_eff = 0.0
        self._t: float | None = None
        self._var = sigma0_deg ** 2
        self._rejects = 0
        self.n_rejected = 0  # measurements left out by the gate (diagnostic)

    def reset(self) -> None:
        self.phase_deg = None
        self.drift_deg_s = 0.0
        self._t = None
        self._var = self.sigma0_deg ** 2
        self._rejects = 0

    @property
    def sigma_deg(self) -> float:
        """Running RMS of the (gate-clipped) innovations, degrees."""
        return math.sqrt(self._var)

    def update(self, t_ns: float, measured_deg: float, commanded_rate_deg_s: float, adapt_drift: bool = True) -> float:
        """Add a measurement at ``t_ns``; ``commanded_rate_deg_s`` = (speed1 − speed2) commanded since the
        previous update, in °/s. ``adapt_drift=False`` holds the drift estimate (during planned phase moves,
        where the residual is the drive's transient, not the crystals' drift). Returns the filtered phase."""
        if self.phase_deg is None or self._t is None:
            self.phase_deg = measured_deg
            self._t = t_ns
            self._u_eff = commanded_rate_deg_s
            return measured_deg
        dt = max(0.0, (t_ns - self._t) * 1e-9)
        self._t = t_ns
        if self.lag_s > 0:
            a = 1.0 - math.exp(-dt / self.lag_s)
            u_prev = self._u_eff
            self._u_eff += a * (commanded_rate_deg_s - self._u_eff)
            u = 0.5 * (u_prev + self._u_eff)
        else:
            u = commanded_rate_deg_s
        pred = self.phase_deg + (u + self.drift_deg_s) * dt
        r = wrap_deg(measured_deg - pred)
        if self.gate_sigmas is not None:
            accept, self._var, self._rejects = innovation_gate(
                r, self._var, self._rejects, self.gate_sigmas, self.gate_min_deg, self.max_rejects, self.sigma_memory)
            if not accept:
                self.n_rejected += 1
                self.phase_deg = pred
                return pred
        self.phase_deg = pred + self.alpha * r
        if dt > 0 and adapt_drift:
            self.drift_deg_s += self.beta * r / dt
        return self.phase_deg


def innovation_gate(r_deg: float, var_deg2: float, rejects: int, sigmas: float, min_deg: float, max_rejects: int,
                    memory: float) -> tuple[bool, float, int]:
    """One step of the estimator's outlier gate (pure). Returns (accept, new variance, new rejection count).

    The gate is g = max(``min_deg``, ``sigmas``·√var); |r| ≤ g is accepted, and so is any r after
    ``max_rejects`` rejections in a row. The variance follows the innovations clipped to ±g
    (var += ``memory``·(min(r², g²) − var)), so single outliers do not widen the gate while a lasting rise of
    the noise does, by a factor of up to (1 + ``memory``·(sigmas² − 1)) per sample."""
    g = max(min_deg, sigmas * math.sqrt(var_deg2))
    rc2 = min(r_deg * r_deg, g * g)
    var_deg2 += memory * (rc2 - var_deg2)
    if abs(r_deg) <= g or rejects >= max_rejects:
        return True, var_deg2, 0
    return False, var_deg2, rejects + 1


class PhaseTrajectory:
    """A smooth move of the phase target from ``start`` to ``end``: raised-cosine speed bump.

    ``reference(t)`` is the planned phase; ``feedforward_counts_s(t)`` the trim of crank 2 that realises it
    (negative = slow crank 2 down = more lag = larger phase).
    """

    def __init__(self, start_deg: float, end_deg: float, t0_ns: float, jog_counts_s: float,
                 counts_per_rev: float, max_trim_fraction: float = 0.04, min_duration_s: float = 0.3) -> None:
        self.start = start_deg
        self.end = end_deg
        self.t0 = t0_ns
        self.cpr = counts_per_rev
        delta_counts = abs(deg_to_counts(end_deg - start_deg, counts_per_rev))
        peak_allowed = max(1.0, abs(jog_counts_s) * max_trim_fraction)
        # the bump's peak speed is 2·Δ/T
        self.duration_s = max(min_duration_s, 2.0 * delta_counts / peak_allowed) if delta_counts else 0.0

    def done(self, t_ns: float) -> bool:
        return (t_ns - self.t0) * 1e-9 >= self.duration_s

    def _s(self, t_ns: float) -> float:
        if self.duration_s <= 0:
            return 1.0
        x = min(1.0, max(0.0, (t_ns - self.t0) * 1e-9 / self.duration_s))
        return x - math.sin(2 * math.pi * x) / (2 * math.pi)

    def reference(self, t_ns: float) -> float:
        return self.start + (self.end - self.start) * self._s(t_ns)

    def feedforward_counts_s(self, t_ns: float) -> float:
        if self.duration_s <= 0 or self.done(t_ns) or t_ns < self.t0:
            return 0.0
        x = (t_ns - self.t0) * 1e-9 / self.duration_s
        rate_deg_s = (self.end - self.start) / self.duration_s * (1 - math.cos(2 * math.pi * x))
        return -deg_to_counts(rate_deg_s, self.cpr)


@dataclass
class PhaseLockGains:
    """Speed trim of crank 2 = −(err/tau + ki·∫err), err in counts; clamped to a fraction of the jog speed.

    The phase integrates the trim, so the loop crosses over near 1/tau (6.7 rad/s); the PI zero sits at
    ki·tau = 0.15 rad/s. The integral carries the two crystals' skew (20 ppm ≈ 5 counts/s at 7 Hz; P alone
    would leave 5·tau = 0.75 counts), slowly (time constant 1/(ki·tau) = 6.7 s): a −0.002…−0.006° mean at 7 Hz.
    A larger ki removes it faster (bench/phase_accuracy.py, 10 s at 7 Hz: ki = 10 gave 0.031° max, +0.001° mean,
    against 0.038°, −0.006° with ki = 1) but winds up on an unplanned 2.5° jump (0.29° left after 0.5 s with
    ki = 9, against 0.043° with ki = 1: tests/runner/test_clockmap_phase.py), so the default stays."""

    tau_s: float = 0.15
    ki_per_s2: float = 1.0
    max_trim_fraction: float = 0.05


class PhaseLock:
    """PI trim of crank 2's jog speed that holds the (filtered) phase on its reference.

    Positive error (phase smaller than the reference) means crank 2 is not lagging enough: slow it down.
    """

    def __init__(self, counts_per_rev: float, gains: PhaseLockGains | None = None) -> None:
        self.cpr = counts_per_rev
        self.g = gains or PhaseLockGains()
        self._integral = 0.0
        self._last_t: float | None = None

    def reset(self) -> None:
        self._integral = 0.0
        self._last_t = None

    def trim_counts_s(self, error_deg: float, t_ns: float, jog_counts_s: float, integrate: bool = True) -> float:
        """``integrate=False`` holds the integral (during planned moves, where errors are transient)."""
        err_counts = error_deg * self.cpr / 360.0
        dt = 0.0 if self._last_t is None else max(0.0, (t_ns - self._last_t) * 1e-9)
        self._last_t = t_ns
        limit = abs(jog_counts_s) * self.g.max_trim_fraction + 50.0
        p = err_counts / self.g.tau_s
        new_int = self._integral + self.g.ki_per_s2 * err_counts * dt
        if integrate and abs(p + new_int) < limit:  # anti-windup: integrate only while not saturated
            self._integral = new_int
        u = max(-limit, min(limit, p + self._integral))
        return -u


# ---------------------------------------------------------------------------------- repetitive trim
def harmonic_gains(harmonics: int, f_hz: float, sf_s: float, min_gain: float = 0.3) -> list[float]:
    """Learning weight of each harmonic 1..``harmonics`` of the crank frequency ``f_hz``: 1/|sinc| of the
    drive's SF smoothing (a moving average ``sf_s`` long, whose delay the lead already covers), 0 where the
    smoothing passes less than ``min_gain`` of it (near its nulls, at multiples of 1/sf_s, the sign of the
    response flips and learning would diverge)."""
    out = []
    for k in range(1, harmonics + 1):
        x = k * f_hz * sf_s
        g = 1.0 if x == 0 else math.sin(math.pi * x) / (math.pi * x)
        out.append(1.0 / g if g >= min_gain else 0.0)
    return out


def learn_profile(coeffs: list[complex], theta_rad: float, residual_deg: float, gain: float,
                  weights: list[float]) -> list[complex]:
    """One step of the repetitive learning law (an LMS estimate of each harmonic of the residual).

    The correction profile is C(θ) = Re Σₖ cₖ·e^{jkθ} (degrees of phase, k = 1..len(coeffs)); the residual
    phase error r measured at crank angle θ carries 2·r·e^{−jkθ} of harmonic k. Each coefficient moves against
    it: cₖ ← cₖ − gain·wₖ·2·r·e^{−jkθ}. Over samples spread uniformly in θ, a residual periodic in θ with
    harmonics Eₖ is cancelled at a rate ``gain``·wₖ per sample; noise not locked to θ averages out (the
    profile then wanders by about √gain·σ). No constant term: the PI lock holds the mean."""
    out = []
    for k, (c, w) in enumerate(zip(coeffs, weights), start=1):
        if w:
            c = c - gain * w * 2.0 * residual_deg * complex(math.cos(k * theta_rad), -math.sin(k * theta_rad))
        out.append(c)
    return out


def profile_deg(coeffs: list[complex], theta_rad: float) -> float:
    """C(θ) = Re Σₖ cₖ·e^{jkθ}, degrees."""
    return sum((c * complex(math.cos(k * theta_rad), math.sin(k * theta_rad))).real
               for k, c in enumerate(coeffs, start=1))


@dataclass
class RepetitiveGains:
    """Crank-angle-locked feed-forward of crank 2's jog speed (see ``RepetitiveTrim``)."""

    harmonics: int = 6
    learn_gain: float = 0.004  # per telemetry sample, after the start (see ``RepetitiveTrim.observe``)
    start_samples: int = 200  # the first learning step has gain 2/start_samples, then 2/(n + start_samples)
    lead_s: float = 0.0  # extra delay beyond the next tick + SF/2 (the drive's position loop)
    max_trim_fraction: float = 0.02


class RepetitiveTrim:
    """Learns the phase error's profile over crank 1's angle and cancels it with a speed trim of crank 2.

    What the PI lock leaves at constant speed is periodic in the crank angle (the wing loads the two cranks
    differently within a cycle; each drive's own loop leaves a different servo error). ``observe`` feeds the
    learning law (``learn_profile``) with the measured phase residual at the measured crank angle; ``trim``
    gives the jog-speed trim that adds C (learned ≈ −the disturbance) to the phase over the interval the command
    will be in effect: from the next tick's BG (one loop period later) + SF/2 + ``lead_s`` for one loop period.
    The profile belongs to one crank frequency: it is cleared when the frequency changes.
    """

    def __init__(self, counts_per_rev: float, sf_s: float, gains: RepetitiveGains | None = None) -> None:
        self.cpr = counts_per_rev
        self.sf_s = sf_s
        self.g = gains or RepetitiveGains()
        if not 1 <= self.g.harmonics <= 20:
            raise ValueError(f"repetitive harmonics must be in 1..20, got {self.g.harmonics}")
        if not 0 < self.g.learn_gain <= 0.5:
            raise ValueError(f"repetitive learn_gain must be in (0, 0.5], got {self.g.learn_gain}")
        self.reset(0.0)

    def reset(self, f_hz: float) -> None:
        self.f_hz = f_hz
        self.coeffs = [0j] * self.g.harmonics
        self.weights = harmonic_gains(self.g.harmonics, f_hz, self.sf_s)
        self._t_s: float | None = None  # last observed crank-1 sample (host ns, rad)
        self._theta_s = 0.0
        self._tick_s: float | None = None
        self._last_now: float | None = None
        self._acc_deg = 0.0  # crank 2's phase contribution commanded so far (integral of the trims)
        self._trims_deg_s = [0.0, 0.0]  # the trims of the last two calls (deg/s), oldest first
        self.n_learned = 0

    def _angle(self, px_counts: float) -> float:
        return 2.0 * math.pi * ((px_counts % self.cpr) / self.cpr)

    def observe(self, t_ns: float, px1_counts: float, residual_deg: float, f_hz: float, learn: bool = True) -> None:
        """Crank 1 at ``px1_counts`` (direction-corrected) at host time ``t_ns``, the phase residual there
        (measured − target, degrees), at crank frequency ``f_hz``; ``learn=False`` only tracks the angle."""
        if abs(f_hz - self.f_hz) > 1e-9:
            self.reset(f_hz)
        theta = self._angle(px1_counts)
        self._t_s, self._theta_s = t_ns, theta
        if learn and f_hz > 0:
            # fast at first, then the floor gain: 2/(n + n0) makes the error of a harmonic that the drives pass
            # at ≥ 1/4 of the command shrink at least like 1/√n (a stochastic approximation) while averaging
            # the measurement noise over all samples so far; then ~1/learn_gain samples
            gain = max(self.g.learn_gain, 2.0 / (self.n_learned + self.g.start_samples))
            self.coeffs = learn_profile(self.coeffs, theta, residual_deg, gain, self.weights)
            self.n_learned += 1

    def trim_counts_s(self, now_ns: float, jog_counts_s: float) -> float:
        """Trim of crank 2's speed (counts/s, positive = faster = less phase) for the JV built at ``now_ns``.

        A JV built at one call is begun by the next line's BG and runs until the BG of the one after: the
        trims are integrated over the intervals they were in effect, and each aims that integral — crank 2's
        phase contribution — at C at the end of its own interval, so the timing errors of single ticks do
        not add up into a random walk of the phase."""
        if self._last_now is not None:
            dt = (now_ns - self._last_now) * 1e-9
            if 0 < dt < 0.1:
                self._tick_s = dt if self._tick_s is None else self._tick_s + 0.05 * (dt - self._tick_s)
                self._acc_deg -= self._trims_deg_s[0] * dt  # the trim of two calls ago ran for this interval
        self._last_now = now_ns
        if self._t_s is None or self._tick_s is None or self.f_hz <= 0 or not self.n_learned:
            self._acc_deg = 0.0
            self._trims_deg_s = [0.0, 0.0]
            return 0.0
        w = 2.0 * math.pi * self.f_hz
        tick = self._tick_s
        t_b = (now_ns - self._t_s) * 1e-9 + 2.0 * tick + self.sf_s / 2 + self.g.lead_s
        acc_a = self._acc_deg - self._trims_deg_s[1] * tick  # + the previous trim, running until our start
        # the phase (angle1 − angle2) must reach C(b) at the end of the interval: crank 2 slower by the difference
        trim_deg_s = -(profile_deg(self.coeffs, self._theta_s + w * t_b) - acc_a) / tick
        limit = abs(jog_counts_s) * self.g.max_trim_fraction * 360.0 / self.cpr
        trim_deg_s = max(-limit, min(limit, trim_deg_s))
        self._trims_deg_s = [self._trims_deg_s[1], trim_deg_s]
        return trim_deg_s * self.cpr / 360.0

    def confirm(self, applied: bool) -> None:
        """After the line that carried the last trim's JV: ``applied=False`` if the drive did not take it
        (garbled on the line) — it keeps running the previous one, which is what gets integrated then."""
        if not applied:
            self._trims_deg_s[1] = self._trims_deg_s[0]
