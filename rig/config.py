"""Rig and campaign configuration: YAML files validated with pydantic, errors that name the field.

``load_rig(path)`` and ``load_campaign(path)`` return validated objects or raise ``ConfigError`` whose
message lists every bad field as ``file: dotted.path: value -> what is allowed``. Nothing moves before a
configuration has passed here (docs/design.md, safety rules).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Optional, get_args

from pydantic import (BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from drivers.units import DEFAULT_COUNTS_PER_REV
from drivers.yaml_file import YamlFileError, read_yaml


class ConfigError(ValueError):
    """A configuration file could not be used. ``problems`` holds one line per bad field."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems))


class _Model(BaseModel):
    # allow_inf_nan=False: a NaN phase or an infinite latency would pass every `ge`/`le` check (found by the
    # config fuzz, tests/reliability/test_fuzz_config.py)
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


# ----------------------------------------------------------------------------------------------- rig file
class GainsConfig(_Model):
    """Drive gains by index, in the drive's own units (``docs/drive_gain_units.md``). Defaults: App. 7.2."""

    KP: dict[int, float] = Field(default_factory=lambda: {2: 150.0, 3: 500.0})
    KI: dict[int, float] = Field(default_factory=lambda: {2: 100.0})
    FF: dict[int, float] = Field(default_factory=lambda: {1: 10.0, 2: 1.0})
    GS: dict[int, int] = Field(default_factory=lambda: {2: 2})

    @field_validator("KP", "KI", "FF")
    @classmethod
    def _indices(cls, v: dict[int, float]) -> dict[int, float]:
        for idx, g in v.items():
            if not 1 <= idx <= 3:
                raise ValueError(f"index {idx} not in 1..3")
            if g < 0:
                raise ValueError(f"gain [{idx}] = {g} must be >= 0")
        return v


class ProfileConfig(_Model):
    """Motion profile of the drive (counts/s², ms). Defaults: the report's program ``ac=dc=1e7; sf=50``."""

    AC: float = Field(1e7, gt=0, le=1e9, description="acceleration, counts/s²")
    DC: float = Field(1e7, gt=0, le=1e9, description="deceleration, counts/s²")
    SD: float = Field(1e7, gt=0, le=1e9, description="stop deceleration (ST), counts/s²")
    SF: int = Field(50, ge=0, le=1000, description="smoothing, ms")


# The longest reply of a run's line: BG;PX;TM;VX;IQ;MF;MO;JV=-1234567;JV; answered with its echo (about 100 bytes).
LONGEST_REPLY_BYTES = 100
SERIAL_TIMEOUT_S = 0.5
"""The default serial budget (drives[*].timeout_s). 0.2 s is too tight for a loaded host: over the ptys of `rig sim
serve` on 2 cores at load 7-8 one line in 2500 took 203 ms (bench/serial_budget.py, docs/benchmarks.md); a silent drive
is then found within 3 x 0.5 s (an idempotent telemetry line is tried three times), a lost port at once."""

HomingMethodName = Literal["index", "home_switch", "home_then_index", "hard_stop", "none"]
HOMING_METHODS: tuple[str, ...] = get_args(HomingMethodName)


class HomingConfig(_Model):
    """How a drive finds its crank zero before a campaign (``rig run``, ``rig home``; docs/homing.md).

    ``index``: the encoder's index pulse (one per motor revolution: a zero only within one motor turn);
    ``home_switch``: the input with the main-home function (its edge); ``home_then_index``: the first index pulse
    while the home input is active (the repeatable one); ``hard_stop``: a mechanical stop pressed at
    ``current_a``; ``none``: not homed (PX = 0 where the crank stands at start-up)."""

    method: HomingMethodName = "home_then_index"
    speed_deg_s: float = Field(-10.0, ge=-90.0, le=90.0,
                               description="crank speed while searching, deg/s; its sign is the direction")
    position_deg: float = Field(0.0, ge=-360.0, le=360.0,
                                description="the crank angle the event is at: PX is set to it there (absolute)")
    timeout_s: float = Field(30.0, gt=0, le=600.0, description="the search fails after this long")
    current_a: Optional[float] = Field(None, gt=0, le=5.0,
                                       description="hard_stop only: the current the crank presses with, A")
    go_to_zero: bool = Field(True, description="after the event, move to PX = 0 (the crank zero)")
    zero_speed_deg_s: float = Field(30.0, gt=0, le=180.0, description="speed of the move to the zero, deg/s")

    @model_validator(mode="after")
    def _consistent(self) -> "HomingConfig":
        if self.method != "none" and self.speed_deg_s == 0:
            raise ValueError("speed_deg_s must not be 0 (its sign is the search direction)")
        if self.method == "hard_stop" and self.current_a is None:
            raise ValueError("method hard_stop needs current_a, the current the crank presses with (A)")
        if self.method != "hard_stop" and self.current_a is not None:
            raise ValueError(f"current_a is for method hard_stop only (method is {self.method})")
        return self


