# Monte Carlo of fig9c under model mismatch: every link's J and K drawn log-uniformly from
# 0.5x to 2x of its Table II value, independently per link (`each`), 5 s at 1 kHz.
#   dedc-hil sweep config/sweeps/fig9c_mismatch_mc.yaml --out /tmp/mc --runs 1000
base: fig9c_consensus_de
vary:
  - name: J_scale
    path: plant.links[*].J
    scale: true
    each: true
    distribution: {kind: loguniform, low: 0.5, high: 2.0}
  - name: K_scale
    path: plant.links[*].K
    scale: true
    each: true
    distribution: {kind: loguniform, low: 0.5, high: 2.0}
runs: 200
seed: 1
metrics: {after_s: 1.5, diverged_rad: 10.0}
plot: {line: J_scale, metric: tracking_after_max_rad}
