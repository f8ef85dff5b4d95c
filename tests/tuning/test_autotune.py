"""The automated App. 7.1 procedure on a simulated drive: bounded, ends with the motor off, and the gains it
finds hold a 4 Hz crank speed within the report's ±0.1°."""

import numpy as np
import pytest

import sim_backends  # noqa: F401
from drivers.elmo import ElmoDrive
from drivers.elmo.recorder import parse_upload, signal_mask
from rig.tuning.autotune import TuneBounds, tune_axis
from sim_backends.plant import RigidPlant
from sim_backends.simrig import SimRigConfig, SimulatedRig


@pytest.fixture
def rig():
    r = SimulatedRig.in_process(SimRigConfig(n_drives=1), plant=RigidPlant(n_axes=1, damping_nms_rad=0.04))
    yield r
    r.close()


def test_tuning_is_bounded_and_the_gains_track_4_hz(rig, tmp_path):
    d = ElmoDrive(rig.ports[0])
    bounds = TuneBounds(max_current_a=6.0, factor=1.5)  # coarser steps than the default: a quicker test
    res = tune_axis(d, rig.clock, name="drive1", counts_per_motor_rev=2000, bounds=bounds)
    assert not rig.runtime.drives[0].motor_on  # every trial ends with the motor off
    speed_trials = [t for t in res.trials if t.stage == "speed"]
    assert all(t.peak_current_a <= bounds.max_current_a for t in speed_trials if t.ok)
    ki_trials = [t for t in speed_trials if t.gains["KI2"] > 0]
    assert ki_trials  # the KI stage ran (it ends at 15 % overshoot or, as here, at the current bound)
    kp_trials = [t for t in speed_trials if t.gains["KI2"] == 0]
    for stage in (kp_trials, ki_trials):  # only the last trial of a stage may break a bound: it ends the stage
        assert all(t.ok for t in stage[:-1])
    assert 0 < res.KP2 <= bounds.kp2_max and 0 < res.KI2 <= bounds.ki2_max and 0 < res.KP3 <= bounds.kp3_max
    # the tuned gains hold a 4 Hz (144000 counts/s) jog within ±0.1° (10 counts) after the transient
    d.set_unit_mode(5)
    d.set_gains(kp={2: res.KP2, 3: res.KP3}, ki={2: res.KI2}, ff={1: 10.0, 2: 1.0})
    d.set_profile(accel_counts_s2=1e7, decel_counts_s2=1e7, smoothing_ms=50)
    d.motor_on()
    d.jog(144000)
    rig.clock.sleep(0.5)  # the start transient
    # the drive's own position error PE = reference - PX, sampled by the drive's recorder at 4 kHz
    from drivers.elmo import recorder

    recorder.configure(d, ["PE"], gap=1, length=3600)
    recorder.arm(d, "now")
    rig.clock.sleep(0.95)
    e = recorder.upload(d, "PE").values
    d.safe_off()
    assert len(e) == 3600
    assert np.abs(e).max() <= 10.0


def test_recorder_upload_parse_and_errors():
    import struct

    from drivers.elmo import ElmoProtocolError

    raw = struct.pack("<HHIIfI", 2, 0, 3, 1, 0.00025, 123) + struct.pack("<3i", 10, -20, 30)
    sig = parse_upload(raw.hex().upper())
    assert list(sig.values) == [10, -20, 30] and sig.period_s == pytest.approx(0.00025) and sig.tm0_us == 123
    with pytest.raises(ElmoProtocolError, match="header says 4 samples"):
        parse_upload((struct.pack("<HHIIfI", 2, 0, 4, 1, 0.00025, 0) + struct.pack("<3i", 1, 2, 3)).hex())
    with pytest.raises(ValueError, match="unknown recorder signal"):
        signal_mask(["PX", "XX"])
    assert signal_mask(["PX", "VX"]) == 0b11
