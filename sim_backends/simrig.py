"""A whole simulated rig: one plant, N simulated Whistle drives, one wire link per drive, served either
in-process (``elmosim://`` URLs, any clock, usually virtual) or on ptys (wall clock, hardware-in-the-loop).

    rig = SimulatedRig.in_process(SimRigConfig())          # virtual clock, deterministic
    drive = ElmoDrive(rig.urls[0], baudrate=rig.config.baud)

    rig = SimulatedRig.on_ptys(SimRigConfig())             # wall clock; rig.ports are /dev/pts/N paths

    # the whole rig: coupled plant (the nominal model, handed in), effects, simulated DAQ, ground truth
    cfg = SimRigConfig(plant="coupled", model=RigModel(), effects=["coulomb_friction:torque_nm=0.05"],
                       truth_path="truth.npz")
    rig = SimulatedRig.in_process(cfg)
    daq = rig.daq_source(rate_hz=5000)                     # a drivers.fsm DaqSource
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any

from drivers.clock import Clock, RealClock, VirtualClock
from drivers.fsm.daq import DaqError
from sim_backends import registry
from sim_backends.daq_sim import DaqSimConfig, DaqSocketServer, SimDaqSource
from sim_backends.effects import Effect, EffectError, EffectSet, make_effect, parse_effect
from sim_backends.plant import Plant, RigidPlant
from sim_backends.pty_server import PtyDriveServer
from sim_backends.runtime import SimRuntime
from sim_backends.whistle.config import WhistleConfig
from sim_backends.wire import WireConfig, WireLink

MAX_DRIVES = 8
DAQ_PREFETCH_S = 0.005
"""Wall-clock modes: how often the ticker turns new plant rows into DAQ samples (see ``_prefetch_daq``)."""
DAQ_PREFETCH_MAX_S = 10.0
"""Unread samples (in seconds of acquisition) above which a DAQ source is no longer prefetched."""
DAQ_PREFETCH_GUARD_S = 0.001
"""No prefetch while a blocking DAQ read wakes within this or is still reading (see ``_prefetch_daq``)."""


@dataclass
class SimRigConfig:
    """Settings of the simulated rig (the simulator's own; the host code is never told them)."""

    n_drives: int = 2
    baud: int = 57600
    wire: WireConfig = field(default_factory=WireConfig)
    drives: list[WhistleConfig] | None = None
    """Per-drive settings; default: ``drive1..N`` with default WhistleConfig."""
    seed: int = 0
    plant: str = "rigid"
    """``"rigid"`` (independent axes, no forces) or ``"coupled"`` (the nominal model: two cranks + wing, reaction
    wrench, DAQ and truth available)."""
    model: Any = None
    """The nominal rig model of the coupled plant (a ``rig.model.RigModel``; the composition root -- ``rig``'s
    session and CLI, a test -- builds it and hands it in; see ``sim_backends.coupled``)."""
    mounting: str | None = None
    """``"wing_up"`` / ``"upside_down"``; None = the model parameters' mounting."""
    effects: list[Any] = field(default_factory=list)
    """Effects in force: :class:`~sim_backends.effects.Effect` objects, ``"NAME:param=value,..."`` strings or
    ``{"name": ..., "params": {...}}`` dicts."""
    daq: DaqSimConfig = field(default_factory=DaqSimConfig)
    truth_path: str | None = None
    """Write the ground-truth ``.npz`` here (coupled plant only)."""
    truth_decimate: int = 4

    def effect_set(self) -> EffectSet:
        out: list[Effect] = []
        for e in self.effects:
            if isinstance(e, Effect):
                out.append(e)
            elif isinstance(e, str):
                out.append(parse_effect(e))
            elif isinstance(e, dict):
                out.append(make_effect(e.get("name", ""), e.get("params") or {}))
            else:
                out.append(make_effect(getattr(e, "name"), dict(getattr(e, "params", {}) or {})))
        return EffectSet(out)

    def drive_configs(self) -> list[WhistleConfig]:
        if not 1 <= self.n_drives <= MAX_DRIVES:
            raise ValueError(f"n_drives must be within 1..{MAX_DRIVES}, got {self.n_drives}")
        if self.drives is not None:
            if len(self.drives) != self.n_drives:
                raise ValueError(f"{len(self.drives)} drive configs given for n_drives={self.n_drives}")
            return list(self.drives)
        return [WhistleConfig(name=f"drive{i + 1}") for i in range(self.n_drives)]


class _AtomicBuffer:
    """A DAQ source's sample buffer (``BlockRechunker``) whose operations are atomic: the wall-clock ticker's
    prefetch pushes samples from its thread while the reader pops in its own."""

    def __init__(self, inner) -> None:
        self._inner = inner
        self._lock = threading.Lock()

    def push(self, *args, **kwargs):
        with self._lock:
            return self._inner.push(*args, **kwargs)

    def pop(self, *args, **kwargs):
        with self._lock:
            return self._inner.pop(*args, **kwargs)

    def _contiguous(self):
        with self._lock:
            return self._inner._contiguous()

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


class _RigDaqSource(SimDaqSource):
    """The rig's in-process DAQ source: a :class:`SimDaqSource` whose buffer may be filled by the ticker's
    prefetch (``prefetchable`` once started with a buffer it could make atomic)."""

    prefetchable = False

    def _start(self) -> None:
        super()._start()
        inner = getattr(self, "_chunks", None)
        self.prefetchable = inner is not None and all(hasattr(inner, m) for m in ("push", "pop", "_contiguous"))
        if self.prefetchable:
            self._chunks = _AtomicBuffer(inner)


class SimulatedRig:
    """Owns the runtime, the links and (in pty mode) the servers and the ticker thread."""

    def __init__(self, config: SimRigConfig, clock: Clock, plant: Plant | None = None) -> None:
        self.config = config
        self.clock = clock
        if config.plant not in ("rigid", "coupled"):
            raise ValueError(f"SimRigConfig.plant must be 'rigid' or 'coupled', got {config.plant!r}")
        self.effects = config.effect_set()
        cfgs = self.effects.drive_configs(config.drive_configs())
        if plant is None and config.plant == "coupled":
            from sim_backends.coupled import CoupledPlant

            if len(cfgs) != 2:
                raise ValueError(f"the coupled plant has two cranks; n_drives must be 2, got {len(cfgs)}")
            if config.model is None:
                raise ValueError("SimRigConfig(plant='coupled') needs the nominal model: model=rig.model.RigModel(...)")
            plant = CoupledPlant(config.model, mounting=config.mounting, effects=self.effects)
        elif plant is None:
            needs = [e.name for e in self.effects.all if e.kind in ("plant", "model", "encoder")]
            if needs:
                raise EffectError(f"effects {', '.join(needs)} act on the coupled plant; use "
                                  "SimRigConfig(plant='coupled')")
        self.plant = plant or RigidPlant(n_axes=len(cfgs))
        # the switches' and index pulses' angles count from the plant's rest angle
        origin = float(getattr(self.plant, "rest_phi", 0.0))
        cfgs = [c if c.angle_origin_rad is not None else replace(c, angle_origin_rad=origin) for c in cfgs]
        self.runtime = SimRuntime(self.plant, cfgs, clock, seed=config.seed)
        for drive in self.runtime.drives:
            drive.arm_events()
        self.truth = None
        if config.truth_path:
            from sim_backends.truth import TruthRecorder

            self.truth = TruthRecorder(self.runtime, self.plant, config.truth_path, effects=self.effects,
                                       decimate=config.truth_decimate)
        self.daq_sources: list[SimDaqSource] = []
        self.daq_server: DaqSocketServer | None = None
        self.links: list[WireLink] = []
        for i, drive in enumerate(self.runtime.drives):
            wcfg = replace(config.wire, baud=config.baud, seed=(config.seed * 1000 + i))
            self.links.append(WireLink(drive, wcfg, clock))
        self.urls: list[str] = []
        self.servers: list[PtyDriveServer] = []
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self.daq_prefetch_s = DAQ_PREFETCH_S
        """Wall-clock modes: the ticker converts the in-process DAQ sources' new plant rows this often (0 = off)."""
        self._no_prefetch: set[int] = set()

    # ------------------------------------------------------------------ construction
    @classmethod
    def in_process(cls, config: SimRigConfig | None = None, clock: Clock | None = None,
                   plant: Plant | None = None, name: str | None = None) -> "SimulatedRig":
        """Drives reachable as ``elmosim://NAME/driveK`` in this process; virtual clock by default. On a real
        clock a ticker keeps the simulation at real time between the host's requests (``tick_s`` = 1 ms)."""
        config = config or SimRigConfig()
        rig = cls(config, clock or VirtualClock(), plant)
        base = name or f"rig{id(rig):x}"
        for link, drive in zip(rig.links, rig.runtime.drives):
            rig.urls.append(registry.register(link, f"{base}/{drive.config.name}"))
        if not getattr(rig.clock, "virtual", False):
            rig._ticker = threading.Thread(target=rig._tick, args=(0.001,), name="sim-ticker", daemon=True)
            rig._ticker.start()
        return rig

    @classmethod
    def on_ptys(cls, config: SimRigConfig | None = None, plant: Plant | None = None,
                tick_s: float = 0.001, serve_daq: bool = True, daq_port: int = 0) -> "SimulatedRig":
        """One pty per drive on the wall clock, and a ticker that keeps the plant at real time; with the coupled
        plant also the DAQ on a loopback socket (``rig.daq_address``, ``host:port``)."""
        config = config or SimRigConfig()
        rig = cls(config, RealClock(), plant)
        for link in rig.links:
            rig.servers.append(PtyDriveServer(link).start())
        if serve_daq and hasattr(rig.plant, "open_history"):
            block = max(1, int(round(config.daq.rate_hz * 0.01)))  # 10 ms frames
            rig.daq_server = DaqSocketServer(lambda: SimDaqSource(rig.runtime, rig.plant, config.daq, rig.effects),
                                             port=daq_port, block_size=block).start()
        rig._ticker = threading.Thread(target=rig._tick, args=(tick_s,), name="sim-ticker", daemon=True)
        rig._ticker.start()
        return rig

    def wait_ready(self, timeout_s: float = 180.0) -> None:
        """Pty mode: return once every drive answers ``VR;`` over its pty (the first run on a machine compiles the
        simulator's kernels first, 10-20 s); ``TimeoutError`` naming the port that did not answer in time."""
        import serial

        deadline = time.monotonic() + float(timeout_s)
        for server, drive in zip(self.servers, self.runtime.drives):
            expect = drive.config.firmware.encode("ascii") + b";"
            with serial.Serial(server.path, self.config.baud, timeout=0.05) as port:
                port.write(b"VR;")
                got = b""
                while expect not in got:
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"simulated drive {drive.config.name} on {server.path} did not answer VR "
                                           f"within {timeout_s:g} s (got {got[-40:]!r})")
                    got += port.read(256)

    @property
    def ports(self) -> list[str]:
        """What a client opens: pty paths in pty mode, ``elmosim://`` URLs in-process."""
        return [s.path for s in self.servers] if self.servers else list(self.urls)

    @property
    def daq_address(self) -> str | None:
        """``host:port`` of the DAQ socket (pty mode with the coupled plant), else None."""
        return self.daq_server.address if self.daq_server is not None else None

    def daq_source(self, rate_hz: float | None = None, block_size: int | None = None,
                   **changes: Any) -> SimDaqSource:
        """A simulated DAQ source (``drivers.fsm`` DaqSource) on this rig's plant; ``rate_hz`` overrides the
        rig's ``daq.rate_hz``; other ``DaqSimConfig`` fields may be changed by keyword."""
        cfg = self.config.daq
        if rate_hz is not None:
            changes["rate_hz"] = float(rate_hz)
        if changes:
            cfg = replace(cfg, **changes)
        src = _RigDaqSource(self.runtime, self.plant, cfg, self.effects, block_size=block_size)
        self.daq_sources.append(src)
        return src

    def _tick(self, tick_s: float) -> None:
        rt = self.runtime
        last_prefetch = self.clock.now_ns()
        while not self._stop.wait(tick_s):
            now = self.clock.now_ns()
            # bytes that reached a drive by now first (true-time order), then the plant up to now
            rt.run_events(now)
            rt.advance_to(now)
            if self.daq_prefetch_s > 0 and now - last_prefetch >= self.daq_prefetch_s * 1e9:
                last_prefetch = now
                self._prefetch_daq()

    def _prefetch_daq(self) -> None:
        """Turn the plant rows of every open in-process DAQ source into samples now, as a real DAQ acquires
        into its buffer continuously: a ``read_block`` then only converts the last few milliseconds, so it
        returns (and the simulation is back at real time) within a fraction of a millisecond instead of after
        converting the whole block. A source holding more than ``DAQ_PREFETCH_MAX_S`` of unread samples (its
        reader reads rarely or not at all) is left to its own read path, so its overrun accounting (the plant
        history keeps 60 s) is unchanged. Nothing is converted while a blocking read of one of them wakes within
        ``DAQ_PREFETCH_GUARD_S`` or is still reading (its ``wake_ns``): the conversion would hold the interpreter
        just when that read needs it (the read then waits for this thread, and on a busy machine for a core to
        run it on); the read converts those rows itself."""
        sources = list(self.daq_sources)
        now = self.clock.now_ns()
        guard_ns = DAQ_PREFETCH_GUARD_S * 1e9
        for src in sources:
            wake = getattr(src, "wake_ns", None)
            if wake is not None and now >= wake - guard_ns:
                return
        for src in sources:
            if not src.started or not getattr(src, "prefetchable", False) or id(src) in self._no_prefetch:
                continue
            try:
                backlog = src.available()
            except DaqError:  # closed or stopped meanwhile by its reader
                continue
            except Exception:  # noqa: BLE001 - never let a prefetch stop the ticker; the reader's path remains
                self._no_prefetch.add(id(src))
                continue
            if backlog > DAQ_PREFETCH_MAX_S * src.rate_hz:
                self._no_prefetch.add(id(src))

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2.0)
        if self.daq_server is not None:
            self.daq_server.stop()
        for src in self.daq_sources:
            try:
                src.close()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        for s in self.servers:
            s.stop()
        if self.truth is not None:
            self.truth.close()
        for url in self.urls:
            registry.unregister(url)

    def __enter__(self) -> "SimulatedRig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
