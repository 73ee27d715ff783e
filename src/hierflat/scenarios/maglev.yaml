# Magnetic levitation (hierflat.models.maglev): output the gap p below the magnet (m); input the coil
# voltage (V).  Relative degree 3 = n: static feedback linearizable, singular where the current is 0.
#
# Run it:   hierflat run maglev
description: "Maglev: both hierarchies lower the ball from a 12 mm to a 15 mm gap in 5 s."
defaults:
  model: maglev
  prolong: auto
  decay: 3.0
  # gap p (m), velocity p_dot (m/s), coil current i (A; 0.84 A holds the ball at 12 mm)
  x0: [0.012, 0.0, 0.84]
  t_span: [0.0, 5.0]
  plan: {kind: straight_line, z0: [0.01], zf: [0.015]}
  tracking_poles: [-6, -6, -6]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
