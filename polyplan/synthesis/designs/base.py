"""What a design is (:class:`Design`) and what it is given (:class:`Setup`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...cellspec import CellSpec
from ...entry_set import EntrySet
from ...errors import DesignError
from ...frame import Frame
from ...models import Model
from ..margins import Margins
from ..problem import BoxSet
from ..solve import CellResult, ConicCache, solve_cell


@dataclass
class Setup:
    """Everything a design's cells share: the model, the design gains, the input and
    velocity sets, the cost weights, the map's ``synthesis`` options and the solver cache."""

    model: Model
    gains: dict[str, list[float]]
    input_set: BoxSet | None
    velocity_set: BoxSet | None
    weights: dict[str, float]
    syn: Any  # the map's synthesis section
    cache: ConicCache
    #: the model's characteristic speed (the frames' time units: :meth:`frame`)
    speed: float | None = None

    def nominal(self, local: CellSpec, frame: Frame, **options):
        """The model's rows of the cell (its generator), in the cell's nondimensional
        ``frame`` (``local`` is the cell in it; the input and velocity sets are moved to it
        here)."""
        frame = Frame.coerce(frame)
        model = self.model
        inp, vel = model.boxes_in_frame(self.input_set, self.velocity_set, frame)
        return model.problem(local, frame, model.frame_gains(self.gains, frame), inp, vel,
                             options.pop("weights", self.weights), **options)

    def frame(self, dec, cell: CellSpec) -> Frame:
        """The nondimensional frame a cell's LPs are solved in (:mod:`polyplan.frame`):
        centred on its centroid, lengths in units of its diameter, time in units that make
        the model's characteristic speed about one."""
        return Frame.of(cell.vertices, np.asarray(dec.centroids[cell.id], dtype=float),
                        self.speed)

    def solve(self, prob, tiebreak: bool = True) -> CellResult:
        syn = self.syn
        return solve_cell(prob, self.cache, syn.solver, syn.tiebreak_solver, syn.formulation,
                          tiebreak)


class Design:
    """One design of FORMULATION 4."""

    name: str

    def shared(self, dec, plan, spec) -> Any:
        """What the design computes once for the whole map before any cell, and hands to
        every worker of a parallel run (None: nothing)."""
        return None

    def prepare(self, setup: Setup, specs: list[CellSpec], shared: Any) -> Any:
        """What the cells ``specs`` (those this call solves: all, or a worker's block) need,
        from :meth:`shared`'s value (in each process)."""
        return None

    def entry(self, prepared: Any, cell_id: int) -> EntrySet | None:
        """The cell's certified set (FORMULATION 5b), or None."""
        return None

    def solve(self, setup: Setup, cell: CellSpec, local: CellSpec, frame: Frame,
              prepared: Any) -> tuple[CellResult, Margins]:
        """One cell's LP and tie-break in the cell's nondimensional ``frame`` (``cell`` in
        map coordinates, ``local`` in the frame). The result and the margins are in the
        frame's units (``design.py`` scales them back)."""
        raise NotImplementedError

    def solve_block(self, setup: Setup, items: list[tuple[CellSpec, CellSpec, Frame]],
                    prepared: Any) -> dict[int, Solved]:
        """Some of the cells ``items`` (``(cell, local, frame)``, one block of
        :data:`~polyplan.synthesis.design.BLOCK` cells in cell order) solved together, by
        position in ``items``; the others are left to :meth:`solve`. The same results as
        :meth:`solve`, to the last digit. Default: none."""
        return {}


@dataclass
class Solved:
    """A cell solved by :meth:`Design.solve_block`, with its share of the times (the
    cells' data were built together)."""

    result: CellResult | None
    margins: Margins | None
    solve_time: float = 0.0  # wall seconds of the cell, its share of the block's building
    solver_time: float = 0.0  # seconds inside the LP solvers (the tie-break's not included)
    #: the cell's design failed (a solver failure): raised when the loop reaches the cell,
    #: so that the error is the one a cell-by-cell design raises first
    error: DesignError | None = None
