# System identification of the three Table II links with the Fig. 10 loads: a multisine
# reference on top of a hold under the PD (closed loop, the safe default on a rig), with the
# emulated drives' bus units. `dedc-hil identify` fits each link's K/J, B/J, c/J and m g l / J
# from the log; README "Identifying the links" walks through it.
name: identify_table2
description: >
  Excitation for identification: each link holds -0.6 rad (lever below horizontal, where the weight hangs
  like a pendulum) and follows a Schroeder multisine of 0.1-3 Hz for 10 s, so the velocity, the acceleration
  and cos(q) all vary; PD only, well inside the current limit.
period_s: 0.001          # 1 kHz
duration_s: 10.5
plant:
  links:                   # Table II (B from Table I) lifting 0, 0.165, 0.279 kg on a 5 cm lever
    - {K: 0.0159, J: 0.0005, B: 0.001, mass_kg: 0.0,   lever_m: 0.05, current_limit_A: 10.0, q0_rad: -0.6}
    - {K: 0.0259, J: 0.0004, B: 0.001, mass_kg: 0.165, lever_m: 0.05, current_limit_A: 10.0, q0_rad: -0.6}
    - {K: 0.0459, J: 0.0003, B: 0.001, mass_kg: 0.279, lever_m: 0.05, current_limit_A: 10.0, q0_rad: -0.6}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}   # unused without consensus and DE
  current_limit_A: 8.0     # below the drives' 10 A, so the logged u is the current that flows
  pd: {kp: 7.722, kd: 0.7336}   # the fig9/fig10 gains
  open_loop: null
  consensus: null          # the links stay independent: one fit per link
  de: null                 # the DE would cancel the gravity the fit is looking for
trajectory:
  kind: multisine
  q0_rad: -0.6             # the hold; the links start there (plant q0_rad)
  t0_s: 0.5                # settle under gravity first
  fade_s: 1.0              # faded in by the minimum-jerk shape
  freqs_hz: [0.1, 0.23, 0.47, 0.83, 1.37, 2.11, 3.07]
  amplitudes_rad: [0.3, 0.2, 0.12, 0.08, 0.05, 0.03, 0.02]
  phases_rad: null         # Schroeder's phases
disturbances: []
drive:                     # the emulated drives (as hil_fig9c): what crosses the bus
  encoder_counts_per_rev: 1048576   # 0x608F: 20-bit encoder
  rated_current_A: 2.0              # 0x6075 = 2000 mA: 0.1 % steps of 2 mA
  rated_torque_Nm: null             # 0x6076 = K * rated current, per link
