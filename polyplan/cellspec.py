"""Per-cell control problem data (FORMULATION 1 and 3): H-representation, landmarks,
the Lyapunov direction ``n`` with offset ``v0``, and the barrier faces.

This is the *problem statement* shared by synthesis and certification; it contains no
LP code. ``V(x) = n . x + v0`` and ``h_i(x) = b_i - a_i . x``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .frame import Frame, snap
from .geometry.decompose import Decomposition
from .geometry.polygon import halfspaces
from .planning import Plan
from .vocab import EXIT, GOAL, Mode


@dataclass(frozen=True)
class CellSpec:
    id: int
    vertices: np.ndarray  # (d, 2), CCW
    A: np.ndarray  # (d, 2) outward unit normals, row i = face i
    b: np.ndarray  # (d,)
    landmarks: np.ndarray  # (m, 2)
    mode: Mode
    exit_face: int | None
    goal_vertex: int | None  # index into vertices
    next_cell: int | None
    n: np.ndarray  # (2,)
    v0: float
    barrier_faces: tuple[int, ...]
    #: a goal region's goal (FORMULATION 4e: a point inside the cell, which has no goal
    #: vertex, no exit and no Lyapunov direction: ``n = 0``, ``v0 = 0``)
    goal_point: np.ndarray | None = None

    @property
    def goal(self) -> np.ndarray | None:
        if self.goal_point is not None:
            return self.goal_point
        return None if self.goal_vertex is None else self.vertices[self.goal_vertex]

    @property
    def is_region(self) -> bool:
        """A goal region (FORMULATION 4e): its law holds the goal as its equilibrium."""
        return self.goal_point is not None

    def translated(self, offset: np.ndarray) -> CellSpec:
        """The same cell in coordinates whose origin is ``offset`` (x' = x - offset).

        The landmark controllers depend only on relative displacements, so their gains are
        unchanged; ``b`` and ``v0`` absorb the shift."""
        o = np.asarray(offset, dtype=float)
        return CellSpec(self.id, self.vertices - o, self.A, self.b - self.A @ o,
                        self.landmarks - o, self.mode, self.exit_face, self.goal_vertex,
                        self.next_cell, self.n, float(self.v0 + self.n @ o),
                        self.barrier_faces,
                        None if self.goal_point is None else self.goal_point - o)

    def in_frame(self, frame: Frame, rounded: bool = False) -> CellSpec:
        """The same cell in the nondimensional ``frame`` (:mod:`polyplan.frame`): translated
        to its origin, then every length divided by its unit. The controllers' gains are the
        same in every frame (up to its time unit).

        ``rounded`` (the synthesis' problems): the vertices and landmarks rounded to the
        frame's grid (:func:`~polyplan.frame.snap`) and the normals, offsets and the Lyapunov
        direction computed again from them, so that the same cell in any units is the same
        floats."""
        t = self.translated(frame.origin)
        if rounded:
            f = frame.inverse
            lm = snap(t.landmarks * f)
            return cell_spec(t.id, snap(t.vertices * f), t.mode, t.exit_face, t.goal_vertex,
                             t.next_cell, lm, t.barrier_faces,
                             None if t.goal_point is None else snap(t.goal_point * f))
        if frame.unit == 1.0:
            return t
        f = frame.inverse
        return CellSpec(t.id, t.vertices * f, t.A, t.b * f, t.landmarks * f, t.mode,
                        t.exit_face, t.goal_vertex, t.next_cell, t.n, float(t.v0 * f),
                        t.barrier_faces, None if t.goal_point is None else t.goal_point * f)


def lyapunov(A: np.ndarray, b: np.ndarray, vertices: np.ndarray, mode: str,
             exit_face: int | None, goal_vertex: int | None) -> tuple[np.ndarray, float]:
    """``(n, v0)`` of FORMULATION 3: the inward normal of the exit face with ``v0 = b_e``, or
    for a goal cell the normalized inward bisector at the goal with ``v0 = -n . g``; a goal
    region (no goal vertex, FORMULATION 4e) has none: ``(0, 0)``."""
    if mode == EXIT:
        return -A[exit_face], float(b[exit_face])
    if goal_vertex is None:
        return np.zeros(2), 0.0
    d = len(vertices)
    i2 = goal_vertex  # face starting at g
    i1 = (goal_vertex - 1) % d  # face ending at g
    s = A[i1] + A[i2]
    n = -s / np.linalg.norm(s)
    return n, float(-n @ vertices[goal_vertex])


def cell_spec(c: int, vertices: np.ndarray, mode: str, exit_face: int | None,
              goal_vertex: int | None, next_cell: int | None,
              landmarks: np.ndarray | None = None,
              barrier: tuple[int, ...] | None = None,
              goal_point: np.ndarray | None = None) -> CellSpec:
    vertices = np.asarray(vertices, dtype=float)
    A, b = halfspaces(vertices)
    n, v0 = lyapunov(A, b, vertices, mode, exit_face, goal_vertex)
    if barrier is None:
        barrier = tuple(i for i in range(len(vertices)) if mode == GOAL or i != exit_face)
    return CellSpec(c, vertices, A, b, vertices.copy() if landmarks is None else landmarks,
                    mode, exit_face, goal_vertex, next_cell, n, v0, barrier,
                    None if goal_point is None else np.asarray(goal_point, dtype=float))


def cell_specs(dec: Decomposition, plan: Plan,
               index: Iterable[int] | None = None) -> list[CellSpec]:
    """The control problem of every cell (or of the cells at positions ``index`` of the
    plan, in that order); landmarks are the cell's own vertices."""
    cells = plan.cells if index is None else [plan.cells[i] for i in index]
    region = dec.goal_cell
    return [cell_spec(p.cell, dec.cell_vertices(p.cell), p.mode, p.exit_face, p.goal_vertex,
                      p.next_cell, goal_point=dec.goal if p.cell == region else None)
            for p in cells]
