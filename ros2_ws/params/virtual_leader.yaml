# Parameters of the virtual leader node
#   virtual_leader_node --ros-args -p use_sim_time:=true --params-file ros2_ws/params/virtual_leader.yaml
# The values are the defaults (the paper's reference x = cos t, y = sin t, no dropouts).
# Ranges and meaning: virtual_leader/virtual_leader/params.py (LEADER_SPECS) and docs/leader_obstacles.md.
# trajectory_yaml / dropouts_yaml are STRINGS holding a YAML/JSON mapping (ROS parameters cannot nest):
# keep the single quotes.
virtual_leader:
  ros__parameters:
    mode: auto                 # auto = lockstep iff use_sim_time, else realtime
    rate_hz: 100.0             # pose + preview rate [Hz] (lockstep: publish slots of sim time)
    preview_n: 40              # preview poses r(t + i dt), i = 1..N
    preview_dt: 0.01           # [s]
    frame_id: world
    noise_std: 0.0             # measurement noise on published coordinates [m]
    noise_seed: 0
    trajectory_yaml: '{"type": "circle", "center": [0.0, 0.0], "radius": 1.0, "omega": 1.0, "phase": 0.0}'
    # e.g. '{"windows": [[5.0, 7.0], [12.0, 13.5]], "random": {"model": "bernoulli", "p": 0.02}, "seed": 1}'
    dropouts_yaml: '{"windows": [], "random": {"model": "none"}, "seed": 0}'
    diagnostics_period_s: 1.0  # wall clock [s]
    realtime_start_topic: ''   # realtime: start at the common instant received here (std_msgs/Header; '' = at once)
    realtime_phase_s: 0.0      # realtime, with the start topic: tick this long after the instant [s] (./ffsm run: half a period)
