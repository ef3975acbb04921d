"""Geometry: the cleaned environment, its convex decomposition, cell H-representations."""

from .decompose import (
    Adjacency,
    Decomposition,
    cell_count_lower_bound,
    decompose,
    merge_convex,
    reflex_vertices,
    split_at_goal,
    triangulate,
)
from .polygon import Environment, Hole, RingInput, build_environment, halfspaces

__all__ = [
    "Adjacency", "Decomposition", "Environment", "Hole", "RingInput", "build_environment",
    "cell_count_lower_bound", "decompose", "halfspaces", "merge_convex", "reflex_vertices",
    "split_at_goal", "triangulate",
]
