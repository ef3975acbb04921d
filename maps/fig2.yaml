# A simply connected, corridor-like environment in the spirit of the paper's Fig. 1-2:
# the robot starts on the left (x ~ 10) and must stabilize at a goal on the right (x ~ 85).
name: fig2
environment:
  boundary: [[0, 30], [10, 14], [20, 26], [30, 8], [40, 24], [50, 6], [60, 22], [70, 4],
             [80, 20], [90, 6], [100, 22], [100, 62], [90, 80], [80, 64], [70, 86],
             [60, 66], [50, 88], [40, 68], [30, 84], [20, 66], [10, 82], [0, 72]]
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
deformations:   # the paper's Fig. 4: the stored controllers on deformed corridors
  - {name: squeeze-top, move: [{from: [50, 88], to: [50, 78]}, {from: [30, 84], to: [32, 76]}]}
  - {name: shear, affine: [[1.0, 0.15], [0.0, 1.0]], offset: [0, 0]}
  - {name: jitter, jitter: 2.0, seed: 3, samples: 50}
