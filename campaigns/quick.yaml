# A quick campaign for CI and a first look: 4 short scenarios, pure mode, well under a minute.
#   ./ffsm campaign campaigns/quick.yaml --out runs/quick
name: quick
description: a few short scenarios from the standard space (CI smoke campaign)
seed: 7
count: 4
duration_s: 4.0
base:
  initial_state: {psi0: 0.0}
  leader: {preview_n: 40}
  controller: {Np: 20, Nc: 5}
  evaluation: {settle_s: 0.5}
reference:
  family: {choice: [circle, ellipse, figure_eight]}
  circle: {radius: [0.95, 1.2], speed: [0.5, 1.0]}
  ellipse: {a: [1.0, 1.2], b: [0.8, 1.0], speed: [0.5, 1.0]}
  figure_eight: {center: [[1.05, 1.2], 0.0], amplitude: [[0.3, 0.45], [0.25, 0.4]], speed: [0.3, 0.6]}
obstacles:
  count: {choice: [0, 1, 2]}
  radius: [0.05, 0.12]
  speed: [0.1, 0.4]
  encounter_s: [1.5, 3.0]
cf:
  windows: {choice: [0, 1]}
  length_s: [0.5, 1.5]
  start_after_s: 0.8
  noise_std: {choice: [0.0, 0.001]}
torque:
  tau_max: [8.0, 12.0]
