"""The six-axis force sensing module (FSM): calibration maths, DAQ sources, the reader, tare, processing.

Report App. 8.1: ``V = S·F_n``, ``W_origin = A(a, b)·F_n``, ``W_origin = B(P)·W_P`` ⇒ ``W_P = B⁻¹·A·S⁻¹·V``.
Imports nothing of the project outside ``drivers``. See docs/fsm.md.
"""

from drivers.fsm.array_source import ArrayDaqSource
from drivers.fsm.calibration import (
    Calibration,
    CalibrationError,
    Ranges,
    calibration_from_dict,
    default_calibration,
    load_calibration,
    matrix_A,
    save_calibration,
)
from drivers.fsm.daq import (
    DaqBlock,
    DaqEndOfData,
    DaqError,
    DaqNotAvailable,
    DaqOverrun,
    DaqProtocolError,
    DaqSource,
    DaqSourceBase,
    DaqTimeout,
)
from drivers.fsm.daq_socket import BlockDecoder, SocketDaqSource, encode_block
from drivers.fsm.nidaq import NidaqmxSource
from drivers.fsm.reader import (
    FsmReader,
    OverRangeChannel,
    OverRangeSummary,
    WrenchBlock,
    convert_blocks,
    over_range_mask,
    volts_over_range_mask,
)
from drivers.fsm.tare import Tare, TareError, TareMismatch, load_tare, measure_tare, save_tare
from drivers.fsm.transforms import (
    AXES,
    BODY_CENTRE_M,
    matrix_B,
    wrench_at_body_centre,
    wrench_at_origin,
    wrench_at_point,
)

__all__ = [
    "AXES", "BODY_CENTRE_M", "ArrayDaqSource", "BlockDecoder", "NidaqmxSource", "SocketDaqSource", "encode_block", "Calibration", "CalibrationError", "DaqBlock", "DaqEndOfData",
    "DaqError", "DaqNotAvailable", "DaqOverrun", "DaqProtocolError", "DaqSource", "DaqSourceBase", "DaqTimeout",
    "FsmReader", "OverRangeChannel", "OverRangeSummary", "Ranges", "Tare", "TareError", "TareMismatch",
    "WrenchBlock", "calibration_from_dict", "convert_blocks", "default_calibration", "load_calibration",
    "load_tare", "matrix_A", "matrix_B", "measure_tare", "over_range_mask", "save_calibration", "save_tare",
    "volts_over_range_mask", "wrench_at_body_centre", "wrench_at_origin", "wrench_at_point",
]
