# A harder case: a figure-eight reference (it reverses its turning direction, so a circle fit is
# the wrong model half of the time), bursty Gilbert-Elliott link losses on top of one long 2.5 s
# outage, noisy leader poses, and two obstacles: one orbiting across the upper lobe, one drifting
# up towards the lower lobe.
name: figure_eight_bursty
description: figure-eight, bursty losses + a 2.5 s outage, noisy poses, two obstacles
initial_state: {psi0: 0.0, elbow: up, motion: on_reference}
leader:
  trajectory: {type: figure_eight, center: [1.15, 0.0], amplitude: [0.45, 0.35], omega: 0.6}
  preview_n: 40
  dropouts:
    windows: [[6.0, 8.5]]
    random: {model: gilbert_elliott, p_gb: 0.01, p_bg: 0.2, loss_good: 0.0, loss_bad: 0.8}
    seed: 7
  noise_std: 0.0005
  noise_seed: 3
obstacles:
  - {id: 0, radius: 0.08, motion: {type: circular, center: [1.45, 0.55], radius: 0.3, omega: -0.5, phase: 0.0}}
  - {id: 1, radius: 0.1, motion: {type: constant_velocity, start: [1.1, -1.2], velocity: [0.0, 0.06]}}
controller:
  Np: 20
  Nc: 5
  tau_max: [10.0]
  predictor: poly
  predictor_K: 3
  predictor_N: 60
  max_obstacles: 2
run: {mode: lockstep, duration_s: 14.0, period_s: 0.01}
evaluation: {settle_s: 4.0}
