"""Simulated hardware: the Whistle drive interpreter, plant physics, the DAQ simulator, injectable
effects and virtual serial ports.

Importing this package registers the ``elmosim://`` pyserial URL scheme, so production code opens an
in-process simulated drive with ``serial.serial_for_url`` unchanged.
"""

import serial

if "sim_backends.serial_handlers" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("sim_backends.serial_handlers")
