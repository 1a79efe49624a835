# README study: fig10b (the fig10 loads; PD + consensus) with every link's J and K
# scaled by a common factor, 0.5x to 2x on a 7 x 7 log grid (49 runs of 4 s at 1 kHz).
#   dedc-hil sweep config/sweeps/study_fig10b_jk.yaml --out /tmp/study_b
base: fig10b_consensus
vary:
  - {name: J_scale, path: "plant.links[*].J", scale: true,
     range: {start: 0.5, stop: 2.0, num: 7, spacing: log}}
  - {name: K_scale, path: "plant.links[*].K", scale: true,
     range: {start: 0.5, stop: 2.0, num: 7, spacing: log}}
metrics: {after_s: 1.5, diverged_rad: 10.0}
plot: {map: [J_scale, K_scale], line: K_scale, metric: tracking_after_max_rad}
