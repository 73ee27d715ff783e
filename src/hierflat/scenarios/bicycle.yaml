# The kinematic bicycle about its rear axle (hierflat.models.bicycle): flat outputs the rear axle's
# position (x, y) in m; inputs the speed v (m/s) and the steering rate omega (rad/s).
#
# Run it:   hierflat run bicycle
#
# prolong: auto finds the speed prolonged twice (the compensator states v, v_dot follow the model's
# states in x0); the design is synthesized for the decay rate and R: auto (no lag behind the plan).
description: "Kinematic bicycle: both hierarchies along a straight line of 22 m in 20 s."
defaults:
  model: bicycle
  model_params: {wheelbase: 2.5}
  prolong: auto
  decay: 1.0
  # x, y (m), heading theta, steering angle delta (rad), then the compensator states v (m/s), v_dot
  x0: [0.5, -0.3, 0.1, 0.0, 1.0, 0.0]
  t_span: [0.0, 20.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [20, 10]}
  tracking_poles: [-2, -2, -2]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
