"""Robust LP synthesis (FORMULATION 4): dualization, model generators, CasADi solving.

The names below are imported on first use, so that the CasADi-free parts (``problem.py``,
``robust.py``, which the robot models in :mod:`polyplan.models` build on) load without
CasADi."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..models.double_integrator import second_order
    from ..models.single_integrator import first_order
    from .problem import BoxSet, CellProblem
    from .robust import ErrorFactor, LinearProgram, Polytope, RobustSet, dual_program, vertex_program
    from .solve import CellResult, ConicCache, Violation, solve_cell

_WHERE = {
    "BoxSet": ".problem", "CellProblem": ".problem",
    "ErrorFactor": ".robust", "LinearProgram": ".robust", "Polytope": ".robust",
    "RobustSet": ".robust", "dual_program": ".robust", "vertex_program": ".robust",
    "CellResult": ".solve", "ConicCache": ".solve", "Violation": ".solve", "solve_cell": ".solve",
    "first_order": "..models.single_integrator", "second_order": "..models.double_integrator",
}

__all__ = ["BoxSet", "CellProblem", "CellResult", "ConicCache", "ErrorFactor", "LinearProgram", "Polytope",
           "RobustSet", "Violation", "dual_program", "first_order", "second_order",
           "solve_cell", "vertex_program"]


def __getattr__(name: str):
    if name in _WHERE:
        from importlib import import_module

        return getattr(import_module(_WHERE[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
