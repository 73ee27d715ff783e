# The single-link flexible-joint robot (hierflat.models.flexible_joint, Spong 1987): output the link
# angle q1 (rad); input the motor torque u (N·m).  Relative degree 4 = n: static feedback linearizable,
# with the constant decoupling term k / (I J): singular nowhere.
#
# Run it:   hierflat run flexible_joint
description: "Flexible joint: both hierarchies swing the link from 0 to 1 rad in 10 s."
defaults:
  model: flexible_joint
  decay: 1.0
  # link angle q1, its rate, motor angle q2, its rate (rad, rad/s); at rest, slightly off the plan
  x0: [0.05, 0.0, 0.05, 0.0]
  t_span: [0.0, 10.0]
  plan: {kind: straight_line, z0: [0], zf: [1]}
  tracking_poles: [-3, -3, -3, -3]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
