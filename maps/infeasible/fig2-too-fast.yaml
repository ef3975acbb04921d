# DELIBERATELY INFEASIBLE: fig2 with K_V = 0.5. Used in the docs to show the diagnostics.
# the robot starts on the left (x ~ 10) and must stabilize at a goal on the right (x ~ 85).
name: fig2-too-fast
environment:
  boundary: [[0, 30], [10, 14], [20, 26], [30, 8], [40, 24], [50, 6], [60, 22], [70, 4],
             [80, 20], [90, 6], [100, 22], [100, 62], [90, 80], [80, 64], [70, 86],
             [60, 66], [50, 88], [40, 68], [30, 84], [20, 66], [10, 82], [0, 72]]
objective:
  kind: stabilize
  goal: [85, 45]
dynamics: {order: 1, input_bound: 1.0}
gains: {K_h: [1.0], K_V: [0.5]}   # deliberately too fast: the CLF asks for more speed than |u_i| <= 1 gives
decomposition: {method: auto, refine: false}   # refinement would split it into thousands of cells
simulation:
  starts: [[10, 45], [12, 65], [30, 40]]
  random_starts: 10
  seed: 0
