# Parameters of the simulator node (ffsm_sim_node --ros-args --params-file ros2_ws/params/ffsm_sim.yaml).
# The values are the defaults (the paper's system, Table 2 as read in shared/paper/NOTES.md).
# Ranges and meaning: ffsm_sim/ffsm_sim/params.py (SIM_SPECS) and docs/model.md.
ffsm_sim:
  ros__parameters:
    # --- model: base [kg, kg m^2, m], joint-1 mount in the base frame [m]
    model_m0: 40.0
    model_I0: 6.667
    model_base_size: [1.0, 1.0]
    model_mount: [0.5, 0.0]
    # --- links, one entry per link (the length of link_a sets n): a = joint->CoM, b = CoM->next joint [m]
    link_a: [0.5, 0.5]
    link_b: [0.5, 0.5]
    link_m: [4.0, 3.0]
    link_I: [0.333, 0.25]
    # --- initial configuration: at rest, zero momentum, system CoM at the world origin [rad]
    initial_theta: [0.5, 1.0]
    initial_psi0: 0.0
    initial_theta_dot: [0.0]          # [rad/s], one for all joints or one per joint; base velocities from zero momentum
    # --- integration: one torque per control period (ZOH), RK4 substeps per period
    control_period_s: 0.01
    substeps: 10
    plant_kernel: auto
    # --- torque limit [N m] (one value for all joints, or one per joint); beyond it commands are clamped
    tau_max: [10.0]
    # --- mode: lockstep (publishes /clock, advances on each command) | realtime (wall-clock timer)
    mode: lockstep
    command_timeout_s: 0.05          # realtime: older commands give zero torque [s]
    lockstep_wait_for: [leader, obstacles]
    lockstep_start_topic: ''          # hold tick 0 until std_msgs/Empty arrives here ('' = start at once)
    realtime_start_topic: ''          # realtime: start at the common instant received here (std_msgs/Header; '' = at once)
    lockstep_stop_at_s: 0.0           # [s] stop advancing at the first tick >= this (0 = never)
    lockstep_max_speed: 0.0           # lockstep: at most this many times real time (0 = as fast as it answers)
    lockstep_resend_s: 0.2           # lockstep: re-publish tick k after this much wall time without progress [s]
    diagnostics_period_s: 1.0
    markers_every: 10
