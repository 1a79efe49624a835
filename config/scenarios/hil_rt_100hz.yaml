# Realtime HIL where the machine cannot keep 1 kHz (the vcan-vm guest: one CPU for the daemon,
# dedc-sim and the MCAP writer, and syscalls that cost ~0.1 ms): 100 Hz, PD + consensus with
# gains for that rate. fig9c's DE and PD (poles at -20 and C(s) up to 150 rad/s) need >= 200 Hz
# and a steady schedule; simulate shows the PD + consensus here stable down to 50 Hz.
name: hil_rt_100hz
description: >
  Realtime timing test: three Table II links on the fig9 move at 100 Hz, PD with poles at -10
  on G* plus consensus, no loads (a timed load step would land where a stall of the guest
  puts it: realtime cycles are skipped, physics periods are not).
period_s: 0.01           # 100 Hz
duration_s: 10.0
plant:
  links:                   # Table II; B from Table I
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}   # G* = the Table I link
  current_limit_A: 5.0
  pd: {kp: 1.931, kd: 0.3475}   # A/rad, A·s/rad: poles at -10, -10 on G* (J* w^2 / K*, ...)
  open_loop: null
  consensus: {graph: complete, kp: 100.0, kv: 5.0}   # eq. (27): s^-2, s^-1
  de: null
trajectory: {kind: min_jerk, q0_rad: 0.0, q1_rad: 1.0, t0_s: 0.0, t1_s: 1.0}   # then hold 1 rad
disturbances: []
drive:                     # as hil_fig9c: what crosses the bus
  encoder_counts_per_rev: 1048576
  rated_current_A: 2.0
  rated_torque_Nm: null
