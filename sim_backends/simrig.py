"""A whole simulated rig: one plant, N simulated Whistle drives, one wire link per drive, served either
in-process (``elmosim://`` URLs, any clock, usually virtual) or on ptys (wall clock, hardware-in-the-loop).

    rig = SimulatedRig.in_process(SimRigConfig())          # virtual clock, deterministic
    drive = ElmoDrive(rig.urls[0], baudrate=rig.config.baud)

    rig = SimulatedRig.on_ptys(SimRigConfig())             # wall clock; rig.ports are /dev/pts/N paths
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace

from drivers.clock import Clock, RealClock, VirtualClock
from sim_backends import registry
from sim_backends.plant import Plant, RigidPlant
from sim_backends.pty_server import PtyDriveServer
from sim_backends.runtime import SimRuntime
from sim_backends.whistle.config import WhistleConfig
from sim_backends.wire import WireConfig, WireLink

MAX_DRIVES = 8


@dataclass
class SimRigConfig:
    """Settings of the simulated rig (the simulator's own; the host code is never told them)."""

    n_drives: int = 2
    baud: int = 57600
    wire: WireConfig = field(default_factory=WireConfig)
    drives: list[WhistleConfig] | None = None
    """Per-drive settings; default: ``drive1..N`` with default WhistleConfig."""
    seed: int = 0

    def drive_configs(self) -> list[WhistleConfig]:
        if not 1 <= self.n_drives <= MAX_DRIVES:
            raise ValueError(f"n_drives must be within 1..{MAX_DRIVES}, got {self.n_drives}")
        if self.drives is not None:
            if len(self.drives) != self.n_drives:
                raise ValueError(f"{len(self.drives)} drive configs given for n_drives={self.n_drives}")
            return list(self.drives)
        return [WhistleConfig(name=f"drive{i + 1}") for i in range(self.n_drives)]


class SimulatedRig:
    """Owns the runtime, the links and (in pty mode) the servers and the ticker thread."""

    def __init__(self, config: SimRigConfig, clock: Clock, plant: Plant | None = None) -> None:
        self.config = config
        self.clock = clock
        cfgs = config.drive_configs()
        self.plant = plant or RigidPlant(n_axes=len(cfgs))
        self.runtime = SimRuntime(self.plant, cfgs, clock, seed=config.seed)
        self.links: list[WireLink] = []
        for i, drive in enumerate(self.runtime.drives):
            wcfg = replace(config.wire, baud=config.baud, seed=(config.seed * 1000 + i))
            self.links.append(WireLink(drive, wcfg, clock))
        self.urls: list[str] = []
        self.servers: list[PtyDriveServer] = []
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False

    # ------------------------------------------------------------------ construction
    @classmethod
    def in_process(cls, config: SimRigConfig | None = None, clock: Clock | None = None,
                   plant: Plant | None = None, name: str | None = None) -> "SimulatedRig":
        """Drives reachable as ``elmosim://NAME/driveK`` in this process; virtual clock by default."""
        config = config or SimRigConfig()
        rig = cls(config, clock or VirtualClock(), plant)
        base = name or f"rig{id(rig):x}"
        for link, drive in zip(rig.links, rig.runtime.drives):
            rig.urls.append(registry.register(link, f"{base}/{drive.config.name}"))
        return rig

    @classmethod
    def on_ptys(cls, config: SimRigConfig | None = None, plant: Plant | None = None,
                tick_s: float = 0.001) -> "SimulatedRig":
        """One pty per drive on the wall clock, and a ticker that keeps the plant at real time."""
        config = config or SimRigConfig()
        rig = cls(config, RealClock(), plant)
        for link in rig.links:
            rig.servers.append(PtyDriveServer(link).start())
        rig._ticker = threading.Thread(target=rig._tick, args=(tick_s,), name="sim-ticker", daemon=True)
        rig._ticker.start()
        return rig

    @property
    def ports(self) -> list[str]:
        """What a client opens: pty paths in pty mode, ``elmosim://`` URLs in-process."""
        return [s.path for s in self.servers] if self.servers else list(self.urls)

    def _tick(self, tick_s: float) -> None:
        while not self._stop.wait(tick_s):
            self.runtime.advance_to_now()

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2.0)
        for s in self.servers:
            s.stop()
        for url in self.urls:
            registry.unregister(url)

    def __enter__(self) -> "SimulatedRig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
