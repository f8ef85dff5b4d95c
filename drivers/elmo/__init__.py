"""ELMO SimplIQ drives (Whistle, Harmonica) over RS232: the ASCII protocol and a drive API.

Knows nothing of the rig: ports are URLs, positions are counts.
"""

from drivers.elmo.codes import MotorFailure, StatusRegister, decode_mf, decode_sr, error_meaning
from drivers.elmo.drive import DEFAULT_BAUD, ElmoDrive, Identity, ProbeResult, Sample, open_port, probe
from drivers.elmo.errors import (
    ElmoConnectionError,
    ElmoError,
    ElmoException,
    ElmoProtocolError,
    ElmoTimeout,
)
from drivers.elmo.protocol import Command, Reply, encode_command, encode_line, format_value, parse_value

__all__ = [
    "Command",
    "DEFAULT_BAUD",
    "ElmoConnectionError",
    "ElmoDrive",
    "ElmoError",
    "ElmoException",
    "ElmoProtocolError",
    "ElmoTimeout",
    "Identity",
    "MotorFailure",
    "ProbeResult",
    "Reply",
    "Sample",
    "StatusRegister",
    "decode_mf",
    "decode_sr",
    "encode_command",
    "encode_line",
    "error_meaning",
    "format_value",
    "open_port",
    "parse_value",
    "probe",
]
