# Parameters of the controller node (ffsm_nmpc_node --ros-args --params-file ros2_ws/params/ffsm_nmpc.yaml).
# The values are the defaults. Ranges and meaning: ffsm_nmpc_node/ffsm_nmpc_node/params.py (NODE_PARAMS =
# NMPC_PARAMS of config.py + MODEL_SPECS of ffsm_graph/model_params.py + ADAPTER_SPECS) and docs/controller_node.md.
# In lockstep add use_sim_time: true. Keep the model_* / link_* values equal to the simulator's (same names),
# and h equal to the simulator's control_period_s.
ffsm_nmpc:
  ros__parameters:
    # --- controller (NMPC_PARAMS)
    h: 0.01                               # control period / prediction step [s]
    Np: 20                                # prediction horizon [steps]
    Nc: 5                                 # control horizon [steps], inputs held after Nc (<= Np)
    Q: 1000000.0                          # weight on the EE position error, Q(i) of Eq. (10) [1/m^2]
    Q_terminal: 1.0                       # multiplier of Q at the last horizon step [1]
    T: 0.01                               # weight on the input increments, T(i) of Eq. (10) [s^4/rad^2]
    relinearize: true                     # linearise the EE output and the constraint data along the predicted trajectory (true) or freeze them at the current state (false, for comparison)
    tau_max: [10.0]                       # joint torque limit |tau_i| <= tau_max_i [N m] (one value for all joints or one per joint)
    theta_min: [-.inf]                    # lower joint position bound [rad] (-inf: continuous joint)
    theta_max: [.inf]                     # upper joint position bound [rad] (inf: continuous joint)
    theta_dot_max: [.inf]                 # joint rate bound |theta_dot_i| [rad/s]
    xi: 0.5                               # velocity-damper convergence gain xi of Eq. (5) [m/s]
    d_if: 0.3                             # influence distance d_if (minimum activation distance) [m]
    d_sr: 0.1                             # security distance: damper rows are hard below it [m]
    d_uf: 0.05                            # unsafe distance that the clearance must never cross [m]
    damper_margin: 0.01                   # extra clearance the damper keeps above d_uf (covers the discretisation between steps) [m]
    brake_accel: 2.0                      # relative deceleration the arm can safely achieve along an obstacle normal, sets the activation distance [m/s^2]
    closing_gain: 1.5                     # the damper gain is at least closing_gain times the obstacle speed [1]
    stopping_activation: true             # damper activation at least each body's torque-limited stopping distance (weak arms avoid earlier)
    stopping_swing: true                  # stopping_activation: a link swinging onto an obstacle beside it (nearest point inside the segment) stops from the closing speed it reaches, sqrt(v^2 + (omega (d + r))^2)
    stopping_decel_share: 1.0             # share of that torque-limited deceleration the stopping distance assumes [1]
    damper_braking: true                  # damper gain per row at least the chord of the braking curve sqrt(2 a (d - d_u)) (close in as fast as the body can still stop)
    braking_share: 0.5                    # damper_braking: share of min(brake_accel, the torque-limited deceleration) the braking curve assumes [1]
    braking_rows_hard: true               # damper_braking: the rows whose gain is the braking curve's are hard (exact penalty slack_weight_hard), not only those below d_sr
    max_obstacles: 1                      # obstacles handled per step (fixed QP size; the nearest ones are kept)
    damper_stride: 1                      # damper rows at j < Nc, then every damper_stride-th step of the held input and the last [steps]
    torque_stride: 5                      # torque rows at j < Nc, then every torque_stride-th step of the held input and the last [steps]
    held_torque_weight: 100.0             # torque rows of the held input (steps >= Nc) are soft: cost of their violation [1/(N m)^2]
    slack_weight_soft: 100000.0           # linear penalty on a damper row's slack between d_sr and the activation distance [s/m]
    slack_weight_hard: 1000000000.0       # linear penalty on a damper slack below d_sr (exact penalty: the row holds whenever it can) [s/m]
    slack_quadratic: 10000.0              # quadratic penalty on every damper slack (conditioning) [s^2/m^2]
    ref_shaping: true                     # reference shaping: horizon points of the EE reference inside an obstacle disc inflated by ref_clearance are moved to its boundary
    ref_clearance: 0.07                   # clearance between the shaped EE reference and an obstacle disc [m]
    ref_slope: 0.5                        # largest slope of the shaped path against the raw one (hull of the disc and two points along the path; .inf: the disc) [1]
    slack_scale: 0.001                    # qp_solver osqp: the QP carries the damper slacks in scaled units s / slack_scale (keeps the exact-penalty weights out of OSQP's cost scaling) [1]
    qp_solver: daqp                       # QP solver: daqp (dense dual active set, exact; PIQP as its bounded-time backstop) or osqp (ADMM, the former solver)
    osqp_max_iter: 1000                   # OSQP iteration limit per solve
    osqp_time_limit: 0.0                  # OSQP wall-time limit per solve [s] (0: none; nonzero makes runs depend on the machine load)
    osqp_eps_abs: 1.0e-06                  # OSQP absolute tolerance
    osqp_eps_rel: 1.0e-06                  # OSQP relative tolerance
    osqp_rho: 0.01                        # OSQP initial ADMM step rho
    osqp_adaptive_rho_interval: 25        # OSQP adapts rho every this many iterations (0: from the measured setup time, load-dependent)
    osqp_polish: false                    # OSQP solution polishing
    osqp_check_termination: 10            # OSQP checks termination every this many iterations
    brake_weight: 1000.0                  # weight on joint rates in the brake (safe stop) mode [s^2/rad^2]
    cf_timeout: 0.05                      # CF when the newest reference is older than this [s]
    cf_clear_count: 3                     # fresh reference messages needed to clear a CF (hysteresis)
    predictor: auto                       # reference predictor during CF (auto: model selection)
    predictor_K: 5                        # polynomial degree K of Eq. (23)
    predictor_N: 40                       # samples N of the fit window
    max_prediction_horizon: 3.0           # longest CF that is bridged by the predictor; beyond it the arm is brought to rest [s]
    obstacle_timeout: 0.05                # obstacle state older than this is extrapolated with a growing margin [s]
    obstacle_margin_rate: 0.2             # growth rate of the radius of an extrapolated obstacle [m/s]
    predictor_history: 8.0                # received reference kept for the auto predictor (its long-window models: circle, conic, Fourier) [s]
    predictor_holdout: 1.0                # auto predictor: newest part of the history held out to score the candidate models (at most a quarter of the history) [s]
    prediction_trust_max: 0.1             # brake when the predictor's trust bound at the end of the horizon exceeds this (auto predictor; inf: never) [m]
    trusted_prediction_horizon: 10.0      # longest CF bridged by a predictor that reports a trust bound (auto) while the bound stays under prediction_trust_max; the others stop at max_prediction_horizon [s]
    rejoin: false                         # after a CF that braked (or left the EE farther than rejoin_threshold from the reference), re-time the reference along the path from the point nearest the arm until it catches up with real time (false: chase r(t))
    rejoin_accel: 1.0                     # rejoin: bound on the acceleration of the re-timing along the path (|s''| times the path speed) [m/s^2]
    rejoin_speed: 1.5                     # rejoin: bound on the re-timed path's rate s' (times the leader speed) while catching up
    rejoin_threshold: 0.005               # a CF ends with a rejoin only if the EE is farther than this from the reference [m]
    # --- model (shared with ffsm_sim)
    model_m0: 40.0                        # base mass m0 [kg]
    model_I0: 6.667                       # base moment of inertia I0 about its CoM [kg m^2]
    model_base_size: [1.0, 1.0]           # base rectangle (width along base x, height) [m]
    model_mount: [0.5, 0.0]               # position of joint 1 in the base frame [m]
    link_a: [0.5, 0.5]                    # per link: joint to link CoM a_i [m] (length sets n)
    link_b: [0.5, 0.5]                    # per link: link CoM to next joint / EE b_i [m]
    link_m: [4.0, 3.0]                    # per link: mass m_i [kg]
    link_I: [0.333, 0.25]                 # per link: inertia I_i about its CoM [kg m^2]
    # --- ROS adapter
    base_velocity_source: model           # base velocity in qd: model (zero momentum, from theta_dot) or odometry (the twist of /ffsm/base_odom)
    odom_stamp_tolerance_s: 0.0           # a joint state is paired with the base odometry whose stamp is within this of its own [s] (0: the same stamp, as the simulator publishes)
    future_tolerance_s: 0.5               # messages stamped later than the ROS clock by more than this are rejected (future_stamp) [s]
    frame_id: world                       # frame that poses, paths, odometry and obstacles must be in
    base_frame_id: base_link              # child_frame_id the base odometry must carry
    max_abs_position: 10000.0             # positions [m] and angles [rad] beyond this are rejected (huge_value)
    max_abs_rate: 1000.0                  # velocities [m/s, rad/s] beyond this are rejected (huge_value)
    max_preview_poses: 10000              # previews with more poses are rejected (too_long)
    drain_max: 200                        # pending messages served (drained) before a step, at most [1]
    lockstep_input_wait_s: 0.02           # lockstep: wait at most this (wall) for a tick input (leader pose/preview, obstacles) that came at each of the last two steps but not yet for this one [s] (0: never wait)
    lockstep_startup_wait_s: 3.0          # lockstep: before its first step the node waits at most this (wall, from its start) for publishers of the leader pose, preview and obstacles to be matched [s] (0: never wait)
    publish_predicted_path: true          # publish /nmpc/predicted_path
    predicted_path_every: 5               # publish the predicted path every k-th control step [1]
    diagnostics_period_s: 1.0             # wall-clock period of /diagnostics [s]
