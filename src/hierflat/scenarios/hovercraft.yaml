# A planar hovercraft (hierflat.models.hovercraft): flat outputs its position (x, y); inputs the thrust
# along its axis u1 and the turning moment u2.  prolong: auto prolongs the thrust twice.
#
# Run it:   hierflat run hovercraft
description: "Hovercraft: both hierarchies cross 5.8 m in 10 s."
defaults:
  model: hovercraft
  prolong: auto
  decay: 1.0
  # x, y, theta, x_dot, y_dot, theta_dot, then the compensator states u1, u1_dot
  x0: [0.1, -0.1, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0]
  t_span: [0.0, 10.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [5, 3]}
  tracking_poles: [-2, -2, -2, -2]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
