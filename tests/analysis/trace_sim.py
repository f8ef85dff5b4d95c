"""Recordings for the hidden-effect suite, made by the test on the simulated rig (runner + simulated drives +
simulated DAQ): a short campaign over a few frequencies with one undeclared simulator effect."""

from __future__ import annotations

from pathlib import Path

FREQS_HZ = (1.5, 2.5, 3.5)


def record(out_dir: Path, effects: list[dict] | None = None, *, realistic: bool = False, dwell_s: float = 3.0,
           telemetry_hz: float = 500.0, freqs_hz=FREQS_HZ, fsm_rate_hz: float | None = None, seed: int = 0,
           name: str = "hidden", tare: bool = False, fsm: bool = True) -> Path:
    """Run the campaign on the simulated rig with ``effects`` ([{name, params}]); return the MCAP path.

    ``tare``: first measure a tare at rest (motors off, as ``rig tare`` does) on the same simulated rig and run
    with it (the recorded wrench is then tared); ``fsm=False``: a rig without a force sensor (no /fsm topics)."""
    from rig.campaign import expand
    from rig.cli.run_cmds import experiment_file
    from rig.config import CampaignConfig, SimEffectSpec, load_rig
    from rig.runner.runner import Runner
    from rig.runner.session import open_session

    rig = load_rig(experiment_file("sim_rig.yaml"))
    rig.sim.effects = [SimEffectSpec(name=e["name"], params=dict(e.get("params", {}))) for e in effects or []]
    rig.sim.realistic = realistic
    rig.sim.seed = seed
    if fsm_rate_hz is not None:
        rig.fsm.rate_hz = fsm_rate_hz
    camp = CampaignConfig.model_validate({
        "name": name, "steps": [{"f_hz": f, "phs_deg": 7.0, "dwell_s": dwell_s} for f in freqs_hz],
        "telemetry_hz": telemetry_hz, "ramp_hz_per_s": 4.0, "settle_s": 0.5, "operator": {"prompt": False}})
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.mcap"
    if not fsm:
        rig.fsm.source = "none"
    if tare:
        rig.fsm.tare = _measure_tare(rig, out_dir / f"{name}_tare.yaml")
    session = open_session(rig)
    try:
        res = Runner(session, camp, expand(camp), path, operator="test", yes=True).run()
    finally:
        session.close()
    if not res.ok:
        raise RuntimeError(f"simulated run failed: {res.exit_reason}")
    return Path(res.run_file) if getattr(res, "run_file", None) else path


def _measure_tare(rig, target: Path, seconds: float = 0.5) -> Path:
    """What ``rig tare`` does, on this rig: motors off, average the untared wrench, save the tare file."""
    from rig.runner.session import open_session

    session = open_session(rig)
    try:
        session.tare_at_rest(seconds, target)
    finally:
        session.close()
    return target
