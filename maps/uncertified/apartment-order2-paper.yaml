# apartment-order2 with the paper's second-order design (FORMULATION 4b) instead of the default
# handoff design: every row of its LP holds, yet some states leaving a cell enter the
# next one outside its certified set (5b). The check names the cell and the corner, and
# the exact simulation from there crosses a wall. Not certified, honestly; maps/apartment-order2.yaml
# is the same map with the sound design, certified.
name: apartment-order2-paper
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
synthesis: {design: paper}   # the paper's 4b, without handoff walls
decomposition: {method: triangles}
simulation:
  starts: [[11, 1], [10, 4], [3, 1], [5, 4.5], [1, 5], [3, 8]]
  random_starts: 8
  random_velocity: true
  seed: 0
