# The kinematic unicycle (hierflat.models.unicycle): flat outputs the position (x, y) in m; inputs the
# speed v (m/s) and the turn rate omega (rad/s).  Static feedback linearization fails (the decoupling
# matrix has rank 1); prolong: auto prolongs the speed once, so x0 ends with the compensator state v.
#
# Run it:   hierflat run unicycle
description: "Unicycle: both hierarchies drive 11 m in 20 s along a straight line."
defaults:
  model: unicycle
  prolong: auto
  decay: 1.0
  # x, y (m), heading theta (rad), then the compensator state v (m/s; singular where v = 0)
  x0: [0.3, -0.2, 0.2, 0.5]
  t_span: [0.0, 20.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [10, 5]}
  tracking_poles: [-2, -2]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
