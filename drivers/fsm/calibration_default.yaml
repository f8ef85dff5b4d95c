# Calibration of the University of Twente 6-DOF force sensing module (FSM) used on the Robird rig.
# Source: the MSc report, Appendix 8.1 (eqs. 138-141: S, a, b) and Appendix 5.2.1 (ranges, resolutions).
# V = S . F_n (load-cell volts from flexure forces), F_origin = A(a, b) . F_n,
# F_origin = B(x, y, z) . F_ext  =>  F_ext = B^-1 . A . S^-1 . V.
format: robird-fsm-calibration
version: 1
name: ut-fsm-report-app8
description: "UT Mechanical Automation 6-DOF FSM as printed in the report (App. 8.1, App. 5.2.1)"
units:
  S: V/N
  geometry: m
  force: N
  moment: N*m
  voltage: V
# Row i = load-cell voltage V_i, column j = flexure force F_j (V/N).
S:
  - [ 0.2152,  0.0010, -0.0006, -0.0008, -0.0003,  0.0004]
  - [ 0.0008,  0.2135,  0.0009,  0.0010,  0.0033, -0.0012]
  - [-0.0001, -0.0003,  0.2162,  0.0004,  0.0026,  0.0007]
  - [-0.0018,  0.0008,  0.0010,  0.2035,  0.0068, -0.0039]
  - [ 0.0001,  0.0003, -0.0036,  0.0039,  0.2108, -0.0005]
  - [ 0.0015, -0.0005,  0.0017, -0.0086,  0.0061,  0.2067]
a_m: 0.09
b_m: 0.08
ranges:
  force_n: 50.0      # +-50 N in x, y, z
  moment_nm: 8.0     # +-8 N*m about x, y, z
  voltage_min_v: -10.0   # DAQ input range (NI PCI-6221, differential, +-10 V)
  voltage_max_v: 10.0
resolution:
  force_n: 0.009
  moment_nm: 0.0015
accuracy:
  force_rel: 0.008   # 0.8 %
  moment_rel: 0.025  # 2.5 %
