# Second-order (double integrator) variant of fig7.yaml: the same obstacle and patrol.
# Certified by the handoff design (the order-2 default, FORMULATION 5b); the walls carried
# around the patrol cycle settle after a few passes.
# maps/uncertified/fig7-order2-paper.yaml is the paper's design of the same map: not certified.
name: fig7-order2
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
simulation:
  starts: [[10, 40]]
  random_starts: 5
  seed: 0
