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


def pillar_hall(k: int = 15) -> dict:
    """Issue 11's hall: k x k pillars of 2 x 2 on a 10-unit grid in a (10k + 2)-unit
    square, goal near a corner, the default gains."""
    holes = [{"name": f"p{i}_{j}",
              "vertices": [[5 + 10 * i, 5 + 10 * j], [7 + 10 * i, 5 + 10 * j],
                           [7 + 10 * i, 7 + 10 * j], [5 + 10 * i, 7 + 10 * j]]}
             for i in range(k) for j in range(k)]
    L = 10 * k + 2
    return {"name": "pillar-hall",
            "environment": {"boundary": [[0, 0], [L, 0], [L, L], [0, L]], "holes": holes},
            "objective": {"kind": "stabilize", "goal": [2, 2]},
            "gains": {"K_h": [1.0], "K_V": [0.02]}}
