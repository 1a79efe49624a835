# Fig. 10's link 2 alone (0.165 kg on a 5 cm lever, J = 0.0004) working around 1 rad, where the
# load is an inverted pendulum: linearised at q0 = 1 rad, G2 = 1/(J s^2 + B s - m g l sin 1)
# has a pole at +11.86 rad/s. C(s) is designed for that unstable G (README "DE design"):
#   dedc-hil design --linearise-at 1 --scenario config/scenarios/fig10c_consensus_de.yaml \
#       --link 2 --cancel desirable --integrator --poles "-40,-60+30j,-60-30j" --out de.yaml
# and simulated here with the nonlinear plant (gravity m g l cos q in the plant physics).
name: fig10_link2_unstable_de
description: >
  One loaded link held above the horizontal and moved around 1 rad: PD on the Table I model and a DE whose C(s) is designed for the link linearised at 1 rad (unstable), so the DE loop 1 + C G is stable with the real, unstable plant.
period_s: 0.001          # 1 kHz
duration_s: 4.0
plant:
  links:                   # Fig. 10 link 2 (Table II, B from Table I), starting at rest at 1 rad
    - {K: 0.0259, J: 0.0004, B: 0.001, mass_kg: 0.165, lever_m: 0.05, current_limit_A: 10.0, q0_rad: 1.0}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}   # G* = the Table I link, as fig10c
  current_limit_A: 8.0     # below the drive's own limit (10 A), so the DE sees what flows
  pd: {kp: 7.722, kd: 0.7336}   # A/rad, A·s/rad: poles at -20, -20 on G*
  open_loop: null
  consensus: null          # one link
  de:
    compensate: true       # U' = U + D_hat
    # from `dedc-hil design ... --out`: closed-loop poles of 1 + C G at -14.36 (the cancelled
    # stable pole of G), -40, -60 +- 30j; C = 175.096 (s + 14.3557)(s + 15.8766)/(s (s + 171.856))
    C: {num: [175.09614939529254, 5293.55633889253, 39907.82901332172], den: [1.0, 171.85573293673866, 0.0]}
trajectory: {kind: min_jerk, q0_rad: 1.0, q1_rad: 1.2, t0_s: 0.5, t1_s: 1.5}   # then hold 1.2 rad
disturbances:
  - {signal: d_in, kind: step, t_s: 2.5, value: 0.02}   # N·m, as Fig. 7's input disturbance
drive:                     # the emulated drives (as fig10c): what crosses the bus
  encoder_counts_per_rev: 1048576   # 0x608F: 20-bit encoder
  rated_current_A: 2.0              # 0x6075 = 2000 mA: 0.1 % steps of 2 mA
  rated_torque_Nm: null             # 0x6076 = K * rated current
