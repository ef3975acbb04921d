# A random map of benchmarks/falsify.py (seed 1) with a velocity bound 4x the input bound:
# its handoff design has infeasible cells, one of them on a carried wall (it once crashed
# the synthesis with a KeyError; tests/test_handoff_design.py).
decomposition: {method: auto}
dynamics: {input_bound: 2.182724, order: 2, velocity_bound: 8.730897}
environment:
  boundary:
  - [37.704482, 48.08192]
  - [-34.145159, 83.423152]
  - [-68.613767, 44.029491]
  - [-64.859125, 33.911104]
  - [-87.128931, -28.064192]
  - [33.83186, -63.70105]
  - [74.1079, -24.776309]
  - [62.221223, -20.01667]
  holes:
  - name: h0
    vertices:
    - [-12.51087, -20.378692]
    - [-11.986652, -21.89854]
    - [-37.547437, -17.724928]
    - [-26.597289, -4.157836]
gains:
  K_V: [0.01, 0.5]
  K_h: [0.06, 0.5]
  K_vel: [1.0]
name: handoff-fast
objective:
  goal: [-55.87268378054366, 53.7879152742206]
  kind: stabilize
