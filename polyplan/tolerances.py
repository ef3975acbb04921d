"""Every numerical tolerance of polyplan, in one place.

Geometric tolerances are *relative to the map's scale* (the diagonal of the outer
boundary's bounding box), so a map drawn in millimetres behaves like the same map in
metres. Use :func:`geom_tol` to turn a relative tolerance into a length.
"""

from __future__ import annotations

#: Relative length below which two points are the same point, a vertex lies on an
#: edge, or a vertex is collinear with its neighbours (distance to the line through
#: them). Multiplied by the map scale.
GEOM_TOL = 1e-9

#: Relative area (fraction of the free-space area) below which an overlap or a gap
#: between cells is considered numerical noise.
AREA_TOL = 1e-9


def geom_tol(scale: float) -> float:
    """The absolute length tolerance for a map of the given scale."""
    return GEOM_TOL * max(scale, 1e-300)
