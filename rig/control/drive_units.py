"""Documented copy of the simulated Whistle drive's gain units (``sim_backends/whistle/scaling.py``;
derivation in docs/drive_gain_units.md). ``rig`` may not import ``sim_backends``, so the constants are
repeated here; ``tests/control/test_drive_units.py`` checks that both agree.

The drive loop (every drive sample)::

    v_cmd = KP[3]*KP3_PER_S * (p_ref - PX) + FF[2] * v_ref                        [counts/s]
    i_cmd = KP[2]*KP2_A_PER_COUNT_S * (e_v + KI[2]*KI2_RAD_S * integral(e_v) dt)  [A]   (series PI)
            + FF[1]*FF1_A_PER_COUNT_S2 * a_ref                                    (e_v = v_cmd - v)
"""

from __future__ import annotations

import math

REF_M_EQ_A_S2_PER_RAD = 0.0026
REF_COUNTS_PER_REV = 36000
REF_M_EQ_A_PER_COUNT_S2 = REF_M_EQ_A_S2_PER_RAD * 2.0 * math.pi / REF_COUNTS_PER_REV
KP2_A_PER_COUNT_S = 2.28e-6  # A per (count/s) of speed error, per unit of KP[2]
KI2_RAD_S = 1.77  # rad/s of series-PI corner frequency, per unit of KI[2]
KP3_PER_S = 0.375  # 1/s of position-loop gain, per unit of KP[3]
FF1_A_PER_COUNT_S2 = REF_M_EQ_A_PER_COUNT_S2 / 10.0  # A per (count/s^2), per unit of FF[1]
# FF[2] is a plain ratio (1 = the profile speed fed forward in full).

# The report's App. 7.2 gains, for comparison.
REPORT_GAINS = {"KP2": 150.0, "KI2": 100.0, "KP3": 500.0, "FF1": 10.0, "FF2": 1.0}
