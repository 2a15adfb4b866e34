# The paper's simulation (Section 5, Figures 4-7): the end effector tracks the circle x = cos t,
# y = sin t; one moving obstacle meets the path twice (avoidance at T1 = 3.0 s and T2 = 3 + 2 pi = 9.28 s);
# two 2 s communication failures (CF) of the virtual leader are bridged by the reference predictor.
# The EE starts on r(0) moving with the reference (from rest it would need ~4.5 s, torque limited,
# to catch up).
name: paper_no_cf
description: paper circle and obstacle, no communication failure
model: {}                       # the paper's system (Table 2 as read in NOTES.md)
initial_state:
  psi0: 0.0                     # theta omitted: IK puts the EE on r(0) at rest
  elbow: up
  motion: on_reference          # the EE starts on r(0) moving with the reference (no catch-up transient)
leader:
  trajectory: {type: circle, center: [0.0, 0.0], radius: 1.0, omega: 1.0, phase: 0.0}
  preview_n: 40
  dropouts:
    windows: []
obstacles:
  - id: 0
    radius: 0.1
    motion: {type: paper}       # orbit of radius 0.4 m about 1.4 (cos 3, sin 3), clockwise at 0.4 m/s
controller:
  Np: 20
  Nc: 5
  tau_max: [10.0]
  predictor: circle
run:
  mode: lockstep
  duration_s: 13.0
  period_s: 0.01
evaluation:
  settle_s: 1.0
