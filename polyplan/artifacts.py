"""Typed stage values <-> the JSON documents stored as artifacts (no file access here).

``decompose/cells.json`` and ``plan/plan.json`` are documented in ``docs/artifacts.md``;
their keys are a contract that later stages and other tools read.
"""

from __future__ import annotations

import numpy as np

from .geometry.decompose import Decomposition
from .geometry.polygon import Environment
from .planning import CellPlan, Plan


def decomposition_to_json(dec: Decomposition, env: Environment) -> dict:
    return {
        "vertices": dec.vertices.tolist(),
        "cells": [{"id": c, "vertex_ids": list(cell), "area": float(dec.areas[c])}
                  for c, cell in enumerate(dec.cells)],
        "adjacency": [list(a) for a in dec.adjacency],
        "method": dec.method,
        "goal_vertex": dec.goal_vertex,
        "free_space_area": env.area,
        "holes": [h.name for h in env.holes],
    }


def decomposition_from_json(data: dict) -> Decomposition:
    return Decomposition(
        vertices=np.array(data["vertices"], dtype=float).reshape(-1, 2),
        cells=tuple(tuple(c["vertex_ids"]) for c in data["cells"]),
        method=data["method"],
        goal_vertex=data["goal_vertex"],
    )


def plan_to_json(plan: Plan, dec: Decomposition) -> dict:
    goal = None if dec.goal_vertex is None else dec.vertices[dec.goal_vertex].tolist()
    return {
        "objective": plan.objective,
        "goal": goal,
        "cycle": None if plan.cycle is None else list(plan.cycle),
        "direction": plan.direction,
        "around": plan.around,
        "cells": [{"id": p.cell, "mode": p.mode, "exit_face": p.exit_face,
                   "next_cell": p.next_cell, "goal_vertex": p.goal_vertex, "cost": p.cost}
                  for p in plan.cells],
    }


def plan_from_json(data: dict) -> Plan:
    return Plan(
        objective=data["objective"],
        cells=tuple(CellPlan(c["id"], c["mode"], c["exit_face"], c["next_cell"],
                             c["goal_vertex"], c["cost"]) for c in data["cells"]),
        cycle=None if data["cycle"] is None else tuple(data["cycle"]),
        direction=data["direction"],
        around=data["around"],
    )
