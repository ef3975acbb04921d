# fig2-order2 with the paper's second-order design (FORMULATION 4b) instead of the default
# handoff design: every row of its LP holds, yet some states leaving a cell enter the
# next one outside its certified set (5b). The check names the cell and the corner, and
# the exact simulation from there crosses a wall. Not certified, honestly; maps/fig2-order2.yaml
# is the same map with the sound design, certified.
name: fig2-order2-paper
environment:
  boundary: [[0, 30], [10, 14], [20, 26], [30, 8], [40, 24], [50, 6], [60, 22], [70, 4],
             [80, 20], [90, 6], [100, 22], [100, 62], [90, 80], [80, 64], [70, 86],
             [60, 66], [50, 88], [40, 68], [30, 84], [20, 66], [10, 82], [0, 72]]
objective:
  kind: stabilize
  goal: [85, 45]
dynamics: {order: 2, input_bound: 1.0, velocity_bound: 1.0}   # |a_i| <= 1, |v_i| <= 1
gains: {K_h: [0.06, 0.5], K_V: [0.01, 0.5], K_vel: [1.0]}   # real poles
synthesis: {design: paper}   # the paper's 4b, without handoff walls
decomposition: {method: auto}
simulation:
  starts: [[10, 45], [12, 65], [30, 40]]
  random_starts: 10
  seed: 0
