# Robust bounds (hierflat.robust): the planar VTOL's epsilon = 0 design flown on plants it was not designed
# for, each run checked against a certified bound that holds while the state stays in the region below.
#
# Run it:   hierflat run pvtol_robust
#
# robust.region is a box of the extended state; the bound covers ||y - eta|| on the true plant while the run
# stays in it (the report says whether it did).  With noise, the noise model's own bound is used (a constant
# bias or uniform noise), or robust.noise_bound if given.
description: "PVTOL: certified bounds with a model mismatch (epsilon = 0.05) and with a measurement bias."
defaults:
  model: pvtol
  design_model: pvtol
  design_params: {epsilon: 0.0, gravity: 1.0}
  prolong: auto
  architecture: two-level
  decay: 1.0
  # x, y, theta, x_dot, y_dot, theta_dot, then the compensator states u1 (hover: u1 = g), u1_dot
  x0: [0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0]
  t_span: [0.0, 10.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [2, 1]}
  robust:
    region: {x: [-1, 3], y: [-1, 2], x_dot: [-1, 1], y_dot: [-1, 1], theta: [-0.7, 0.7], theta_dot: [-2.5, 2.5],
             u1: [0.8, 1.6], u1_dot: [-1.5, 1.5]}
scenarios:
  mismatch:
    description: "the plant has epsilon = 0.05 (its rolling moment couples into the translation)"
    model_params: {epsilon: 0.05, gravity: 1.0}
  bias:
    description: "the plant is the design model; every measured state is off by 1e-3"
    model_params: {epsilon: 0.0, gravity: 1.0}
    noise: {kind: constant, value: 0.001}
  three_level_gravity:
    description: "three-level, the plant's gravity 1.2 times the design's: the bound is on the true plant"
    model_params: {epsilon: 0.0, gravity: 1.2}
    architecture: three-level
    tracking_poles: [-2, -2, -2, -2]
