# The paper's simulation (Section 5, Figures 4-7): the end effector tracks the circle x = cos t,
# y = sin t; one moving obstacle crosses the path twice (avoidance at T1 and T2); two 2 s
# communication failures (CF) of the virtual leader are bridged by the reference predictor.
name: paper
description: paper circle, one obstacle crossing the path twice, two 2 s CF windows
model: {}                       # the paper's system (Table 2 as read in NOTES.md)
initial_state:
  psi0: 0.0                     # theta omitted: IK puts the EE on r(0) at rest
  elbow: up
leader:
  trajectory: {type: circle, center: [0.0, 0.0], radius: 1.0, omega: 1.0, phase: 0.0}
  rate_hz: 100.0
  preview: {n: 40}
  dropouts:
    windows: [[3.0, 5.0], [9.5, 11.5]]
obstacles:
  - id: 0
    radius: 0.1
    motion: {type: paper}
controller:
  Np: 20
  tau_max: [10.0]
  predictor: circle
run:
  mode: lockstep
  duration_s: 14.0
  period_s: 0.01
evaluation:
  settle_s: 1.0
