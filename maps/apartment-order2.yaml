# The apartment of the second-order issue: an L-shaped room (12 x 10 m) with a table and a
# pillar, the goal by the door, a double integrator with tight limits and triangle cells.
# The paper's design meets every row of its LP here and still crashes near corners
# (maps/uncertified/apartment-order2-paper.yaml); the handoff design (the order-2 default,
# FORMULATION 5b) certifies it, with speed limits near the corners.
name: apartment-order2
environment:
  boundary: [[0, 0], [12, 0], [12, 5], [6, 5], [6, 10], [0, 10]]
  holes:
    - name: table
      vertices: [[2, 2], [4.5, 2], [4.5, 3.5], [2, 3.5]]
    - name: pillar
      vertices: [[8, 2], [8.6, 2], [8.6, 2.6], [8, 2.6]]
objective: {kind: stabilize, goal: [1, 9]}
dynamics: {order: 2, input_bound: 0.5, velocity_bound: 0.2}
gains: {K_h: [0.06, 0.5], K_V: [0.01, 0.5], K_vel: [1.0]}
decomposition: {method: triangles}
simulation:
  starts: [[11, 1], [10, 4], [3, 1], [5, 4.5], [1, 5], [3, 8]]
  random_starts: 8
  random_velocity: true
  seed: 0
