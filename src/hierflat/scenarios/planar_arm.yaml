# A two-link planar arm (hierflat.models.planar_arm): outputs the joint angles q1, q2 (rad); inputs the
# joint torques (N m).  Static feedback linearizable (computed torque): no prolongation.
#
# Run it:   hierflat run planar_arm
description: "Two-link arm: both hierarchies swing the joints by 1 and 0.5 rad in 10 s."
defaults:
  model: planar_arm
  model_params: {m1: 1.0, m2: 1.0, l1: 1.0, l2: 1.0}
  prolong: auto
  decay: 2.0
  # q1, q2 (rad), q1_dot, q2_dot (rad/s)
  x0: [0.2, -0.1, 0.0, 0.0]
  t_span: [0.0, 10.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [1.0, 0.5]}
  tracking_poles: [-3, -3]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
