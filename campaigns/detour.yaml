# Detour yardstick: the standard campaign's references, speeds and torque limits, one obstacle aimed
# at the EE, no CF, no pose noise, no plant mismatch, so that every encounter's detour is the
# avoidance alone (the standard campaign mixes CF predictor error and noise into it).
#   ./ffsm campaign campaigns/detour.yaml --out runs/detour
# (the report's CF plot needs at least one outage: with none it stops after results/ and summary.json)
name: detour
description: 'detour yardstick: one obstacle aimed at the EE, no CF, no noise, no
  mismatch'
seed: 7
count: 12
duration_s: 8.0
base:
  initial_state:
    psi0: 0.0
  leader:
    preview_n: 40
  controller:
    Np: 20
    Nc: 5
  evaluation:
    settle_s: 1.0
reference:
  family:
    weights:
      circle: 2
      ellipse: 2
      lissajous: 1
      figure_eight: 2
      waypoints: 1
  elbow:
    weights:
      up: 3
      down: 1
  circle:
    center:
    - - -0.15
      - 0.15
    - - -0.15
      - 0.15
    radius:
    - 0.9
    - 1.3
    speed:
    - 0.4
    - 1.0
  ellipse:
    center:
    - - -0.1
      - 0.1
    - - -0.1
      - 0.1
    a:
    - 1.0
    - 1.3
    b:
    - 0.8
    - 1.05
    speed:
    - 0.4
    - 1.0
  lissajous:
    center:
    - - 1.0
      - 1.25
    - - -0.15
      - 0.15
    amplitude:
    - - 0.25
      - 0.45
    - - 0.25
      - 0.5
    speed:
    - 0.3
    - 0.7
  figure_eight:
    center:
    - - 1.0
      - 1.25
    - - -0.15
      - 0.15
    amplitude:
    - - 0.3
      - 0.5
    - - 0.25
      - 0.45
    speed:
    - 0.3
    - 0.7
  waypoints:
    center:
    - - -0.1
      - 0.1
    - - -0.1
      - 0.1
    radius:
    - 0.95
    - 1.3
    points:
      choice:
      - 4
      - 5
      - 6
    speed:
    - 0.3
    - 0.8
    interpolation: cubic
obstacles:
  count: 1
  radius:
  - 0.05
  - 0.15
  speed:
  - 0.1
  - 0.5
  motion:
    weights:
      crossing: 3
      orbit: 2
      static: 1
  aim: ee
  encounter_s:
  - 2.0
  - 5.0
  orbit_radius:
  - 0.2
  - 0.6
cf:
  windows: 0
  random: none
  noise_std: 0.0
torque:
  tau_max:
  - 6.0
  - 12.0
plant:
  probability: 0.0
