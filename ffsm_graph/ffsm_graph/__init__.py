"""The graph of ffsm-nmpc: scenarios, launcher, ROS domains, golden runs, topic and parameter tools, campaigns, launch files, the ./ffsm CLI."""
