name: paper
description: paper circle, one obstacle met twice (T1 = 3.0 s, T2 = 9.28 s), two 2
  s CF windows
model:
  m0: 40.0
  I0: 6.667
  base_size: [1.0, 1.0]
  mount: [0.5, 0.0]
  links:
  - {a: 0.5, b: 0.5, m: 4.0, I: 0.333}
  - {a: 0.5, b: 0.5, m: 3.0, I: 0.25}
initial_state:
  theta: []
  psi0: 0.0
  elbow: up
  motion: on_reference
  theta_dot: []
leader:
  trajectory:
    type: circle
    center: [0.0, 0.0]
    radius: 1.0
    omega: 1.0
    phase: 0.0
  preview_n: 40
  dropouts:
    windows:
    - [5.0, 7.0]
    - [10.8, 12.8]
obstacles:
- id: 0
  radius: 0.1
  motion:
    type: paper
    center: [-1.3859894952406235, 0.1975680112838141]
    radius: 0.4
    omega: -1.0
    phase: 2.858407346410207
controller:
  h: 0.01
  Np: 20
  Nc: 5
  Q: 1000000.0
  Q_terminal: 1.0
  T: 0.01
  relinearize: true
  tau_max: [10.0]
  theta_min: [-.inf]
  theta_max: [.inf]
  theta_dot_max: [.inf]
  xi: 0.5
  d_if: 0.3
  d_sr: 0.1
  d_uf: 0.05
  damper_margin: 0.01
  brake_accel: 2.0
  closing_gain: 1.5
  stopping_activation: true
  damper_braking: true
  braking_share: 0.5
  braking_rows_hard: true
  stopping_swing: true
  stopping_decel_share: 1.0
  max_obstacles: 1
  damper_stride: 1
  torque_stride: 5
  held_torque_weight: 100.0
  slack_weight_soft: 100000.0
  slack_weight_hard: 1000000000.0
  slack_quadratic: 10000.0
  ref_shaping: true
  ref_clearance: 0.07
  ref_slope: 0.5
  slack_scale: 0.001
  qp_solver: daqp
  osqp_max_iter: 1000
  osqp_time_limit: 0.0
  osqp_eps_abs: 1.0e-06
  osqp_eps_rel: 1.0e-06
  osqp_rho: 0.01
  osqp_adaptive_rho_interval: 25
  osqp_polish: false
  osqp_check_termination: 10
  brake_weight: 1000.0
  cf_timeout: 0.05
  cf_clear_count: 3
  predictor: circle
  predictor_K: 5
  predictor_N: 40
  max_prediction_horizon: 3.0
  predictor_history: 8.0
  predictor_holdout: 1.0
  prediction_trust_max: 0.1
  trusted_prediction_horizon: 10.0
  rejoin: false
  rejoin_accel: 1.0
  rejoin_speed: 1.5
  rejoin_threshold: 0.005
  obstacle_timeout: 0.05
  obstacle_margin_rate: 0.2
sim:
  substeps: 10
  plant_kernel: auto
  tau_max: []
  command_timeout_s: 0.05
  lockstep_wait_for: [leader, obstacles]
  lockstep_resend_s: 0.2
  lockstep_max_speed: 0.0
  diagnostics_period_s: 1.0
  markers_every: 10
  model: {}
run: {mode: lockstep, duration_s: 13.0, period_s: 0.01, discovery_timeout_s: 20.0,
  background_nice: 10}
recording:
  topics: []
  compression: zstd
evaluation: {settle_s: 1.0, lap_period_s: 0.0}
