# Six manipulators on two CAN buses (issue 15): hil_fig9c's three links on vcan0 and the same
# Table II links lifting fig10's weights on vcan1, one controller over all six (consensus on
# the complete graph of six), the fig9c move and a DE per link. Drive units as hil_fig9c, so
# `dedc-hil simulate` models exactly what crosses both buses and `dedc-hil run
# --config config/dedc-hil-2buses.yaml` against two dedc-sim (one per bus) commands the same.
name: hil_6arms_2buses
description: >
  Two groups of the Table II links on two buses: the first with fig9c's load steps, the second lifting fig10's weights; PD, consensus over all six and a DE per link track the move together.
period_s: 0.001          # 1 kHz
duration_s: 5.0
plant:
  links:                   # 1-3 on vcan0: Table II, B from Table I (as hil_fig9c)
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
                           # 4-6 on vcan1: the same links lifting 0, 0.165, 0.279 kg on a 5 cm
                           # lever (fig10c_consensus_de), the drives limited at 10 A
    - {K: 0.0159, J: 0.0005, B: 0.001, mass_kg: 0.0,   lever_m: 0.05, current_limit_A: 10.0}
    - {K: 0.0259, J: 0.0004, B: 0.001, mass_kg: 0.165, lever_m: 0.05, current_limit_A: 10.0}
    - {K: 0.0459, J: 0.0003, B: 0.001, mass_kg: 0.279, lever_m: 0.05, current_limit_A: 10.0}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}   # G* = the Table I link
  # hil_fig9c's (no limit to speak of) on the first group, fig10c's 8 A below the drives'
  # 10 A on the second, so the DE sees what flows
  current_limit_A: [1000.0, 1000.0, 1000.0, 8.0, 8.0, 8.0]
  pd: {kp: 7.722, kd: 0.7336}   # A/rad, A·s/rad on every link: poles at -20, -20 on G*
  open_loop: null
  consensus: {graph: complete, kp: 400.0, kv: 10.0}   # eq. (27) over all six links
  de:
    compensate: true       # U' = U + D_hat
    C: {num: [144.0, 306.0, 36.0], den: [1.0, 150.0, 0.0]}   # eq. (29)
trajectory: {kind: min_jerk, q0_rad: 0.0, q1_rad: 1.0, t0_s: 0.0, t1_s: 1.0}   # then hold 1 rad
disturbances:              # fig9c's load steps on links 1-3 (N·m); 4-6 carry their weights
  - {signal: d_in, kind: step, t_s: 1.5, value: [0.02, 0.09, 0.04, 0.0, 0.0, 0.0]}
drive:                     # as hil_fig9c: what crosses the buses
  encoder_counts_per_rev: 1048576   # 0x608F: a 20-bit encoder
  rated_current_A: 2.0              # 0x6075 = 2000 mA
  rated_torque_Nm: null             # 0x6076 = K * rated current, per link
