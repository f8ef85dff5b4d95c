"""pyserial URL handlers of the simulator (found through ``serial.protocol_handler_packages``)."""
