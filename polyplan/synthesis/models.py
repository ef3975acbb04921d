"""The constraint generators, re-exported from their models (:mod:`polyplan.models`):
:func:`first_order` (FORMULATION 4a, 4d) and :func:`second_order` (4b, 5b); and the LP
pieces they build from (:mod:`polyplan.synthesis.problem`). Kept for the code that
imports them from here."""

from ..models.double_integrator import second_order
from ..models.single_integrator import first_order
from .problem import BoxSet, CellProblem, Layout

__all__ = ["BoxSet", "CellProblem", "Layout", "first_order", "second_order"]