class DriveConfig(_Model):
    name: str
    port: str = Field(..., min_length=1, description="serial port or URL: /dev/ttyUSB0, COM3, a pty, elmosim://")
    baud: int = Field(57600, gt=0, le=921600)
    timeout_s: float = Field(SERIAL_TIMEOUT_S, ge=0.05, le=5.0,
                             description="serial budget: how long a line may wait for its replies before the drive "
                                         "counts as not answering (bench/serial_budget.py measures it under load)")
    counts_per_rev: int = Field(DEFAULT_COUNTS_PER_REV, gt=0)
    direction: Literal[1, -1] = 1
    expect_firmware: str = Field("Whistle", description="VR must contain this text")
    loop_period_us: float = Field(250.0, gt=0, le=10000,
                                  description="the drive's position-loop sample period (PX is sampled at that rate)")
    gains: GainsConfig = Field(default_factory=GainsConfig)
    profile: ProfileConfig = Field(default_factory=ProfileConfig)
    homing: Optional[HomingConfig] = Field(None, description="this drive's homing (overrides the rig's homing)")
    input_bits: dict[str, Any] = Field(default_factory=dict,
                                       description="which IP bit reports which input function, where the drive's "
                                                   "manual differs from drivers.elmo.inputs.InputMap's defaults "
                                                   "(e.g. {forward_limit: 10, reverse_limit: 11, inhibit: 12})")

    @field_validator("input_bits")
    @classmethod
    def _input_bits(cls, v: dict[str, Any]) -> dict[str, Any]:
        from drivers.elmo.inputs import InputMap

        try:
            InputMap.from_dict(v)  # an unknown field, a bit outside 0..31, two fields on one bit
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(str(exc) or "expected bit numbers (lists for general and pins)") from None
        return v

    def input_map(self):
        """The drive's ``drivers.elmo.inputs.InputMap`` (the defaults, with ``input_bits`` over them)."""
        from drivers.elmo.inputs import InputMap

        return InputMap.from_dict(self.input_bits)

    @field_validator("timeout_s")
    @classmethod
    def _timeout_covers_a_reply(cls, v: float, info: ValidationInfo) -> float:
        # twice the wire time of the longest reply: a budget below that times out on a healthy line
        baud = info.data.get("baud")
        floor = max(0.05, 2 * LONGEST_REPLY_BYTES * 10 / baud) if baud else 0.05
        if v < floor:
            raise ValueError(f"shorter than twice the longest reply's wire time at {baud} baud; allowed "
                             f"{floor:.2f}..5 s")
        return v


class FsmConfig(_Model):
    source: Literal["nidaqmx", "sim", "socket", "none"] = "sim"
    device: str = "Dev1"
    channels: str = "ai0:5"
    rate_hz: float = Field(5000.0, gt=0, le=41667.0, description="per channel; PCI-6221: 250 kS/s aggregate")
    block_s: float = Field(0.05, gt=0, le=1.0)
    socket: Optional[str] = Field(None, description="host:port of a simulated DAQ (source: socket)")
    calibration: Optional[Path] = None
    tare: Optional[Path] = None


class SafetyConfig(_Model):
    """Limits checked before anything moves and while running (docs/design.md, safety rules)."""

    max_frequency_hz: float = Field(4.0, gt=0, le=7.0, description="the wing breaks above 4 Hz (report §6)")
    max_phase_deg: float = Field(15.0, ge=0, le=45.0)
    peak_current_a: float = Field(10.0, gt=0, le=10.0, description="Whistle 5/60: 10 A for < 1 s")
    peak_duration_s: float = Field(1.0, gt=0, le=3.0)
    continuous_current_a: float = Field(5.0, gt=0, le=5.0)
    max_position_error_counts: int = Field(4000, gt=0, le=400000, description="ER[3]; 4000 counts = 40°")
    max_phase_error_deg: float = Field(2.0, gt=0, le=45.0, description="abort when the measured phase is off by more")
    force_range_n: float = Field(50.0, gt=0, le=50.0)
    torque_range_nm: float = Field(8.0, gt=0, le=8.0)


class SimEffectSpec(_Model):
    name: str
    params: dict[str, float] = Field(default_factory=dict)


class SimSection(_Model):
    """Settings of the simulated rig (used with ``backend: sim`` only; the analysis never sees them)."""

    clock: Literal["virtual", "wall"] = "virtual"
    seed: int = 0
    truth: Optional[Path] = None
    effects: list[SimEffectSpec] = Field(default_factory=list)
    realistic: bool = True
    latency_us: float = Field(200.0, ge=0)
    jitter_us: float = Field(100.0, ge=0)


