# fig7-order2 with the paper's second-order design (FORMULATION 4b) instead of the default
# handoff design: every row of its LP holds, yet some states leaving a cell enter the
# next one outside its certified set (5b). The check names the cell and the corner, and
# the exact simulation from there crosses a wall. Not certified, honestly; maps/fig7-order2.yaml
# is the same map with the sound design, certified.
name: fig7-order2-paper
environment:
  boundary: [[0, 10], [30, 0], [70, 0], [100, 15], [100, 65], [70, 80], [30, 80], [0, 70]]
  holes:
    - name: obstacle
      vertices: [[35, 30], [55, 25], [68, 38], [60, 52], [40, 55], [30, 44]]
objective:
  kind: patrol
  around: obstacle
  direction: ccw
dynamics: {order: 2, input_bound: 1.0, velocity_bound: 1.0}   # |a_i| <= 1, |v_i| <= 1
gains: {K_h: [0.06, 0.5], K_V: [0.01, 0.5], K_vel: [1.0]}   # real poles
synthesis: {design: paper}   # the paper's 4b, without handoff walls
simulation:
  starts: [[10, 40]]
  random_starts: 5
  seed: 0
