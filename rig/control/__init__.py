"""Control design and identification analysis (report §3.1, §4, App. 6, App. 7.1).

* :mod:`rig.control.pid_design` — the one-parameter series PID (eqs. 47–56) from the model parameters.
* :mod:`rig.control.cascade` — the equivalent cascaded P–PI drive gains, loop margins on the linearised plant.
* :mod:`rig.control.drive_units` — the simulated drive's gain units (documented copy of the simulator's).
* :mod:`rig.control.identify` — identification of a current-mode recording: FRF, subspace fit, frequencies.

See docs/control_design.md and docs/identification.md.
"""

from rig.control.pid_design import (
    DesignError,
    DesignPlant,
    ParallelPid,
    SeriesPid,
    design_series,
    parallel_to_series,
    reference_eq54,
    series_to_parallel,
    wc_from_servo_error,
)

__all__ = [
    "DesignError", "DesignPlant", "ParallelPid", "SeriesPid", "design_series", "parallel_to_series",
    "reference_eq54", "series_to_parallel", "wc_from_servo_error",
]
