# Twelve manipulators on one move (issue 15): the Table II links four times over, a different
# load on each group of three, consensus over all twelve, the fig9c controller. Simulation only
# (twelve drives need about 3 CAN buses at 1 kHz: BENCHMARKS.md, scaling).
name: sim_12links
description: >
  Twelve Table II links (four groups of three, each group under its own load) on the fig9c move with PD, DE and consensus over a ring of all twelve: the DE shapes every link into the Table I model and cancels each group's load step, so all twelve track the move together and return to it; the ring couples each link to its two neighbours, so a load on one group reaches the others only through the ring.
period_s: 0.001          # 1 kHz
duration_s: 5.0
plant:
  links:                   # Table II x 4 (groups 1-3, 4-6, 7-9, 10-12); B from Table I
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}   # G* = the Table I link, as in fig9c
  current_limit_A: 1000.0  # the paper's simulation has no current limit
  pd: {kp: 7.722, kd: 0.7336}   # A/rad, A·s/rad on every link: poles at -20, -20 on G*
  open_loop: null
  # A ring 1-2-...-12-1: every link has two neighbours (the Laplacian's largest eigenvalue is
  # 4, near the complete graph of three's 3, so fig9c's gains stay well damped at 1 kHz; a
  # complete graph of twelve would be 12).
  consensus: {graph: ring, kp: 400.0, kv: 10.0}   # eq. (27): s^-2, s^-1
  de:
    compensate: true       # U' = U + D_hat
    C: {num: [144.0, 306.0, 36.0], den: [1.0, 150.0, 0.0]}   # eq. (29), as fig9c
trajectory: {kind: min_jerk, q0_rad: 0.0, q1_rad: 1.0, t0_s: 0.0, t1_s: 1.0}   # then hold 1 rad
disturbances:
  # N·m per link at 1.5 s: group 1 fig9c's loads, group 2 half of them, group 3 one and a
  # half times, group 4 the same loads pushing the other way.
  - signal: d_in
    kind: step
    t_s: 1.5
    value: [0.02, 0.09, 0.04, 0.01, 0.045, 0.02, 0.03, 0.135, 0.06, -0.02, -0.09, -0.04]
drive: null                # ideal measurement: the plant's own q and dq, no quantisation