class RigConfig(_Model):
    backend: Literal["hardware", "sim"] = "sim"
    drives: list[DriveConfig]
    gains_file: Optional[Path] = Field(None, description="gains written by `rig tune`; override drives[*].gains")
    fsm: FsmConfig = Field(default_factory=FsmConfig)
    model_params: Optional[Path] = None
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    homing: Optional[HomingConfig] = Field(None, description="homing of every drive before a campaign; None: "
                                                              "PX = 0 where the cranks stand at start-up")
    sim: SimSection = Field(default_factory=SimSection)

    def homing_of(self, drive: "DriveConfig") -> Optional[HomingConfig]:
        """The homing that applies to ``drive`` (its own, else the rig's); None when it is not homed."""
        h = drive.homing if drive.homing is not None else self.homing
        return None if h is None or h.method == "none" else h

    @model_validator(mode="after")
    def _hard_stop_current(self) -> "RigConfig":
        for d in self.drives:
            h = self.homing_of(d)
            if h is not None and h.current_a is not None and h.current_a > self.safety.continuous_current_a:
                raise ValueError(f"{d.name}: homing current_a = {h.current_a} A above safety.continuous_current_a "
                                 f"= {self.safety.continuous_current_a} A")
        return self

    @field_validator("drives")
    @classmethod
    def _two_drives(cls, v: list[DriveConfig]) -> list[DriveConfig]:
        if len(v) != 2:
            raise ValueError(f"the rig has two drives (crank 1 and crank 2); {len(v)} given")
        if v[0].name == v[1].name:
            raise ValueError(f"drive names must differ, both are {v[0].name!r}")
        return v


# ------------------------------------------------------------------------------------------ campaign file
class StepSpec(_Model):
    """One step of a list campaign."""

    f_hz: float = Field(..., ge=0)
    phs_deg: float = 0.0
    dwell_s: float = Field(..., gt=0, le=3600)
    u_inf_m_s: Optional[float] = Field(None, ge=0, le=40)
    pitch_deg: Optional[float] = Field(None, ge=-30, le=30)


class GridSpec(_Model):
    """A frequency × phase grid: for each frequency (and wind speed, pitch) the phases run online."""

    f_hz: list[float] = Field(..., min_length=1)
    phs_deg: list[float] = Field(default_factory=lambda: [0.0], min_length=1)
    phs_dwell_s: float = Field(5.0, gt=0, le=3600)
    u_inf_m_s: Optional[list[float]] = None
    pitch_deg: Optional[list[float]] = None

    @field_validator("f_hz")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        for f in v:
            if f < 0:
                raise ValueError(f"frequency {f} must be >= 0")
        return v


class OperatorSpec(_Model):
    """Settings the operator makes by hand (wind speed, pitch): the runner prompts and records the answer."""

    prompt: bool = True
    name: Optional[str] = None


class PhaseLockConfig(_Model):
    """Options of the ``lock`` strategy. ``repetitive``: add the crank-angle-locked feed-forward of crank 2's
    jog speed (``rig.runner.phase.RepetitiveTrim``), which learns and cancels the phase error periodic in the
    crank angle (harmonics 1..``harmonics``)."""

    repetitive: bool = False
    harmonics: int = Field(6, ge=1, le=20, description="harmonics of the crank frequency learned")
    learn_gain: float = Field(0.004, gt=0, le=0.5, description="learning gain per telemetry sample (floor)")
    lead_ms: float = Field(0.0, ge=-50, le=50, description="extra command lead beyond next tick + SF/2, ms")
    max_trim_fraction: float = Field(0.02, gt=0, le=0.1, description="clamp of the trim, share of jog speed")


class CampaignConfig(_Model):
    name: str = Field(..., min_length=1)
    description: str = ""
    notes: str = ""
    grid: Optional[GridSpec] = None
    steps: Optional[list[StepSpec]] = None
    telemetry_hz: float = Field(120.0, gt=0, le=2000)
    """Ticks per second asked of each drive's line: 120 is about what two drives at 57600 baud carry while
    phase-locked (a campaign asking for more than its baud allows gets a warning with the achievable rate)."""
    phase_strategy: Literal["lock", "timed_start"] = "lock"
    phase_lock: PhaseLockConfig = Field(default_factory=PhaseLockConfig)
    ramp_hz_per_s: float = Field(2.0, gt=0, le=50, description="frequency ramp between steps")
    settle_s: float = Field(1.0, ge=0, le=60, description="after a ramp, before a step counts")
    output_dir: Path = Path("runs")
    operator: OperatorSpec = Field(default_factory=OperatorSpec)

    @model_validator(mode="after")
    def _grid_or_steps(self) -> "CampaignConfig":
        if (self.grid is None) == (self.steps is None):
            raise ValueError("give exactly one of 'grid' or 'steps'")
        if self.steps is not None and not self.steps:
            raise ValueError("'steps' is empty")
        return self


