# The kinematic unicycle (hierflat.models.unicycle) through a maze: a certified reach-avoid plan.
# The planned outputs (x, y) keep from every obstacle more than the bound (7) of the design at every
# time (decaying from V(z0, xi0) to gamma(|v|)), so the unicycle cannot touch them; the run reports its
# closest approach next to the plan's certified clearance (see docs/reach_avoid.md).
#
# Run it:   hierflat run unicycle_maze
description: "Unicycle: a certified plan through two walls (a 1.2 m gap) and past a ball, 20 s."
defaults:
  model: unicycle
  prolong: auto
  decay: 3.0
  # x, y (m), heading theta (rad), then the compensator state v (m/s; singular where v = 0)
  x0: [0.3, -0.2, 0.2, 0.5]
  t_span: [0.0, 20.0]
  # obstacles in the space of the abstracted outputs (x, y): boxes, balls, polytopes {A, b} (A y <= b)
  obstacles:
    - box: {lower: [3, -4], upper: [4, 3]}
    - box: {lower: [7, -4], upper: [8, 3.4]}
    - box: {lower: [7, 4.6], upper: [8, 8]}
    - ball: {center: [10, -1], radius: 0.8}
  plan:
    kind: reach_avoid
    z0: [0.3, -0.2]
    zf: [10, 5]
    workspace: {lower: [-2, -4], upper: [12, 8]}
    # bound: design (the decaying bound (7) from this x0), a number, or start_value: c for every start
    # with V(z0, xi0) <= c
    bound: design
    # the unicycle starts and ends moving (speed 0 is singular): 0.5 m/s along the heading 0.2 rad
    start_velocity: [0.49, 0.0993]
    goal_velocity: [0.49, 0.0993]
  tracking_poles: [-2, -2]
scenarios:
  two_level: {architecture: two-level}
  certified_set:
    architecture: two-level
    description: "The same maze, certified for every start with V(z0, xi0) <= 0.9 (not only this one)."
    plan:
      kind: reach_avoid
      z0: [0.3, -0.2]
      zf: [10, 5]
      workspace: {lower: [-2, -4], upper: [12, 8]}
      bound: design
      start_value: 0.9
      start_velocity: [0.49, 0.0993]
      goal_velocity: [0.49, 0.0993]
