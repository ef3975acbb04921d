# The paper's deformation experiments on polyplan's maps (`make paper`).
# Each experiment runs the default stages on its map with these deformations instead of the
# map's own, under OUT/paper/<experiment>/, and OUT/paper/report.md puts them together.
description: Bahreinian, Aasi and Tron, Figs. 4, 6 and 8, and where the fixed CLF direction breaks
experiments:
  - name: fig4
    title: "Fig. 4: two deformations of the Fig. 2-like corridor, first order"
    map: ../maps/fig2.yaml
    deformations:
      - {name: squeeze-top, move: [{from: [50, 88], to: [50, 78]}, {from: [30, 84], to: [32, 76]}]}
      - {name: shear, affine: [[1.0, 0.15], [0.0, 1.0]], offset: [0, 0]}
  - name: fig6
    title: "Fig. 6: moved vertices and a stretched map, second order"
    map: ../maps/fig2-order2.yaml
    deformations:
      - {name: moved-vertices, move: [{from: [70, 86], to: [68, 80]}, {from: [10, 14], to: [12, 18]}]}
      - {name: stretched, stretch: [1.2, 1.0]}
  - name: fig8
    title: "Fig. 8: the Fig. 7-like map with the obstacle enlarged, and rotated"
    map: ../maps/fig7.yaml
    deformations:
      - {name: obstacle-larger, hole: obstacle, scale: 1.3}
      - {name: obstacle-rotated, hole: obstacle, rotate_deg: 30}
  - name: limit
    title: "Where it stops working: moving an end of cell 0's exit face further and further"
    map: ../maps/fig2.yaml
    deformations:
      - {name: exit-face-end, move: [{from: [20, 66], to: [35, 66]}], steps: 6}