# ---------------------------------------------------------------------------------------------- loading
def _format_errors(exc: ValidationError) -> list[str]:
    out = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown field (check the spelling)"
        inp = err.get("input")
        shown = "" if isinstance(inp, (dict, list)) or err["type"] == "missing" else f" = {inp!r}"
        out.append(f"{loc}{shown}: {msg}")
    return out


def _read_yaml(path: Path | str) -> Any:
    p = Path(path)
    try:
        data = read_yaml(p)
    except YamlFileError as exc:
        raise ConfigError(exc.path, [exc.problem]) from None
    if not isinstance(data, dict):
        raise ConfigError(str(p), [f"expected a mapping of settings at the top level, got {type(data).__name__}"])
    return data


def _resolve_paths(cfg: BaseModel, base: Path) -> None:
    """Relative file paths inside a config are relative to the config file's folder."""
    for name, value in cfg:
        if isinstance(value, Path) and not value.is_absolute():
            setattr(cfg, name, (base / value))
        elif isinstance(value, BaseModel):
            _resolve_paths(value, base)


def parse_rig(data: dict, source: str = "rig config") -> RigConfig:
    try:
        return RigConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(source, _format_errors(exc)) from None


def parse_campaign(data: dict, source: str = "campaign", safety: SafetyConfig | None = None) -> CampaignConfig:
    try:
        camp = CampaignConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(source, _format_errors(exc)) from None
    if safety is not None:
        check_campaign_limits(camp, safety, source)
    return camp


def load_rig(path: Path | str) -> RigConfig:
    p = Path(path)
    cfg = parse_rig(_read_yaml(p), str(p))
    _resolve_paths(cfg, p.parent)
    if cfg.gains_file is not None:
        apply_gains_file(cfg, cfg.gains_file)
    return cfg


def apply_gains_file(cfg: RigConfig, path: Path | str) -> None:
    """Overlay the gains of a `rig tune` file (``drives: {NAME: {KP: {2: .., 3: ..}, KI: {2: ..}}}``)."""
    p = Path(path)
    data = _read_yaml(p)
    drives = data.get("drives")
    if not isinstance(drives, dict):
        raise ConfigError(str(p), ["drives: expected a mapping of drive name to gains"])
    names = {d.name: d for d in cfg.drives}
    problems = []
    for name, gains in drives.items():
        if name not in names:
            problems.append(f"drives.{name}: no drive of that name in the rig file (drives: {', '.join(names)})")
            continue
        try:
            merged = names[name].gains.model_dump()
            for key in ("KP", "KI", "FF", "GS"):
                merged[key].update({int(k): v for k, v in (gains.get(key) or {}).items()})
            names[name].gains = GainsConfig.model_validate(merged)
        except ValidationError as exc:
            problems += [f"drives.{name}.{m}" for m in _format_errors(exc)]
        except (AttributeError, ValueError, TypeError) as exc:
            problems.append(f"drives.{name}: {exc} (expected KP/KI/FF/GS: {{index: value}})")
    if problems:
        raise ConfigError(str(p), problems)


def load_campaign(path: Path | str, safety: SafetyConfig | None = None) -> CampaignConfig:
    p = Path(path)
    return parse_campaign(_read_yaml(p), str(p), safety)


def check_campaign_limits(camp: CampaignConfig, safety: SafetyConfig, source: str = "campaign") -> None:
    """Every frequency and phase of the campaign within the rig's safety limits, or ConfigError."""
    problems: list[str] = []

    def check_f(loc: str, f: float) -> None:
        if f > safety.max_frequency_hz:
            problems.append(f"{loc} = {f}: above the rig's safety.max_frequency_hz = {safety.max_frequency_hz} "
                            f"(allowed 0..{safety.max_frequency_hz} Hz)")

    def check_phs(loc: str, p: float) -> None:
        if abs(p) > safety.max_phase_deg:
            problems.append(f"{loc} = {p}: beyond the rig's safety.max_phase_deg = {safety.max_phase_deg} "
                            f"(allowed -{safety.max_phase_deg}..{safety.max_phase_deg} deg)")

    if camp.grid is not None:
        for i, f in enumerate(camp.grid.f_hz):
            check_f(f"grid.f_hz.{i}", f)
        for i, p in enumerate(camp.grid.phs_deg):
            check_phs(f"grid.phs_deg.{i}", p)
    for i, s in enumerate(camp.steps or []):
        check_f(f"steps.{i}.f_hz", s.f_hz)
        check_phs(f"steps.{i}.phs_deg", s.phs_deg)
    if problems:
        raise ConfigError(source, problems)
