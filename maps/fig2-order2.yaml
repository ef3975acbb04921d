# Second-order (double integrator) variant of fig2.yaml: the same corridor, goal and starts.
# Certified by the handoff design (the order-2 default, FORMULATION 5b): each cell's certified
# set carries the speed limits near the corners of its exit face that the next cell needs.
# maps/uncertified/fig2-order2-paper.yaml is the paper's design of the same map: not certified.
name: fig2-order2
environment:
  boundary: [[0, 30], [10, 14], [20, 26], [30, 8], [40, 24], [50, 6], [60, 22], [70, 4],
             [80, 20], [90, 6], [100, 22], [100, 62], [90, 80], [80, 64], [70, 86],
             [60, 66], [50, 88], [40, 68], [30, 84], [20, 66], [10, 82], [0, 72]]
objective:
  kind: stabilize
  goal: [85, 45]
dynamics: {order: 2, input_bound: 1.0, velocity_bound: 1.0}   # |a_i| <= 1, |v_i| <= 1
gains: {K_h: [0.06, 0.5], K_V: [0.01, 0.5], K_vel: [1.0]}   # real poles
decomposition: {method: auto}
simulation:
  starts: [[10, 45], [12, 65], [30, 40]]
  random_starts: 10
  seed: 0
