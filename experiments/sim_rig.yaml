# The built-in simulated rig: two simulated Whistle drives in-process, the simulated DAQ, realistic
# imperfections (drive clocks 20 ppm apart, serial latency jitter, small Coulomb friction, noise).
backend: sim
drives:
  - name: drive1
    port: elmosim://auto/drive1
    baud: 57600
  - name: drive2
    port: elmosim://auto/drive2
    baud: 57600
fsm:
  source: sim
  rate_hz: 5000
safety:
  max_frequency_hz: 4.0
  max_phase_deg: 15.0
sim:
  clock: virtual
  seed: 0
  realistic: true
