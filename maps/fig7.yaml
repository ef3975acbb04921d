# A non-simply-connected environment with one obstacle, in the spirit of the paper's
# Fig. 7: the robot starts at (10, 40) and patrols counter-clockwise around the obstacle.
name: fig7
environment:
  boundary: [[0, 10], [30, 0], [70, 0], [100, 15], [100, 65], [70, 80], [30, 80], [0, 70]]
  holes:
    - name: obstacle
      vertices: [[35, 30], [55, 25], [68, 38], [60, 52], [40, 55], [30, 44]]
objective:
  kind: patrol
  around: obstacle
  direction: ccw
dynamics: {order: 1, input_bound: 1.0}
gains: {K_h: [1.0], K_V: [0.02]}
simulation:
  starts: [[10, 40]]
  random_starts: 5
  seed: 0
deformations:   # the paper's Fig. 8: obstacle enlarged, and rotated
  - {name: obstacle-larger, hole: obstacle, scale: 1.3}
  - {name: obstacle-rotated, hole: obstacle, rotate_deg: 30}
