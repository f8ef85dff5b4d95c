# The report's open-loop identification experiment (§4, App. 6). NOT a normal campaign: rig/config.py's
# campaign loader does not read this file; the schema is under `identification:` (docs/identification.md).
identification:
  description: open-loop current-mode identification, upside down (stable pendulum), report §4 / App. 6
  mounting: upside_down          # wing pointing down: the open loop is a stable pendulum
  unit_mode: 1                   # UM=1: torque (current) mode, the host commands TC
  sample_time_s: 0.01            # Ts = 0.01 s (100 Hz), eq. 57: Nyquist 50 Hz >= 5 x 9.6 Hz
  duration_s: 60.0
  initial_deflection_deg: 2.0    # small initial output to excite the pendulum mode (App. 6.1)
  limits:
    max_current_a: 0.5           # abort if |IQ| exceeds this
    max_deflection_deg: 30.0     # abort if a crank leaves rest by more than this
  signals:                       # one per motor; different signals so the 2x2 response is separable
    drive1: {type: chirp, f0_hz: 0.0, f1_hz: 10.0, amplitude_a: 0.2}
    drive2: {type: chirp, f0_hz: 10.0, f1_hz: 0.0, amplitude_a: 0.2}     # down-chirp
  alternative_signals:           # App. 6.1: multisine 6-10 Hz at 0.1 A (random phases, seed per drive)
    drive1: {type: multisine, f_min_hz: 6.0, f_max_hz: 10.0, amplitude_a: 0.1, seed: 1}
    drive2: {type: multisine, f_min_hz: 6.0, f_max_hz: 10.0, amplitude_a: 0.1, seed: 2}
  damping_jog:                   # eq. 137: quasi-static current at constant speed (after the chirp)
    speeds_rad_s: [3.0, 6.0, -3.0, -6.0]
    seconds_each: 5.0
  record: [/drive1/state, /drive2/state]    # fields t_host_ns, iq_a, px_counts (rig identify reads these)
  analysis: {command: "rig identify RUN.mcap --json --out DIR", order: 4}
