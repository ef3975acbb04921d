# An office floor plan (120 x 80, walls 1 unit thick): three rooms along the top, a
# corridor, an open-plan room with three pillars bottom-left and a closed room
# bottom-right. Doors are the gaps in the walls; walls joined to the outer wall are part
# of the boundary ring, free-standing pillars are holes. Goal: the top-right room.
name: office
environment:
  boundary: [[120, 0], [120, 29], [94, 29], [94, 30], [120, 30], [120, 50], [98, 50],
             [98, 51], [120, 51], [120, 80], [81, 80], [81, 51], [92, 51], [92, 50],
             [58, 50], [58, 51], [80, 51], [80, 80], [41, 80], [41, 51], [52, 51],
             [52, 50], [18, 50], [18, 51], [40, 51], [40, 80], [0, 80], [0, 51], [12, 51],
             [12, 50], [0, 50], [0, 30], [24, 30], [24, 29], [0, 29], [0, 0], [60, 0],
             [60, 29], [32, 29], [32, 30], [86, 30], [86, 29], [61, 29], [61, 0]]
  holes:
    - {name: pillar-a, vertices: [[14, 13], [17, 13], [17, 16], [14, 16]]}
    - {name: pillar-b, vertices: [[28, 13], [31, 13], [31, 16], [28, 16]]}
    - {name: pillar-c, vertices: [[44, 13], [47, 13], [47, 16], [44, 16]]}
    - {name: column, vertices: [[63, 62], [65, 62], [66.4, 63.4], [66.4, 65.4], [65, 66.8],
                                [63, 66.8], [61.6, 65.4], [61.6, 63.4]]}
    - {name: desk, vertices: [[66, 37], [76, 37], [76, 41], [66, 41]]}
objective:
  kind: stabilize
  goal: [100, 68]
dynamics: {order: 1, input_bound: 1.0}
gains: {K_h: [1.0], K_V: [0.02]}
simulation:
  starts: [[8, 8], [20, 70], [100, 10], [60, 40]]
  random_starts: 10
  seed: 0
