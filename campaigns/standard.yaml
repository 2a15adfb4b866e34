# The standard campaign: 200 scenarios over the space the controller is meant to cover.
#   ./ffsm campaign campaigns/standard.yaml --out runs/standard --workers 2
# Distributions (ffsm_graph/campaign_spec.py): a plain value is fixed, [lo, hi] is uniform,
# {choice: [..]} a uniform choice, {weights: {a: w, ..}} a weighted choice. Scenario i is drawn from
# (seed, i) alone: `runs/standard/scenarios/standard-0007.yaml` is the same file on every machine.
# Nothing here is tuned to the controller: ranges are the paper's workspace and speeds, widened.
name: standard
description: references x obstacles x outages x torque limits x plant mismatch, default controller
seed: 2026
count: 200
duration_s: 12.0
base:                                   # scenario keys common to every draw
  initial_state: {psi0: 0.0}
  leader: {preview_n: 40}
  controller: {Np: 20, Nc: 5}
  evaluation: {settle_s: 1.0}
reference:
  family: {weights: {circle: 2, ellipse: 2, lissajous: 1, figure_eight: 2, waypoints: 1}}
  elbow: {weights: {up: 3, down: 1}}
  circle: {center: [[-0.15, 0.15], [-0.15, 0.15]], radius: [0.9, 1.3], speed: [0.4, 1.0]}
  ellipse: {center: [[-0.1, 0.1], [-0.1, 0.1]], a: [1.0, 1.3], b: [0.8, 1.05], speed: [0.4, 1.0]}
  lissajous: {center: [[1.0, 1.25], [-0.15, 0.15]], amplitude: [[0.25, 0.45], [0.25, 0.5]], speed: [0.3, 0.7]}
  figure_eight: {center: [[1.0, 1.25], [-0.15, 0.15]], amplitude: [[0.3, 0.5], [0.25, 0.45]], speed: [0.3, 0.7]}
  waypoints: {center: [[-0.1, 0.1], [-0.1, 0.1]], radius: [0.95, 1.3], points: {choice: [4, 5, 6]},
              speed: [0.3, 0.8], interpolation: cubic}
obstacles:
  count: {weights: {0: 1, 1: 3, 2: 2, 3: 1}}
  radius: [0.05, 0.15]
  speed: [0.1, 0.5]                     # [m/s] crossing and orbit speed
  motion: {weights: {crossing: 3, orbit: 2, static: 1}}
  aim: {weights: {ee: 3, link: 2, free: 1}}
  encounter_s: [2.5, 10.0]
  orbit_radius: [0.2, 0.6]
cf:
  windows: {weights: {0: 1, 1: 2, 2: 1}}
  length_s: [0.5, 6.0]
  random: {weights: {none: 3, bernoulli: 1, gilbert_elliott: 1}}
  bernoulli_p: [0.01, 0.1]
  gilbert_elliott: {p_gb: [0.005, 0.02], p_bg: [0.1, 0.3]}
  noise_std: {choice: [0.0, 0.0, 0.001, 0.002]}
torque:
  tau_max: [6.0, 12.0]                  # [N m] every joint
plant:                                  # the simulated arm differs from the controller's model
  probability: 0.3
  link2: {m: [0.9, 1.15], I: [0.9, 1.15]}
