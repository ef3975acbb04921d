"""Small map files shared by the CLI, hardening and integrity tests."""

#: a valid map with one hole (validation and CLI error tests start from it)
GOOD = """\
name: t
environment:
  boundary: [[0, 0], [100, 0], [100, 60], [0, 60]]
  holes:
    - {name: pillar, vertices: [[40, 20], [60, 20], [60, 40], [40, 40]]}
objective: {kind: stabilize, goal: [90, 30]}
gains: {K_h: [1.0], K_V: [0.02]}
"""

#: certifies every cell and runs the whole pipeline in a few seconds
SMALL = """\
name: sq
environment:
  boundary: [[0, 0], [30, 0], [30, 30], [0, 30]]
objective: {kind: stabilize, goal: [25, 25]}
gains: {K_h: [1.0], K_V: [0.02]}
simulation: {starts: [[5, 5]], random_starts: 1, samples: 50}
deformations: [{name: wide, stretch: [1.1, 1.0]}]
"""
