# A simply connected, corridor-like environment in the spirit of the paper's Fig. 1-2:
# the robot starts on the left (x ~ 10) and must stabilize at a goal on the right (x ~ 85).
name: fig2
environment:
  boundary: [[0, 30], [12, 14], [24, 26], [36, 8], [50, 24], [62, 6], [76, 20], [88, 4],
             [100, 22], [100, 62], [90, 80], [78, 64], [66, 86], [54, 66], [42, 88],
             [28, 68], [14, 84], [0, 72]]
objective:
  kind: stabilize
  goal: [85, 45]
dynamics: {order: 1, input_bound: 1.0}
gains: {K_h: [1.0], K_V: [0.02]}
decomposition: {method: auto}
simulation:
  starts: [[10, 45], [12, 65], [30, 40]]
  random_starts: 10
  seed: 0
