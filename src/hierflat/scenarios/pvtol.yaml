# The planar VTOL aircraft (hierflat.models.pvtol).  With epsilon = 0 its position (x, y) is flat and
# the thrust is prolonged twice; with epsilon != 0 the flat outputs are (x - eps sin theta, y + eps cos theta)
# and prolong: auto first transforms the inputs (a partial linearization), then prolongs the new input.
#
# Run it:   hierflat run pvtol
description: "PVTOL, epsilon = 0 and 0.1: both hierarchies along a straight line in 10 s."
defaults:
  model: pvtol
  prolong: auto
  decay: 1.0
  t_span: [0.0, 10.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [2, 1]}
  tracking_poles: [-2, -2, -2, -2]
scenarios:
  two_level:
    architecture: two-level
    model_params: {epsilon: 0.0, gravity: 1.0}
    # x, y, theta, x_dot, y_dot, theta_dot, then the compensator states u1 (hover: u1 = g), u1_dot
    x0: [0.1, -0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
  three_level:
    architecture: three-level
    model_params: {epsilon: 0.0, gravity: 1.0}
    x0: [0.1, -0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
  two_level_epsilon:
    architecture: two-level
    model_params: {epsilon: 0.1, gravity: 1.0, outputs: flat}
    # the new input nu is the flat output's vertical acceleration (hover: nu = 0), then nu_dot
    x0: [0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0]
  three_level_epsilon:
    architecture: three-level
    model_params: {epsilon: 0.1, gravity: 1.0, outputs: flat}
    x0: [0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0]
