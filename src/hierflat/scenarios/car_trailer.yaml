# A car pulling one trailer (hierflat.models.car_trailer): flat outputs the trailer's axle position
# (x1, y1) in m; inputs the car's speed v (m/s) and turn rate omega (rad/s).
#
# Run it:   hierflat run car_trailer
#
# prolong: auto cannot prolong the car's speed; it transforms the inputs first (the trailer's speed
# v_t = v cos(theta0 - theta1)) and prolongs v_t twice: x0 ends with the compensator states v_t, v_t_dot.
description: "Car with one trailer: both hierarchies move the trailer 11 m in 20 s."
defaults:
  model: car_trailer
  model_params: {trailer_length: 1.0}
  prolong: auto
  decay: 1.0
  # x1, y1 (m), car heading theta0, trailer heading theta1 (rad), then v_t (m/s), v_t_dot
  x0: [0.2, -0.1, 0.3, 0.2, 0.5, 0.0]
  t_span: [0.0, 20.0]
  plan: {kind: straight_line, z0: [0, 0], zf: [10, 5]}
  tracking_poles: [-2, -2, -2]
scenarios:
  two_level: {architecture: two-level}
  three_level: {architecture: three-level}
