"""The designs of FORMULATION 4, one file each: how one cell's LP is set up and solved.

* ``paper.py``: 4a / 4b as in the paper (one LP and its tie-break; with the single
  integrator's largest error radii reported);
* ``margin.py``: 4d, every exit cell robust to landmark and velocity errors at a fraction
  of its largest radii (the first-order default);
* ``handoff.py``: 5b, the rows over each cell's certified set with carried walls, progress
  first (the second-order default);
* ``handoff_margin.py``: 4f, the margin design of a model that hands off (order 2): the
  handoff design's sets and walls, its rows robust to the design's error radii.

A design is a :class:`Design`: ``prepare`` computes what it needs for the whole map once
(the handoff design's walls and sets), ``entry`` gives a cell's certified set (or None),
``solve`` solves one cell in its local coordinates. The synthesize stage
(``synthesis/design.py``) looks the map's design up in :data:`DESIGNS` and loops over the
cells; which models a design is for is the model's ``designs`` (``config.py`` checks).
Adding a design is one file here and its line below.
"""

from __future__ import annotations

from .base import Design, Setup
from .handoff import HANDOFF_DESIGN
from .handoff_margin import HANDOFF_MARGIN_DESIGN
from .margin import MARGIN_DESIGN
from .paper import PAPER_DESIGN

#: every design, by its name in the map's ``synthesis.design``
DESIGNS: dict[str, Design] = {d.name: d for d in (PAPER_DESIGN, MARGIN_DESIGN, HANDOFF_DESIGN)}



def design_named(name: str, model) -> Design:
    """The design ``name`` for the robot ``model``: the margin design of a model that hands
    off is :data:`HANDOFF_MARGIN_DESIGN` (4f), every other the one in :data:`DESIGNS`."""
    if name == MARGIN_DESIGN.name and model.hands_off:
        return HANDOFF_MARGIN_DESIGN
    return DESIGNS[name]


__all__ = ["DESIGNS", "Design", "Setup", "design_named"]
