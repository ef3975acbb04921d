"""The words the stages exchange, in one place: a ``Literal`` type for annotations and a
constant for code, so that a comparison cannot be misspelt (``mode == GOAL``) and a reader
finds every value of a concept here.

* a cell's **mode** (FORMULATION 2): ``exit`` (it leaves through its exit face) or ``goal``
  (the goal is one of its vertices);
* a cell's synthesis **status**: ``optimal`` or ``infeasible``;
* a constraint **family** (FORMULATION 4, 5): progress, CLF, barrier, input, velocity,
  handoff (the ECBF row of a wall carried from the next cell, 5b) and invariance (the kept
  rows of a second-order cell's certified set, 5b);
* an **objective** kind: ``stabilize`` or ``patrol``;
* a **design** (FORMULATION 4a/4b, 4d, 5b): ``paper``, ``margin`` (order 1) or ``handoff``
  (order 2: certified sets that hand off);
* how refinement made a cell (``refine.py``): ``kept``, ``cut`` or ``conforming``;
* why refinement stopped (``Refinement.stopped``; ``refine.stop_line`` words each for the
  user, naming the map key to change).
"""

from __future__ import annotations

from typing import Final, Literal, get_args

Mode = Literal["exit", "goal"]
EXIT: Final = "exit"
GOAL: Final = "goal"

Status = Literal["optimal", "infeasible"]
OPTIMAL: Final = "optimal"
INFEASIBLE: Final = "infeasible"

Family = Literal["progress", "clf", "barrier", "input", "velocity", "handoff", "invariance"]
FAMILIES: Final = get_args(Family)

ObjectiveKind = Literal["stabilize", "patrol"]
STABILIZE: Final = "stabilize"
PATROL: Final = "patrol"

DesignKind = Literal["paper", "margin", "handoff"]
PAPER: Final = "paper"
MARGIN: Final = "margin"
HANDOFF: Final = "handoff"

How = Literal["kept", "cut", "conforming"]

Stopped = Literal["certified", "max_rounds", "min_cell_size", "no_cut", "max_cells",
                  "disabled", "not_geometric", "depth", "stalled", "solver"]
STOPPED: Final = get_args(Stopped)
