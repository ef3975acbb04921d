# The apartment of the second-order issue: an L-shaped room (12 x 10 m) with a table and a
# pillar, the goal by the door, a double integrator with tight limits and triangle cells.
# The paper's second-order design meets every row of its LP here, and yet some handoffs
# fail: the check names the cell and the corner (FORMULATION 5b), and the exact simulation
# confirms that a robot entering a cell there can cross a wall. Not certified, honestly.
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
