# Parameters of the obstacle node
#   obstacle_node --ros-args -p use_sim_time:=true --params-file ros2_ws/params/obstacle_node.yaml
# The values are the defaults: the paper's single obstacle on a straight line that crosses the reference
# circle (radius 1 m) twice, at t = 2.83 s and 7.17 s.
# Ranges and meaning: obstacle_node/obstacle_node/params.py (OBSTACLE_NODE_SPECS), obstacle_node/motions.py
# and docs/leader_obstacles.md. obstacles_yaml is a STRING holding a YAML/JSON list: keep the single quotes.
obstacle_node:
  ros__parameters:
    mode: auto                 # auto = lockstep iff use_sim_time, else realtime
    rate_hz: 100.0             # realtime publish rate [Hz]; lockstep publishes once per /clock tick
    markers_rate_hz: 10.0      # /obstacles/markers [Hz]
    frame_id: world
    obstacles_yaml: '[{"id": 0, "radius": 0.1, "motion": {"type": "paper", "start": [-2.0, 0.5], "velocity": [0.4, 0.0], "t0": 0.0}}]'
    diagnostics_period_s: 1.0  # wall clock [s]
    realtime_start_topic: ''   # realtime: start at the common instant received here (std_msgs/Header; '' = at once)
    realtime_phase_s: 0.0      # realtime, with the start topic: tick this long after the instant [s] (./ffsm run: half a period)
