# A small lab room (4 m x 3 m, metres and seconds) for a differential-drive robot with the
# limits of a ROBOTIS TurtleBot3 Burger (its published specification: maximum translational
# velocity 0.22 m/s, maximum rotational velocity 2.84 rad/s; a body disc of radius 0.105 m
# about the wheel axle). The controlled point is 0.08 m ahead of the axle (dynamics.lookahead),
# so the free space of that point is the room eroded by 0.105 + 0.08 = 0.185 m, and the box of
# its input is |u_i| <= min(0.22, 0.08 * 2.84) / sqrt(2) = 0.1556 m/s (docs/formulation.md,
# the unicycle). A bench along the bottom wall and a pillar stand in the way to the goal.
name: unicycle-lab
environment:
  # the bench stands against the bottom wall: a notch of the boundary
  boundary: [[0, 0], [1.4, 0], [1.4, 0.9], [2.6, 0.9], [2.6, 0], [4, 0], [4, 3], [0, 3]]
  holes:
    - {name: pillar, vertices: [[2.0, 1.8], [2.3, 1.8], [2.3, 2.1], [2.0, 2.1]]}
objective:
  kind: stabilize
  goal: [3.5, 0.5]
dynamics: {model: unicycle, lookahead: 0.08, v_max: 0.22, omega_max: 2.84}
robot: {radius: 0.105}
gains: {K_h: [1.0], K_V: [0.05]}
simulation:
  starts: [[0.4, 0.4, 0.0], [0.5, 2.5, -1.5708], [3.5, 2.5, 3.1416], [1.8, 1.4, 1.5708]]
  random_starts: 20
  seed: 0
