# Regression case (review_d): a 3 N m torque limit, paper circle and obstacle, start at rest.
# Observed at ed3775c: 1 collision (link2, clearance -0.098 m at 3.37 s): the QP stops converging
# (max_iter, prim_res > 1e-3) from 2.67 s, the shifted-plan then brake fallback ignore the obstacle,
# and the brake clips each torque component separately, which accelerates both joints
# (mpc.py NmpcController._fallback). Pass criterion: collisions 0, clearance_below_d_uf 0.
name: low_torque_brake
description: paper circle, tau_max 3, start at rest, paper obstacle
initial_state: {psi0: 0.0, elbow: up, motion: rest}
leader:
  trajectory: {type: circle, center: [0.0, 0.0], radius: 1.0, omega: 1.0}
obstacles:
  - {id: 0, radius: 0.1, motion: {type: paper}}
controller: {Np: 20, Nc: 5, tau_max: [3.0], predictor: circle}
run: {mode: lockstep, duration_s: 13.0}
evaluation: {settle_s: 6.0}
