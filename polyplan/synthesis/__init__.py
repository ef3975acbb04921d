"""Robust LP synthesis (FORMULATION 4): dualization, model generators, CasADi solving."""

from .models import BoxSet, CellProblem, first_order, second_order
from .robust import ErrorFactor, LinearProgram, Polytope, RobustSet, dual_program, vertex_program
from .solve import CellResult, ConicCache, Violation, solve_cell

__all__ = ["BoxSet", "CellProblem", "CellResult", "ConicCache", "ErrorFactor", "LinearProgram", "Polytope",
           "RobustSet", "Violation", "dual_program", "first_order", "second_order",
           "solve_cell", "vertex_program"]
