# Robust bounds on the paper's quadrotor (hierflat.robust): the small-yaw design flown on the full model (13),
# each run checked against a bound certified for the full model that holds while the state stays in the region.
#
# Run it:   hierflat run quadrotor_robust
#
# The paper's bound (7) covers the small-yaw model only.  Here the plant's yaw rotates the thrust in a way the
# design neglects (the mismatch w1 (sin phi sin psi + sin theta cos psi (cos phi - 1)) in x'' and its twin in
# y''), and the yaw PD loop is part of the certified loop.  robust.region is a box of the extended state
# (states not named are not bounded: the mismatch and the noise's effect do not depend on them).
description: "Quadrotor: the paper's two-level design certified on the full model, with a yaw offset and with biases."
defaults:
  model: quadrotor.full
  model_params: {L: 3.0, g: 9.81}
  design_model: quadrotor.simplified
  prolong: {w1: 2}
  outputs: [x, y, z]
  auxiliary:
    phi: {gains: [2, 1], reference: 0.0}
  architecture: two-level
  decay: 3.0
  K: {per_chain: [-3.129, -1.678, -0.3294, -0.025], scale: 1.0e+3}
  R: 119.868
  x0: [1.5, 2.5, 3.5, 0, 0.02, 0, 0.01, 0.01, 0.03, 0, 0, 0.1, 10, 0.1]
  t_span: [0.0, 20.0]
  plan: {kind: straight_line, z0: [1, 2, 3], zf: [5, 7, 8]}
  robust:
    region: {phi: [-0.012, 0.012], phi_dot: [-0.02, 0.02], theta: [-0.9, 0.5], psi: [-0.4, 0.8],
             theta_dot: [-10, 8], psi_dot: [-6, 9], w1: [6, 14], w1_dot: [-50, 40]}
scenarios:
  paper_start:
    description: "the paper's x_e(t0): zero yaw, which the yaw loop holds, so the neglected terms stay zero"
  yaw_offset:
    description: "the same flight from a yaw of 0.01 rad: the neglected yaw terms act until the PD removes it"
    x0: [1.5, 2.5, 3.5, 0.01, 0.02, 0, 0.01, 0.01, 0.03, 0, 0, 0.1, 10, 0.1]
  bias:
    description: "every measured state off by 1e-4 (a constant bias): the yaw loop settles at -1e-4"
    noise: {kind: constant, value: 1.0e-4}
