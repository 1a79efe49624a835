# System identification in open loop: a current excitation with a hard current limit and a
# position window that stops the run (controller.open_loop.window_rad). The three Table II
# links hang straight down with the Fig. 10 loads, a stable pendulum each (link 1, unloaded,
# is a free inertia). `dedc-hil identify` fits K/J, B/J, c/J and m g l / J from the log;
# README "Identifying the links" walks through it.
name: identify_openloop
description: >
  Open-loop excitation for identification: no position loop; each link hangs at -pi/2 (the
  weight below the axis, where gravity restores it), and a Schroeder multisine current of
  0.3-5.5 Hz (0.02 A per tone, 0.11 A peak) is added to a zero open-loop current for 10 s, under
  a 1 A current limit. The run stops if a link leaves -pi/2 +- 1 rad.
period_s: 0.001          # 1 kHz
duration_s: 10.5
plant:
  links:                   # Table II (B from Table I) with 0, 0.165, 0.279 kg on a 5 cm lever
    - {K: 0.0159, J: 0.0005, B: 0.001, mass_kg: 0.0,   lever_m: 0.05, current_limit_A: 10.0, q0_rad: -1.5707963}
    - {K: 0.0259, J: 0.0004, B: 0.001, mass_kg: 0.165, lever_m: 0.05, current_limit_A: 10.0, q0_rad: -1.5707963}
    - {K: 0.0459, J: 0.0003, B: 0.001, mass_kg: 0.279, lever_m: 0.05, current_limit_A: 10.0, q0_rad: -1.5707963}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}   # unused without consensus and DE
  current_limit_A: 1.0     # the hard limit on every command (the excitation's peak is 0.11 A)
  pd: null
  open_loop:
    current_A: 0.0         # the constant current the excitation is added to
    window_rad: 1.0        # stop (faults.on_control_fault) beyond q0_rad +- 1 rad
  consensus: null          # the links stay independent: one fit per link
  de: null                 # the DE would cancel the gravity the fit is looking for
trajectory:
  kind: multisine          # in open loop a current: amplitudes in A
  q0_rad: -1.5707963       # the hold: the window's centre (q_ref); the links start there
  t0_s: 0.5
  fade_s: 1.0              # faded in by the minimum-jerk shape
  freqs_hz: [0.3, 0.5, 0.8, 1.3, 2.1, 3.4, 5.5]
  amplitude_A: 0.02        # each tone's
  phases_rad: null         # Schroeder's phases
disturbances: []
drive:                     # the emulated drives (as hil_fig9c): what crosses the bus
  encoder_counts_per_rev: 1048576   # 0x608F: 20-bit encoder
  rated_current_A: 2.0              # 0x6075 = 2000 mA: 0.1 % steps of 2 mA
  rated_torque_Nm: null             # 0x6076 = K * rated current, per link
