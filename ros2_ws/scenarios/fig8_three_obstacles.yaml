# Regression case (review_d): figure-eight, three obstacles (orbiting, waypoints across link 1,
# drifting), Bernoulli 10 % losses, 2 mm noise. Observed at ed3775c: 1 collision (obstacle 1 on link1,
# clearance -0.099 m at 4.84 s): the QP (60 active damper rows) hits osqp_max_iter with prim_res > 1e-3
# for 0.85 s, the fallback brakes the arm to rest without dampers and the moving obstacle runs into it.
# With osqp_max_iter 10000 no collision (min clearance 0.054 m) but solve p99 127 ms.
# Pass criterion: collisions 0, clearance_below_d_uf 0.
name: fig8_three_obstacles
description: figure-eight, 3 obstacles, bernoulli 0.1 losses, noisy poses
initial_state: {psi0: 0.0, elbow: up, motion: on_reference}
leader:
  trajectory: {type: figure_eight, center: [1.1, 0.0], amplitude: [0.5, 0.4], omega: 0.5}
  dropouts: {random: {model: bernoulli, p: 0.1}, seed: 11}
  noise_std: 0.002
  noise_seed: 5
obstacles:
  - {id: 0, radius: 0.08, motion: {type: circular, center: [1.6, 0.3], radius: 0.25, omega: 0.8, phase: 1.0}}
  - {id: 1, radius: 0.1, motion: {type: waypoints, times: [0.0, 4.0, 8.0, 12.0], points: [[0.4, -1.0], [0.8, -0.5], [0.6, 0.6], [0.3, 1.0]]}}
  - {id: 2, radius: 0.06, motion: {type: constant_velocity, start: [2.2, -0.3], velocity: [-0.08, 0.0]}}
controller: {Np: 20, Nc: 5, tau_max: [10.0], predictor: poly, predictor_K: 3, predictor_N: 60, max_obstacles: 3}
run: {mode: lockstep, duration_s: 13.0}
evaluation: {settle_s: 2.0}
